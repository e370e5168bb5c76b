# Effect of P(0): the joint P(0) of the linearised TRIAD map (misalignment correlated with bias
# and drift), with the same bias and drift σ as the base.
base: base.yaml
name: lkf-p0-triad
filter: {p0: {from: triad}}
monte_carlo: {runs: 50}
