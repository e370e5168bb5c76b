"""The magnetometer on a body that turns (issue 25's turntable item; issue 24's moving base): the
field is simulated in body axes at each step's true attitude, the measurement stays NED-frame
(H = [0 [m_NED×] 0 0] at any attitude), and the filter stays consistent."""

from __future__ import annotations

import numpy as np
from scipy.stats import binom, chi2

from insalign.engine.batch import run_batch
from insalign.physics.measurements import Aiding
from insalign.scenario.plan import make_plan

from .conftest import make_scenario
from .test_base_motion import LEVER, NAV, P0, SITE, SWAY
from .test_motion import two_positions

MAG = {"enabled": True, "heading_sigma_deg": 0.5}


def containment(res, n):
    hidden = slice(3, 12)
    inside = (np.abs(res.error_post) <= 3 * res.sigma_post).mean(axis=0)[1:, hidden]
    least = 1.0 - binom.ppf(0.999, n, chi2.sf(9.0, 1)) / n
    return inside.mean(axis=0), least


def test_the_simulated_field_follows_the_true_attitude():
    """m̃_b − noise = C_bn(t) m_NED at each step: with zero noise the samples are the field turned
    into the body at the given attitudes."""
    plan = make_plan(make_scenario(magnetometer={**MAG, "heading_sigma_deg": 1e-6}, imu={"gyro_noise_dph": 0.0}))
    aid = Aiding.of(plan.aiding_spec)
    mag = aid.part("magnetometer")
    rng = [np.random.default_rng(0)]
    C = np.stack([np.eye(3), np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1.0]])])[None]      # (1, 2, 3, 3)
    got = mag.simulate(rng, 2, C)[0]
    np.testing.assert_allclose(got, (C[0] @ mag.field_ned_nT), atol=1e-3 * np.linalg.norm(mag.field_ned_nT))


def test_magnetometer_on_a_two_position_profile():
    """LKF with the magnetometer through a 90° yaw turn: every ψ/∇/ε state's 3σ containment above
    its binomial floor over all records, and the heading σ at the end below the profile's without
    the magnetometer (0.5° of heading noise per 25 Hz sample: it helps within two minutes)."""
    n = 16
    out = {"path": "unused.h5", "record_every": 50}
    imu = {"accel_bias_mg": 0.0, "gyro_drift_dph": 0.0, "accel_bias_sigma_mg": 1.0, "gyro_drift_sigma_dph": 0.01}
    # with the second-order states, as for any two-position profile (without them ∇_z is optimistic
    # with or without the magnetometer: 84 % containment, the tilt's ½ g |ψ|² in the vertical)
    kw = dict(imu=imu, motion=two_positions(60.0), duration_s=None, filter={"p0": "triad", "second_order": True},
              output=out, monte_carlo={"runs": n, "n_jobs": 1})
    with_mag = run_batch(make_plan(make_scenario(magnetometer=MAG, **kw)), range(n))
    without = run_batch(make_plan(make_scenario(**kw)), range(n))
    inside, least = containment(with_mag, n)
    assert inside.min() >= least, inside
    assert with_mag.sigma_post[:, -1, 5].mean() < 0.9 * without.sigma_post[:, -1, 5].mean()


def test_magnetometer_on_a_swaying_base():
    """The same on the sway (inertial-frame coarse alignment): containment above its floor."""
    n = 16
    s = make_scenario(site=SITE, imu=NAV, ins={"alignment": "inertial_frame", "coarse_window_s": 160.0},
                      motion={"sway": SWAY, "lever_arm_m": LEVER}, filter={"p0": P0}, magnetometer=MAG,
                      duration_s=120.0, output={"path": "unused.h5", "record_every": 25},
                      monte_carlo={"runs": n, "n_jobs": 1})
    res = run_batch(make_plan(s), range(n))
    inside, least = containment(res, n)
    assert inside.min() >= least, inside
