# Effect of P(0): ten times more cautious (misalignment 1°, bias 10 mg, drift 0.1 °/h).
base: base.yaml
name: lkf-p0-large
filter: {p0: {misalignment_deg: 1.0, accel_bias_mg: 10.0, gyro_drift_dph: 0.1}}
monte_carlo: {runs: 50}
