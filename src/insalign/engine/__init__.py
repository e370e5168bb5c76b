"""Running a plan: the batch engine, Monte Carlo, covariance mode, observability, resources, run health."""
