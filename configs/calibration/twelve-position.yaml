# Twelve-position calibration of a tactical IMU (issue 35): every axis straight up and down
# (pitch ±90°), then six tilted positions (45°) that separate k₂ from bias and scale factor and
# turn about every axis; 120-s dwells, 10 °/s slews. Truth: misalignments σ 60″, scale factors
# σ 300 ppm, k₂ σ 30 µg/g², biases 1 mg and 1 °/h; noise ARW 0.1 °/√h (60 °/h per 100 Hz
# sample) and VRW 0.03 (m/s)/√h (0.51 mg per sample). `align covariance` of this file prints
# σ/σ₀ per term: every term ≤ 0.44 (the six-position sequence leaves k₂ at 0.6–0.9,
# docs/imu-model.md §1a). With 1 °/h gyros TRIAD's heading is off by ≈ 9°: run it with the EKF.
base: six-position-misalignment.yaml
name: twelve-position
imu:
  gyro_noise_dph: 60.0
  accel_noise_mg: 0.51
  gyro_drift_sigma_dph: 1.0
filter:
  kind: ekf
  p0: {from: triad, accel_bias_mg: 1.0, gyro_drift_dph: 1.0, accel_scale_factor_ppm: 300.0,
       gyro_scale_factor_ppm: 300.0}
  qd: from_imu
motion:
  kind: positions
  slew_rate_dps: 10.0
  positions:
    - {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: 180.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: 90.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: -90.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: 0.0, pitch_deg: 90.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: 0.0, pitch_deg: -90.0, yaw_deg: 90.0, dwell_s: 120.0}
    - {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: 45.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: 45.0, pitch_deg: 45.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: -45.0, pitch_deg: -45.0, yaw_deg: 0.0, dwell_s: 120.0}
    - {roll_deg: 0.0, pitch_deg: 45.0, yaw_deg: 90.0, dwell_s: 120.0}
    - {roll_deg: 135.0, pitch_deg: -45.0, yaw_deg: 0.0, dwell_s: 120.0}
