name: old-mc
duration_s: 4.0
monte_carlo: {runs: 3, n_jobs: 1, seed: 7}
output: {record_every: 20}
