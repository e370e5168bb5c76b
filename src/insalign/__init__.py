"""insalign — Monte Carlo initial alignment and calibration of a stationary strapdown INS.

Frames, units and the error-state order are defined once in ``docs/conventions.md``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("insalign")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

#: Names of the 12 error states, in the order used in every array, file, plot and table.
STATE_NAMES = (
    "dV_N", "dV_E", "dV_D",
    "psi_N", "psi_E", "psi_D",
    "bias_x", "bias_y", "bias_z",
    "drift_x", "drift_y", "drift_z",
)
#: Slices of the state vector per physical group.
VELOCITY, MISALIGNMENT, ACCEL_BIAS, GYRO_DRIFT = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
N_STATES = 12
