# Part 1 (a), (b): LKF Monte Carlo, 100 independent realisations.
base: base.yaml
name: lkf-mc
