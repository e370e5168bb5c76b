# TRIAD on the swaying base of sway-inertial.yaml, over the same 300 s window.
# The sway is in TRIAD's averaged rates, so the filter starts degrees off in heading and tilt,
# far outside its small-angle model and its P(0) (TRIAD's error model): compare sway-inertial.
base: base.yaml
name: sway-triad
site: {latitude_deg: 34.0, longitude_deg: 0.0, height_m: 0.0, date: 2026-12-01}
imu:
  gyro_drift_dph: 0.0
  accel_bias_mg: 0.0
  gyro_drift_sigma_dph: 0.01      # drawn per run: navigation grade
  accel_bias_sigma_mg: 0.1
ins: {alignment: triad, triad_window_s: 300.0}
filter:
  p0: {from: coarse, velocity_mps: 1.0e-3, accel_bias_mg: 0.1, gyro_drift_dph: 0.01}
motion:
  sway: {roll_amplitude_deg: 5.0, roll_period_s: 15.0, pitch_amplitude_deg: 3.0, pitch_period_s: 12.0,
         yaw_amplitude_deg: 2.0, yaw_period_s: 30.0, linear_amplitude_m: [1.0, 1.0, 0.5],
         linear_period_s: [8.0, 9.0, 10.0], phase: random}
  lever_arm_m: [1.0, 0.5, -2.0]
output: {path: results/assignment/sway-triad.h5, record_every: 25}
