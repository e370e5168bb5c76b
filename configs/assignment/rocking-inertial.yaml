# A parked vehicle rocking (engine, people, wind): a band-limited random angular rate of 0.05 °/s
# RMS per axis up to 0.5 Hz, the IMU 1.2 m above the roll centre. Navigation grade at 34° N, the
# inertial-frame coarse alignment over 300 s and the Kalman fine alignment from its error model.
base: base.yaml
name: rocking-inertial
site: {latitude_deg: 34.0, longitude_deg: 0.0, height_m: 0.0, date: 2026-12-01}
imu:
  gyro_drift_dph: 0.0
  accel_bias_mg: 0.0
  gyro_drift_sigma_dph: 0.01
  accel_bias_sigma_mg: 0.1
ins: {alignment: inertial_frame, coarse_window_s: 300.0}
filter:
  p0: {from: coarse, velocity_mps: 1.0e-3, accel_bias_mg: 0.1, gyro_drift_dph: 0.01}
motion:
  disturbance: {angular_rate_dps: 0.05, bandwidth_hz: 0.5}
  lever_arm_m: [0.3, 0.0, -1.2]
output: {path: results/assignment/rocking-inertial.h5, record_every: 25}
