"""Physics: the IMU and its datasheet model, motion of the base, the strapdown INS, coarse
alignment, the INS error model, the geomagnetic field, the aiding measurements."""
