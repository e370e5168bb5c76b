# Shared base of every assignment experiment (each file below says `base: base.yaml`).
#
# Site: São José dos Campos, Brazil (ITA), 600 m — latitude −23.2° gives Ω cos λ = 13.8 °/h of
# horizontal Earth rate for gyrocompassing, and a geomagnetic field inclined −41° (WMM2025).
# Attitude: a few degrees of roll and pitch and a yaw of 60° so that no body axis is aligned
# with NED and every bias/drift component maps into every NED direction.
# Sensor grade: navigation-grade gyro (drift 0.01 °/h, white noise 0.01 °/h per 100 Hz sample)
# and a tactical-grade accelerometer (bias ~1 mg, noise 0.05 mg per sample). With these the
# TRIAD misalignment is ≈ 0.06° in tilt and 0.04° in heading and the uncorrected INS drifts by
# < 0.01° in 10 min, so ψ stays ≪ 1° and the small-angle error model holds; the open-loop
# vertical velocity grows linearly (∇_D t ≈ 5 m/s after 10 min), which the model also holds.
name: assignment
site: {latitude_deg: -23.2, longitude_deg: -45.86, height_m: 600.0, date: 2026-12-01}
attitude: {roll_deg: 2.0, pitch_deg: -3.0, yaw_deg: 60.0}
imu:
  rate_hz: 100
  gyro_noise_dph: 0.01
  gyro_drift_dph: [0.01, -0.01, 0.005]
  accel_noise_mg: 0.05
  accel_bias_mg: [1.0, -0.5, 0.8]
ins: {output_rate_hz: 25, triad_window_s: 10.0, alignment: triad}
filter:
  kind: lkf
  velocity_sigma_mps: 1.0e-5
  p0: {velocity_mps: 1.0e-3, misalignment_deg: [0.1, 0.1, 0.1], accel_bias_mg: 1.0, gyro_drift_dph: 0.01}
  qd: {velocity_mps: 1.0e-5, misalignment_deg: 6.0e-8, accel_bias_mg: 1.0e-6, gyro_drift_dph: 1.0e-6}
magnetometer: {enabled: false, heading_sigma_deg: 0.1, model: wmm}
duration_s: 600.0
monte_carlo: {runs: 100, seed: 2019, n_jobs: -1}
output: {path: results/assignment/base.h5, record_every: 5}
