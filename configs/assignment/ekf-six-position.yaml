# The six-position calibration with the EKF (issue 25): as six-position.yaml, but the reset feeds
# the biases, drifts and scale factors back into the INS's sensor compensation,
# x̃ → (x̃ − b̂)/(1 + ŝ), as a calibration rig does.
base: six-position.yaml
name: ekf-six-position
filter: {kind: ekf}
