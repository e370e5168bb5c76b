# The six-position calibration with the EKF (issue 25): as six-position.yaml, but the reset feeds
# the biases, drifts and scale factors back into the INS's sensor compensation,
# x̃ → (x̃ − b̂)/(1 + ŝ), as a calibration rig does; P through the reset's Jacobian and the velocity
# reset as in ekf-two-position.yaml.
base: six-position.yaml
name: ekf-six-position
filter: {kind: ekf, reset_covariance: jacobian, velocity_reset: estimate}
