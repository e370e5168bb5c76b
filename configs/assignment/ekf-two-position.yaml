# The two-position experiment with the EKF (issue 25): the same drawn truth, P(0) and second-order
# states as two-position.yaml. The reset feeds the bias and drift back into the INS's sensor
# compensation, moves the second-order terms to the corrected attitude and maps P through its
# Jacobian (reset_covariance: jacobian, I + ½[ψ̂×]); the velocity reset subtracts ΔV̂. The assignment's
# ZUPT (V_INS ← 0) keeps P and is optimistic here (∇_x 97.7 % in ±3σ); with the Jacobian, which makes
# the zeroed velocity error exactly 0, it is pessimistic (RMS/σ 0.7–0.9: the velocity increments then
# carry R each step) — docs/algorithms.md.
base: two-position.yaml
name: ekf-two-position
filter: {kind: ekf, reset_covariance: jacobian, velocity_reset: estimate}
