# Default scenario: a navigation-grade gyro / tactical-grade accelerometer IMU standing still
# at São José dos Campos (SP, Brazil). Every key is documented in docs/scenario.md.
name: default
site: {latitude_deg: -23.2, longitude_deg: -45.86, height_m: 600.0, date: 2026-12-01}
attitude: {roll_deg: 2.0, pitch_deg: -3.0, yaw_deg: 60.0}   # true D_b^t, 3-2-1 from NED
imu:
  rate_hz: 100
  gyro_noise_dph: 0.01            # σ of the white sequence per 100 Hz sample, deg/h
  gyro_drift_dph: [0.01, -0.01, 0.005]
  accel_noise_mg: 0.05            # σ per 100 Hz sample, mg
  accel_bias_mg: [1.0, -0.5, 0.8]
ins: {output_rate_hz: 25, triad_window_s: 10.0, alignment: auto}   # auto: TRIAD at rest, the inertial frame on a moving base
filter:
  kind: lkf
  # the INS velocity carries no noise of its own (the IMU noise enters through Q_d): R only
  # regularises S, at the size of the per-step velocity random walk (see docs/scenario.md)
  velocity_sigma_mps: 1.0e-5
  # P(0): TRIAD leaves tilt ≈ ∇/g (1 mg → 0.06°) and heading ≈ ε_E/(Ω cos λ) (0.01°/h → 0.04°)
  p0: {velocity_mps: 1.0e-3, misalignment_deg: [0.1, 0.1, 0.1], accel_bias_mg: 1.0, gyro_drift_dph: 0.01}
  # Q_d per 25 Hz step: velocity and attitude random walk of the IMU noise over 4 samples
  # (2 × 0.05 mg × 10 ms = 9.8e-6 m/s; 2 × 0.01°/h × 10 ms = 5.6e-8 deg); bias/drift nearly constant
  qd: {velocity_mps: 1.0e-5, misalignment_deg: 6.0e-8, accel_bias_mg: 1.0e-6, gyro_drift_dph: 1.0e-6}
magnetometer: {enabled: false, heading_sigma_deg: 0.1, model: wmm}
duration_s: 600.0                 # navigation time after the TRIAD window
monte_carlo: {runs: 50, seed: 2019, n_jobs: -1}
output: {path: results/default.h5, record_every: 5}
