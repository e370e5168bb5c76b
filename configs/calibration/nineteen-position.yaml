# Nineteen-position systematic calibration (issue 35; after Xie Bo 2011 and the PSINS toolbox's
# sysclbt path, with the z turns made about a horizontal z): eighteen 90° turns about one body axis
# each — y +90 ×3, −90 ×3 (y horizontal: x and z up and down in turn), x +90 ×3, −90 ×3 (x
# horizontal: y and z up and down), y +90 (x up, z horizontal), z +90 ×2, −90 ×3 (z horizontal: x
# and y up and down). Every axis points up and down and is turned about while it is horizontal
# (a gyro's scale factor and misalignments show as tilt only then: a turn about the vertical leaves
# its error in heading, which only the Earth rate sees). Each slew is the shortest rotation between
# the two positions, i.e. that 90° turn (9 s at 10 °/s); 60-s dwells; 1302 s in all.
# Navigation-grade noise (ARW 0.002 °/√h, VRW 0.002 (m/s)/√h, constant biases: no instability
# states), priors 60″ / 300 ppm for both triads and k₂ σ 30 µg/g², all drawn per run.
# `align covariance` of this file prints σ/σ₀ per term (docs/calibrate.md: every misalignment
# σ ≤ 0.4″, every scale factor σ ≤ 1 ppm).
base: six-position-misalignment.yaml
name: nineteen-position
imu:
  gyro_noise_dph: null
  accel_noise_mg: null
  gyro_arw_deg_rthr: 0.002
  accel_vrw_mps_rthr: 0.002
  accel_bias_sigma_mg: 0.05
  gyro_drift_sigma_dph: 0.01
filter:
  kind: ekf
  p0: {from: triad, accel_bias_mg: 0.05, gyro_drift_dph: 0.01, accel_scale_factor_ppm: 300.0,
       gyro_scale_factor_ppm: 300.0}
  qd: from_imu
motion:
  kind: positions
  slew_rate_dps: 10.0
  positions:
    - {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # z down
    - {roll_deg: 0.0, pitch_deg: 90.0, yaw_deg: 0.0, dwell_s: 60.0}   # y +90°: x up
    - {roll_deg: 180.0, pitch_deg: 0.0, yaw_deg: 180.0, dwell_s: 60.0}   # y +90°: z up
    - {roll_deg: 180.0, pitch_deg: -90.0, yaw_deg: 180.0, dwell_s: 60.0}   # y +90°: x down
    - {roll_deg: 180.0, pitch_deg: 0.0, yaw_deg: 180.0, dwell_s: 60.0}   # y -90°: z up
    - {roll_deg: 0.0, pitch_deg: 90.0, yaw_deg: 0.0, dwell_s: 60.0}   # y -90°: x up
    - {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # y -90°: z down
    - {roll_deg: 90.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # x +90°: y down
    - {roll_deg: 180.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # x +90°: z up
    - {roll_deg: 270.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # x +90°: y up
    - {roll_deg: 180.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # x -90°: z up
    - {roll_deg: 90.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # x -90°: y down
    - {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, dwell_s: 60.0}   # x -90°: z down
    - {roll_deg: 0.0, pitch_deg: 90.0, yaw_deg: 0.0, dwell_s: 60.0}   # y +90°: x up
    - {roll_deg: 90.0, pitch_deg: 0.0, yaw_deg: 90.0, dwell_s: 60.0}   # z +90°: y down
    - {roll_deg: 90.0, pitch_deg: -90.0, yaw_deg: 90.0, dwell_s: 60.0}   # z +90°: x down
    - {roll_deg: 90.0, pitch_deg: 0.0, yaw_deg: 90.0, dwell_s: 60.0}   # z -90°: y down
    - {roll_deg: 0.0, pitch_deg: 90.0, yaw_deg: 0.0, dwell_s: 60.0}   # z -90°: x up
    - {roll_deg: -90.0, pitch_deg: 0.0, yaw_deg: -90.0, dwell_s: 60.0}   # z -90°: y up
