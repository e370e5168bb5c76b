"""Core facts: units, the Earth model, rotations, the state layout, the results schema, seeds,
the kernel compiler settings."""
