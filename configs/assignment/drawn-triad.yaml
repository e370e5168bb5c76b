# Beyond the assignment: truth drawn per run from the filter's own prior and P(0) from TRIAD,
# the set-up in which the ±3σ and ANEES checks are meaningful in every direction (at a finer
# sensor grade, where TRIAD's second-order error is negligible; see docs/plots-and-statistics.md).
base: base.yaml
name: drawn-triad
imu: {accel_bias_mg: 0.0, accel_bias_sigma_mg: 0.1, gyro_drift_dph: 0.0, gyro_drift_sigma_dph: 0.001}
ins: {velocity_noise_mps: 1.0e-4}
filter:
  velocity_sigma_mps: 1.0e-4
  p0: {from: triad, velocity_mps: 1.0e-6, accel_bias_mg: 0.1, gyro_drift_dph: 0.001}
