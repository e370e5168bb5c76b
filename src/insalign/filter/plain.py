"""The loop's phases, plain: the names of :mod:`insalign.filter.kernels`, bound to the numpy twins.

The reference engine runs the one time loop (:mod:`insalign.filter.loop`) with these: the readable
forms beside each kernel, their test oracle.
"""

from insalign.filter.kalman import add_off_diagonal_lanes_numpy as add_off_diagonal
from insalign.filter.kalman import predict_lanes_numpy as predict
from insalign.filter.kalman import update_direct_lanes_numpy as update_direct
from insalign.filter.kalman import update_joseph_lanes_numpy as update_joseph
from insalign.filter.kalman import update_joseph_rows_lanes_numpy as update_joseph_rows

#: the same names as the compiled backend (one list: tests/test_loop.py checks each signature)
from insalign.filter.kernels import __all__
from insalign.filter.phases import constant_rows_lanes_numpy as constant_rows
from insalign.filter.phases import decay_calibration_lanes_numpy as decay_calibration
from insalign.filter.phases import ekf_reset_lanes_numpy as ekf_reset
from insalign.filter.phases import record_post_lanes_numpy as record_post
from insalign.filter.phases import record_prior_lanes_numpy as record_prior
from insalign.filter.phases import record_reset_lanes_numpy as record_reset
from insalign.physics.centre_motion import dynamics_shear_lanes_numpy as dynamics_shear
from insalign.physics.centre_motion import lever_earth_rate_lanes_numpy as lever_earth_rate
from insalign.physics.centre_motion import measurement_shear_lanes_numpy as measurement_shear
from insalign.physics.centre_motion import shear_lanes_numpy as shear
from insalign.physics.centre_motion import step_pairs_lanes_numpy as step_pairs
from insalign.physics.error_model import hold_attitude_lanes_numpy as hold_attitude
from insalign.physics.error_model import mid_attitude_lanes_numpy as mid_attitude
from insalign.physics.error_model import scale_factor_rows_lanes_numpy as scale_factor_rows
from insalign.physics.error_model import scale_states_lanes_numpy as scale_states
from insalign.physics.error_model import sensed_rows_lanes_numpy as sensed_rows
from insalign.physics.error_model import transition_rows_gm_lanes_numpy as transition_rows_gm
from insalign.physics.error_model import transition_rows_lanes_numpy as transition_rows
from insalign.physics.imu import increments_lanes_numpy as increments
from insalign.physics.imu import mean_sensed_lanes_numpy as mean_sensed
from insalign.physics.measurements import aiding_rows_lanes_numpy as measure_rows
from insalign.physics.measurements import aiding_z_lanes_numpy as measure
from insalign.physics.sensor_model import compensate_lanes_numpy as compensate
from insalign.physics.strapdown import step_lanes_numpy as mechanise
