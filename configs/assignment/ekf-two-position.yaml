# The two-position experiment with the EKF (issue 25): the same drawn truth, P(0) and second-order
# states as two-position.yaml; the reset feeds the bias and drift back into the INS's sensor
# compensation and moves the second-order terms to the corrected attitude.
base: two-position.yaml
name: ekf-two-position
filter: {kind: ekf}
