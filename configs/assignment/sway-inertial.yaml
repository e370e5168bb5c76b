# A navigation-grade IMU on a ship at its mooring (34° N): roll/pitch/yaw sway, surge/sway/heave
# of the centre and the IMU 2.3 m from it. The inertial-frame coarse alignment over 300 s (the
# gyros track the sway), then the Kalman fine alignment from its error model (p0: coarse), with
# the lever-arm velocity taken out of the zero-velocity measurement and the centre's surge/sway/heave
# as oscillator states (a narrow-band random process, motion.sway.linear_damping_ratio 0.10 by default).
base: base.yaml
name: sway-inertial
site: {latitude_deg: 34.0, longitude_deg: 0.0, height_m: 0.0, date: 2026-12-01}
imu:
  gyro_drift_dph: 0.0
  accel_bias_mg: 0.0
  gyro_drift_sigma_dph: 0.01      # drawn per run: navigation grade
  accel_bias_sigma_mg: 0.1
ins: {alignment: inertial_frame, coarse_window_s: 300.0}
filter:
  p0: {from: coarse, velocity_mps: 1.0e-3, accel_bias_mg: 0.1, gyro_drift_dph: 0.01}
motion:
  sway: {roll_amplitude_deg: 5.0, roll_period_s: 15.0, pitch_amplitude_deg: 3.0, pitch_period_s: 12.0,
         yaw_amplitude_deg: 2.0, yaw_period_s: 30.0, linear_amplitude_m: [1.0, 1.0, 0.5],
         linear_period_s: [8.0, 9.0, 10.0], phase: random}
  lever_arm_m: [1.0, 0.5, -2.0]
output: {path: results/assignment/sway-inertial.h5, record_every: 25}
