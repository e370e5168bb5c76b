# Two-position alignment: the standard answer to the 3 unobservable directions of one attitude
# (tilt ↔ horizontal accelerometer bias, heading ↔ east drift). Drawn truth at 1 mg / 0.01 °/h,
# P(0) from TRIAD, second-order states (σ of ∇_z reaches 0.1 µg); docs/algorithms.md §7a.
base: base.yaml
name: two-position
imu: {accel_bias_mg: 0.0, accel_bias_sigma_mg: 1.0, gyro_drift_dph: 0.0, gyro_drift_sigma_dph: 0.01}
filter:
  p0: {from: triad, accel_bias_mg: 1.0, gyro_drift_dph: 0.01}
  second_order: true
duration_s: null
motion:
  kind: positions
  slew_rate_dps: 10.0
  positions:
    - {roll_deg: 2.0, pitch_deg: -3.0, yaw_deg: 60.0, dwell_s: 300.0}
    - {roll_deg: 2.0, pitch_deg: -3.0, yaw_deg: 150.0, dwell_s: 300.0}
