# Six-position calibration with the full sensor matrices (issue 35): axis misalignments of both
# triads (σ 60″), scale factors (σ 300 ppm) and the accelerometers' k₂ (σ 30 µg/g²) drawn per run
# and estimated beside biases and drifts (docs/imu-model.md §1a). Which of the 15 + 3 terms this
# sequence calibrates: `align covariance` of this file (σ/σ₀ per term, docs/imu-model.md §1a).
base: ../assignment/six-position.yaml
name: six-position-misalignment
imu:
  accel_scale_factor_sigma_ppm: 300.0
  gyro_scale_factor_sigma_ppm: 300.0
  gyro_misalignment_sigma_arcsec: 60.0
  accel_misalignment_sigma_arcsec: 60.0
  accel_k2_sigma_ug_per_g2: 30.0
filter:
  p0: {from: triad, accel_bias_mg: 1.0, gyro_drift_dph: 0.01, accel_scale_factor_ppm: 300.0,
       gyro_scale_factor_ppm: 300.0}
  estimate_misalignment: true
  estimate_k2: true
