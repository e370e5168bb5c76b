# Part 2, beside `ekf`: the same EKF with Φ's B(D) at the first estimate (the TRIAD attitude) for
# the whole run instead of each reset attitude: the unobservable subspace stays put, the filter
# stays consistent (σ on the floor) and its RMS error is a third smaller (docs/algorithms.md §5).
base: base.yaml
name: ekf-first-estimate
filter: {kind: ekf, ekf_reset: assignment, jacobian: first_estimate}
