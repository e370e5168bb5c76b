# Part 2 with the magnetometer.
base: base.yaml
name: ekf-mag
filter: {kind: ekf, ekf_reset: assignment}   # the assignment's EKF: ZUPT, P unchanged by the reset
magnetometer: {enabled: true}
