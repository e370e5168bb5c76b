# Part 2 with the magnetometer.
base: base.yaml
name: ekf-mag
filter: {kind: ekf}
magnetometer: {enabled: true}
