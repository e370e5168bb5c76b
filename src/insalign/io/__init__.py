"""Files: the results store, recorded IMU logs (readers, checks, the IMU source), exports."""
