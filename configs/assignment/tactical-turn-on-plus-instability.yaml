# A datasheet IMU has both a turn-on bias and a bias instability (issue 25): turn-on σ 0.3 mg /
# 0.003 °/h drawn per run, plus a bias instability of 0.05 mg / 0.005 °/h (the datasheet's IEEE 952
# coefficient B; the Gauss–Markov σ is 1.076 B, docs/imu-model.md) with τ_c 300 s.
# The filter carries both: ∇, ε the turn-on bias (random constants) and six instability states
# (filter.bias_model: turn_on_plus_instability), P(0) and Q_d from the IMU spec.
base: base.yaml
name: tactical-turn-on-plus-instability
imu:
  accel_bias_mg: 0.0
  accel_bias_sigma_mg: 0.3
  gyro_drift_dph: 0.0
  gyro_drift_sigma_dph: 0.003
  accel_bias_instability_mg: 0.05
  gyro_bias_instability_dph: 0.005
  accel_bias_correlation_s: 300.0
  gyro_bias_correlation_s: 300.0
filter:
  p0: {from: triad, biases: from_imu}
  qd: from_imu
  bias_model: turn_on_plus_instability
