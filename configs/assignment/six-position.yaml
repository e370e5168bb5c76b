# Six-position calibration: each axis up and down, slews about all three axes; scale factors
# (100 ppm σ) estimated beside biases and drifts (docs/algorithms.md §7a).
base: base.yaml
name: six-position
imu:
  accel_bias_mg: 0.0
  accel_bias_sigma_mg: 1.0
  gyro_drift_dph: 0.0
  gyro_drift_sigma_dph: 0.01
  accel_scale_factor_sigma_ppm: 100.0
  gyro_scale_factor_sigma_ppm: 100.0
filter:
  p0: {from: triad, accel_bias_mg: 1.0, gyro_drift_dph: 0.01}
  second_order: true
  estimate_scale_factors: true
attitude: null
duration_s: null
motion:
  kind: positions
  slew_rate_dps: 10.0
  positions:
    - {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}
    - {roll_deg: 180.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}
    - {roll_deg: 90.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}
    - {roll_deg: -90.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}
    - {roll_deg: 0.0, pitch_deg: 80.0, yaw_deg: 0.0, dwell_s: 60.0}
    - {roll_deg: 0.0, pitch_deg: -80.0, yaw_deg: 90.0, dwell_s: 60.0}
    - {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}
