# Part 2: EKF with reset (ZUPT, attitude reset, accumulated bias/drift calibration).
base: base.yaml
name: ekf
filter: {kind: ekf, ekf_reset: assignment}   # the assignment's EKF: ZUPT, P unchanged by the reset
