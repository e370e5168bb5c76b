# Part 1 (c): LKF with the three-axis magnetometer (WMM2025 field, σ = 0.1° horizontal).
base: base.yaml
name: lkf-mag
magnetometer: {enabled: true}
