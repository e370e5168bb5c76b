# Part 1: one realisation of the LKF ("start with a single realisation").
base: base.yaml
name: lkf-single
monte_carlo: {runs: 1}
output: {record_every: 1}
