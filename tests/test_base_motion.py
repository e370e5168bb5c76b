"""A moving base (issue 24): sway and rocking kinematics, exact increments, the INS and the filters
on a swaying base, the lever arm, and the scenario rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom, chi2

from insalign.core import earth
from insalign.core.rotations import C_from_rotvec
from insalign.core.units import DEG
from insalign.engine.batch import run_batch, step_end_rates
from insalign.engine.covariance import riccati
from insalign.physics.base_motion import GAUSS_NODES, BaseMotionSpec, quadrature_error_bound
from insalign.scenario.config import ConfigError
from insalign.scenario.plan import make_plan

from .conftest import PERFECT_IMU, make_scenario

LAT = 34.0 * DEG
SWAY = {"roll_amplitude_deg": 5.0, "roll_period_s": 15.0, "pitch_amplitude_deg": 3.0, "pitch_period_s": 12.0,
        "yaw_amplitude_deg": 2.0, "yaw_period_s": 30.0, "linear_amplitude_m": [1.0, 1.0, 0.5],
        "linear_period_s": [8.0, 9.0, 10.0], "phase": "random"}
LEVER = [1.0, 0.5, -2.0]
SITE = {"latitude_deg": 34.0, "longitude_deg": 0.0, "height_m": 0.0}
NAV = {"gyro_drift_dph": 0.0, "accel_bias_mg": 0.0, "gyro_drift_sigma_dph": 0.01, "accel_bias_sigma_mg": 0.1}
P0 = {"from": "coarse", "velocity_mps": 1e-3, "accel_bias_mg": 0.1, "gyro_drift_dph": 0.01}


def spec(**kw) -> BaseMotionSpec:
    base = {"angle_amplitude_rad": np.array([5.0, 3.0, 2.0]) * DEG,
            "angle_rate_rps": 2 * np.pi / np.array([15.0, 12.0, 30.0]),
            "linear_amplitude_m": np.array([1.0, 1.0, 0.5]), "linear_rate_rps": 2 * np.pi / np.array([8.0, 9.0, 10.0]),
            "random_phase": True, "lever_arm_m": np.array(LEVER), "disturbance_rate_rps": 0.05 * DEG,
            "disturbance_bandwidth_hz": 0.5, "window_s": 100.0}
    base.update(kw)
    return BaseMotionSpec(**base)


def motion(s: BaseMotionSpec, runs: int = 3, euler=(2.0, -3.0, 60.0)):
    return s.draw([np.random.default_rng(i) for i in range(runs)], np.array(euler) * DEG, earth.earth_rate_ned(LAT),
                  earth.gravity_ned(LAT, 0.0))


def test_kinematics_are_the_derivatives_of_the_attitude_and_the_position():
    """ω_nb^b from the Euler rates is C_bn Ċ_nb, ω̇ and p̈ the derivatives of ω and ṗ (central
    differences of 10 µs), with sway, rocking and the lever arm together."""
    m = motion(spec())
    t, h = np.array([0.0, 3.7, 41.2, -50.0]), 1e-5
    C, w, dw, v, a = m.kinematics(t)
    dC = (m.attitude(t + h) - m.attitude(t - h)) / (2 * h)
    Om = np.swapaxes(C, -1, -2) @ dC
    np.testing.assert_allclose(np.stack([Om[..., 2, 1], Om[..., 0, 2], Om[..., 1, 0]], -1), w, atol=1e-9)
    _, wp, _, vp, _ = m.kinematics(t + h)
    _, wm, _, vm, _ = m.kinematics(t - h)
    np.testing.assert_allclose((wp - wm) / (2 * h), dw, atol=1e-9)
    np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-8)
    assert np.abs(a).max() > 0.1                     # the test exercises a real motion


def test_increments_are_exact_for_a_single_axis_sway():
    """Roll only about a level body, no Earth rate: ω_nb^b = (φ̇, 0, 0), so the mean gyro-x rate over
    a sample is a (sin(ωτ_b + φ) − sin(ωτ_a + φ))/T exactly; the Gauss–Legendre mean agrees to
    rounding, and its error bound at that rate is below 1e-15."""
    s = spec(angle_amplitude_rad=np.array([5.0 * DEG, 0, 0]), angle_rate_rps=np.array([2 * np.pi / 8.0, 0, 0]),
             linear_amplitude_m=np.zeros(3), linear_rate_rps=np.zeros(3), lever_arm_m=np.zeros(3),
             disturbance_rate_rps=0.0)
    m = s.draw([np.random.default_rng(7)], np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 9.8]))
    T = 0.01
    got = m.sensed_rates(-1000, 2000, T)[0, :, 0]
    tau = (np.arange(-1000, 1000) * T + s.window_s)
    a, w, ph = 5.0 * DEG, 2 * np.pi / 8.0, m.phase[0, 0, 0]
    exact = 2 * a * np.cos(w * (tau + 0.5 * T) + ph) * np.sin(0.5 * w * T) / T
    np.testing.assert_allclose(got, exact, rtol=0, atol=5e-15)
    assert quadrature_error_bound(w, T, GAUSS_NODES) < 1e-15


def test_quadrature_error_is_inside_its_bound_for_the_full_motion():
    """With every term on, the n-node mean and the (n+4)-node mean differ by less than the bound
    evaluated at a few times the highest frequency (the Euler composition's harmonics)."""
    import insalign.physics.base_motion as bm

    m = motion(spec())
    T = 0.01
    a = m.sensed_rates(0, 500, T)
    try:
        bm.GAUSS_NODES = GAUSS_NODES + 4
        b = m.sensed_rates(0, 500, T)
    finally:
        bm.GAUSS_NODES = GAUSS_NODES
    scale = np.abs(b).max(axis=(0, 1))
    bound = quadrature_error_bound(4 * spec().max_rate_rps, T) * scale
    assert np.all(np.abs(a - b).max(axis=(0, 1)) <= bound + 1e-14 * scale)      # the bound is below rounding


def sway_scenario(**kw):
    sections = {"site": SITE, "imu": PERFECT_IMU, "motion": {"sway": SWAY, "lever_arm_m": LEVER},
                "output": {"path": "unused.h5", "record_every": 25}}
    sections.update(kw)
    return make_scenario(**sections)


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_perfect_sensors_on_a_swaying_base_keep_the_attitude(engine):
    """Issue 24 acceptance: perfect sensors on the sway (5°/3°/2°, 1/1/0.5 m, lever arm 2.3 m)
    for 30 min from the true attitude: the INS attitude error |Ψ| < 1e-6 rad at every record, and
    its velocity follows the IMU's (the error is the unknown initial velocity, constant)."""
    dur = 1800.0 if engine == "compiled" else 60.0
    plan = make_plan(sway_scenario(ins={"alignment": "given", "initial_misalignment_deg": [0, 0, 0]},
                                   duration_s=dur))
    res = run_batch(plan, range(2), engine=engine)
    psi = np.linalg.norm(res.truth[..., 3:6], axis=-1)
    assert psi.max() < 1e-6, psi.max()
    # the velocity error is the IMU's unknown initial velocity (the INS starts at rest), turned by
    # the error model's Coriolis term: ΔV(t) = exp(−2[Ω×] t) ΔV(0)
    t = plan.time_s
    dV0 = res.truth[:, 0, 0:3]
    W2 = -2.0 * plan.earth_rate_ned_rps
    expected = np.stack([C_from_rotvec(W2 * tk) @ dV0.T for tk in t], axis=0).transpose(2, 0, 1)
    assert np.abs(dV0).max() > 0.1                          # the IMU moves at ~0.8 m/s
    np.testing.assert_allclose(res.truth[..., 0:3], expected, atol=2e-4)


def test_step_end_rate_extrapolation_is_exact_for_a_linear_rate():
    """The lever arm's rate at a step's end from its four samples: exact for a rate linear in time."""
    T, n_sub = 0.01, 4
    t = (np.arange(8) + 0.5) * T
    w = np.stack([0.1 + 2.0 * t, -0.3 * t, np.full_like(t, 0.05)], axis=-1)[None]       # (1, 8, 3)
    raw = np.concatenate([w, np.zeros_like(w)], axis=-1)
    got = step_end_rates(raw, np.ones(6), np.zeros((1, 6)), None, n_sub)[0]
    ends = np.array([4 * T, 8 * T])
    np.testing.assert_allclose(got, np.stack([0.1 + 2.0 * ends, -0.3 * ends, [0.05, 0.05]], -1), atol=1e-14)


def consistency(res, n):
    """3σ containment per ψ/∇/ε state over every record, against its binomial 99.9 % floor, and
    the final hidden-state ANEES (every state after the velocity: with the centre oscillators of
    the sway, 15) against its χ² 99.9 % band."""
    hidden = slice(3, 12)
    inside = (np.abs(res.error_post) <= 3 * res.sigma_post).mean(axis=0)[1:, hidden]
    least = 1.0 - binom.ppf(0.999, n, chi2.sf(9.0, 1)) / n
    anees = res.nees_hidden_post[:, -1].mean()
    dof = res.error_post.shape[-1] - 3
    lo, hi = chi2.ppf([0.0005, 0.9995], dof * n) / n
    return inside.mean(axis=0), least, anees, (lo, hi)


@pytest.mark.parametrize("kind", ["lkf", "ekf"])
def test_filters_stay_consistent_on_a_swaying_base(kind):
    """Issue 24 (CI size: 16 runs of the acceptance's 300 s coarse window + 600 s): navigation grade
    at 34° N on the sway, inertial-frame coarse alignment, P(0) from its model, LKF and EKF: every
    ψ/∇/ε state's 3σ containment over every record above its binomial floor and the final ANEES
    in its χ² band (the first minute: tests/test_centre_motion.py)."""
    n = 16
    filt = {"kind": kind, "p0": P0, **({"velocity_reset": "estimate"} if kind == "ekf" else {})}
    plan = make_plan(sway_scenario(imu=NAV, ins={"alignment": "inertial_frame", "coarse_window_s": 300.0},
                                   filter=filt, duration_s=600.0, monte_carlo={"runs": n, "n_jobs": 1}))
    res = run_batch(plan, range(n))
    inside, least, anees, (lo, hi) = consistency(res, n)
    assert inside.min() >= least, inside
    assert lo <= anees <= hi, (anees, lo, hi)


def test_covariance_mode_follows_the_sway():
    """The covariance recursion along the nominal sway is the Monte Carlo filter's σ (the runs'
    phases differ from the nominal ones only in where the few-degree excursions fall)."""
    n = 8
    plan = make_plan(sway_scenario(imu=NAV, ins={"alignment": "inertial_frame", "coarse_window_s": 160.0},
                                   filter={"p0": P0}, duration_s=120.0, monte_carlo={"runs": n, "n_jobs": 1}))
    hist = riccati(plan)
    res = run_batch(plan, range(n))
    np.testing.assert_allclose(res.sigma_post[:, -1].mean(axis=0)[3:12], hist.sigma_post[-1][3:12], rtol=0.05)


def test_moving_base_rules():
    """Keys that cannot hold on a moving base are refused with the way out."""
    with pytest.raises(ConfigError, match="ekf_reset: consistent"):
        sway_scenario(filter={"kind": "ekf", "ekf_reset": "assignment"})
    assert sway_scenario(filter={"kind": "ekf"}).filter.velocity_reset == "estimate"   # the default EKF moves
    with pytest.raises(ConfigError, match="scale factors"):
        sway_scenario(imu={"gyro_scale_factor_ppm": 100.0})
    with pytest.raises(ConfigError, match="kind: static"):
        make_scenario(motion={"kind": "positions", "sway": SWAY, "positions": [
            {"roll_deg": 0, "pitch_deg": 0, "yaw_deg": 0, "dwell_s": 1.0}]}, duration_s=None, attitude=None)
    with pytest.raises(ConfigError, match="from: coarse"):
        sway_scenario(ins={"alignment": "inertial_frame"}, filter={"p0": "triad"})


def test_rocking_r_and_p0_carry_the_unknown_velocity():
    """With ``centre_model: white_peak`` R adds the centre's peak-square velocity per axis; P(0)_VV
    the IMU's velocity variance (the INS starts at rest while the IMU moves)."""
    plan = make_plan(sway_scenario(motion={"sway": SWAY, "lever_arm_m": LEVER, "centre_model": "white_peak"},
                                   ins={"alignment": "inertial_frame", "coarse_window_s": 160.0}))
    from insalign.physics.measurements import Aiding

    R = Aiding.of(plan.aiding_spec).R
    amp_w = np.array([1.0, 1.0, 0.5]) * 2 * np.pi / np.array([8.0, 9.0, 10.0])
    assert math.isclose(R[2], plan.velocity_sigma_mps ** 2 + amp_w[2] ** 2, rel_tol=1e-12)
    centre = plan.base_motion.centre_velocity_variance(60.0 * DEG)
    lever = plan.base_motion.lever_arm_velocity_variance(plan.C_body_from_ned.T)
    np.testing.assert_allclose(np.diag(plan.P0)[0:3], 1e-6 + centre + lever, rtol=1e-12)
    assert np.all(lever > 0) and np.all(centre > 0)


BAD_MOTION = [
    ({"motion": {"sway": {"roll_amplitude_deg": 45.0}}}, "roll_amplitude_deg"),
    ({"motion": {"sway": {"roll_period_s": 0.0}}}, "roll_period_s"),
    ({"motion": {"sway": {"linear_amplitude_m": [1, 1, 500]}}}, "linear_amplitude_m"),
    ({"motion": {"disturbance": {"angular_rate_dps": -1.0}}}, "angular_rate_dps"),
    ({"motion": {"disturbance": {"angular_rate_dps": 0.05, "bandwidth_hz": 0}}}, "bandwidth_hz"),
    ({"motion": {"lever_arm_m": [0, 0, 1e9]}}, "lever_arm_m"),
    ({"motion": {"sway": {"roll_amplitude_deg": 1.0}}, "filter": {"kind": "ekf", "velocity_reset": "zupt"}},
     "velocity_reset"),
    ({"ins": {"alignment": "inertial_frame", "coarse_window_s": 0.0051}}, "coarse_window_s"),
    ({"ins": {"alignment": "inertial_frame"}, "filter": {"p0": "triad"}}, "from: coarse"),
]


@pytest.mark.parametrize("keys, word", BAD_MOTION)
def test_bad_motion_keys_get_one_line_through_the_console_script(tmp_path, keys, word):
    """Bad base-motion and coarse-alignment keys: exit 2, one stderr line naming the key, the
    scenario file untouched."""
    import yaml

    from .bad_inputs import run_align

    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"name": "bad", **keys}))
    before = path.read_bytes()
    r = run_align(["check", "s.yaml"], tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and word in lines[0], r.stderr
    assert "Traceback" not in r.stderr and path.read_bytes() == before
