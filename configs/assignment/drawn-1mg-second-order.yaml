# Consistency at the assignment's own sensor grade: bias 1 mg and drift 0.01 °/h drawn per run,
# P(0) from TRIAD at each run's own attitude, and the second-order specific-force states
# c = ½[Ψ×]²(−g) that the 1 mg tilt makes visible in 300 s of velocity (docs/algorithms.md §7).
base: base.yaml
name: drawn-1mg-second-order
duration_s: 300.0
imu: {accel_bias_mg: 0.0, accel_bias_sigma_mg: 1.0, gyro_drift_dph: 0.0, gyro_drift_sigma_dph: 0.01}
filter:
  p0: {from: triad, accel_bias_mg: 1.0, gyro_drift_dph: 0.01}
  second_order: true
