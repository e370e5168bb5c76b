# A MEMS IMU calibrated by hand on a desk (issue 35, IMU-TK style): 30 static poses of 3–10 s whose
# up directions cover the sphere (every axis within ≈ 30° of up and of down at least once —
# physics.motion.cover_sphere), joined by 2-s hand rotations; raw counts (0.01 °/s, 1 mg), scale
# errors up to ±5 %, misalignments of 1–2°, white noise ARW 0.3 °/√h and VRW 0.1 (m/s)/√h, constant
# biases. For `align imu` (then `align calibrate`, which needs neither site nor heading):
#   align imu hand-poses-mems.yaml --duration-s 260 -o poses.h5 && align calibrate poses.h5
# (duration_s is the drawn sequence's length; a longer export holds the last pose). `align run`
# refuses it: the filter cannot follow hand motion with percent-level errors.
name: hand-poses-mems
attitude: {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0}
imu:
  rate_hz: 100.0
  gyro_arw_deg_rthr: 0.3
  accel_vrw_mps_rthr: 0.1
  gyro_drift_dph: [80.0, -60.0, 40.0]
  accel_bias_mg: [30.0, -20.0, 25.0]
  gyro_scale_factor_ppm: [40000.0, -30000.0, 50000.0]
  accel_scale_factor_ppm: [-45000.0, 35000.0, 20000.0]
  # M_g order xy, xz, yx, yz, zx, zy; M_a order yx, zx, zy (docs/imu-model.md §1a)
  gyro_misalignment_arcsec: [4000.0, -6000.0, 5000.0, 7000.0, -3600.0, 4500.0]
  accel_misalignment_arcsec: [-5000.0, 3600.0, 6500.0]
  gyro_lsb_dps: 0.01
  accel_lsb_mg: 1.0
motion:
  kind: poses
  poses: {count: 30, dwell_range_s: [3.0, 10.0], rotation_s: 2.0}
monte_carlo: {runs: 1, seed: 35}
output: {path: results/hand-poses-mems.h5}
