# Effect of P(0): ten times too confident (misalignment 0.01°, bias 0.1 mg, drift 0.001 °/h).
base: base.yaml
name: lkf-p0-small
filter: {p0: {misalignment_deg: 0.01, accel_bias_mg: 0.1, gyro_drift_dph: 0.001}}
monte_carlo: {runs: 50}
