"""The Kalman filter: the covariance and state algebra, and the one time loop of phases the engine runs."""
