name: old-ekf
duration_s: 4.0
filter: {kind: ekf}
monte_carlo: {runs: 1, n_jobs: 1, seed: 7}
output: {record_every: 20}
