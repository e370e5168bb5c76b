"""The loop's phases, compiled: one name per phase, bound to its numba kernel.

:mod:`insalign.filter.plain` binds the same names to the plain numpy twins; the time loop
(:mod:`insalign.filter.loop`) is written once against these names (the way
``scipy.spatial.transform`` pairs a compiled and a plain module with one set of names).
"""

from insalign.filter.kalman import add_off_diagonal_lanes as add_off_diagonal
from insalign.filter.kalman import predict_lanes as predict
from insalign.filter.kalman import update_direct_lanes as update_direct
from insalign.filter.kalman import update_joseph_lanes as update_joseph
from insalign.filter.kalman import update_joseph_rows_lanes as update_joseph_rows
from insalign.filter.phases import constant_rows_lanes as constant_rows
from insalign.filter.phases import decay_calibration_lanes as decay_calibration
from insalign.filter.phases import ekf_reset_lanes as ekf_reset
from insalign.filter.phases import record_post_lanes as record_post
from insalign.filter.phases import record_prior_lanes as record_prior
from insalign.filter.phases import record_reset_lanes as record_reset
from insalign.physics.centre_motion import dynamics_shear_lanes as dynamics_shear
from insalign.physics.centre_motion import lever_earth_rate_lanes as lever_earth_rate
from insalign.physics.centre_motion import measurement_shear_lanes as measurement_shear
from insalign.physics.centre_motion import shear_lanes as shear
from insalign.physics.centre_motion import step_pairs_lanes as step_pairs
from insalign.physics.error_model import hold_attitude_lanes as hold_attitude
from insalign.physics.error_model import mid_attitude_lanes as mid_attitude
from insalign.physics.error_model import scale_factor_rows_lanes as scale_factor_rows
from insalign.physics.error_model import scale_states_lanes as scale_states
from insalign.physics.error_model import sensed_rows_lanes as sensed_rows
from insalign.physics.error_model import transition_rows_gm_lanes as transition_rows_gm
from insalign.physics.error_model import transition_rows_lanes as transition_rows
from insalign.physics.imu import increments_lanes as increments
from insalign.physics.imu import mean_sensed_lanes as mean_sensed
from insalign.physics.measurements import aiding_rows_lanes as measure_rows
from insalign.physics.measurements import aiding_z_lanes as measure
from insalign.physics.sensor_model import compensate_lanes as compensate
from insalign.physics.strapdown import step_lanes as mechanise

#: the phase names, the same in both backends (tests/test_loop.py checks the signatures agree)
__all__ = [
    "add_off_diagonal",
    "compensate",
    "constant_rows",
    "decay_calibration",
    "dynamics_shear",
    "ekf_reset",
    "hold_attitude",
    "increments",
    "lever_earth_rate",
    "measure",
    "measure_rows",
    "mean_sensed",
    "measurement_shear",
    "mechanise",
    "mid_attitude",
    "predict",
    "record_post",
    "record_prior",
    "record_reset",
    "scale_factor_rows",
    "scale_states",
    "sensed_rows",
    "shear",
    "step_pairs",
    "transition_rows",
    "transition_rows_gm",
    "update_direct",
    "update_joseph",
    "update_joseph_rows",
]
