"""The scenario file (validated configuration) and the plan built from it once (everything in SI)."""
