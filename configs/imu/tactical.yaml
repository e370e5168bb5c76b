# The default site and attitude with the tactical IMU preset (docs/imu-model.md); the filter's
# Q_d and the P(0) of the biases come from the same datasheet values, the P(0) of the attitude
# from the linearised TRIAD map.
name: imu-tactical
imu: {preset: tactical}
filter:
  qd: from_imu
  p0: {from: triad, biases: from_imu}
duration_s: 600.0
monte_carlo: {runs: 50, seed: 2019, n_jobs: -1}
output: {path: results/imu-tactical.h5, record_every: 5}
