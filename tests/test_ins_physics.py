"""TRIAD, the 4-sample strapdown INS and the error model against known physics."""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.signal import cont2discrete

from insalign.core import units
from insalign.core.rotations import C_from_quat, quat_conjugate, quat_multiply, rotvec_from_quat
from insalign.engine.setup import initial_attitude
from insalign.physics import error_model
from insalign.physics.error_model import misalignment
from insalign.physics.imu import ImuSimulator, true_angular_rate_body, true_specific_force_body
from insalign.physics.strapdown import StrapdownINS
from insalign.scenario.plan import make_plan

from .conftest import PERFECT_IMU, make_scenario


def _imu(plan, B=1):
    gens = [np.random.default_rng(i) for i in range(B)]
    return ImuSimulator(plan.imu_site, gens, np.broadcast_to(plan.accel_bias_body, (B, 3)),
                        np.broadcast_to(plan.gyro_drift_body, (B, 3)))


def _run_ins(plan, C0, n_steps, imu):
    ins = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    for _ in range(n_steps):
        a, f = imu.increments(4)
        ins.step(a, f)
    return ins


def test_perfect_sensors_triad_exact_and_ins_at_rest_for_one_hour():
    plan = make_plan(make_scenario(imu=PERFECT_IMU, duration_s=3600.0))
    imu = _imu(plan)
    C0 = initial_attitude(plan, imu)
    psi0 = misalignment(C0, plan.q_ned_from_body)
    assert np.max(np.abs(psi0)) < 1e-12
    # constant increments: step them without the noise machinery for speed
    a = np.broadcast_to(true_angular_rate_body(plan.imu_site) * plan.imu_dt_s, (1, 4, 3))
    f = np.broadcast_to(true_specific_force_body(plan.imu_site) * plan.imu_dt_s, (1, 4, 3))
    ins = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    for _ in range(plan.n_steps):
        ins.step(a, f)
    assert np.max(np.abs(ins.v_ned)) < 1e-6
    assert np.max(np.abs(misalignment(ins.C_ned_from_body, plan.q_ned_from_body))) < 1e-9


def test_dropping_the_frame_rotation_term_creates_a_false_acceleration():
    """The ½θ×Δv and −½ζ× terms cancel at rest; keeping only one gives ≈ 1.3 µg."""
    plan = make_plan(make_scenario(imu=PERFECT_IMU, duration_s=60.0))
    imu = _imu(plan)
    C0 = initial_attitude(plan, imu)
    a = np.broadcast_to(true_angular_rate_body(plan.imu_site) * plan.imu_dt_s, (1, 4, 3))
    f = np.broadcast_to(true_specific_force_body(plan.imu_site) * plan.imu_dt_s, (1, 4, 3))
    ins = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    ins.mech = ins.mech._replace(zeta=np.zeros(3))   # the mistake: drop −½ζ× from the velocity update only
    for _ in range(250):
        ins.step(a, f)
    accel = np.linalg.norm(ins.v_ned) / 10.0
    assert 0.5 * units.MICRO_G < accel < 3 * units.MICRO_G


def test_triad_with_bias_and_drift_matches_first_order_formulas():
    plan = make_plan(make_scenario(imu={"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0,
                                        "accel_bias_mg": [1.0, -0.5, 0.8],
                                        "gyro_drift_dph": [0.01, -0.01, 0.005]}))
    C0 = initial_attitude(plan, _imu(plan))
    psi = misalignment(C0, plan.q_ned_from_body)[0]
    C_nb = plan.C_body_from_ned.T
    bias_n, drift_n = C_nb @ plan.accel_bias_body, C_nb @ plan.gyro_drift_body
    g, lat = plan.gravity_mps2, plan.latitude_rad
    expected = np.array([
        bias_n[1] / g,
        -bias_n[0] / g,
        drift_n[1] / (np.linalg.norm(plan.earth_rate_ned_rps) * np.cos(lat)) - np.tan(lat) * bias_n[1] / g,
    ])
    # second-order terms are ~(1e-3 rad)² relative to first-order ones
    assert psi == pytest.approx(expected, rel=2e-3, abs=2e-7)
    assert np.max(np.abs(psi)) > 1e-4          # the error is really there


def test_given_misalignment_velocity_error_follows_the_linear_error_model():
    psi0_deg = [0.03, -0.02, 0.05]
    plan = make_plan(make_scenario(
        imu={"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0, "accel_bias_mg": [0.3, -0.2, 0.1],
             "gyro_drift_dph": [0.01, -0.01, 0.005]},
        ins={"alignment": "given", "initial_misalignment_deg": psi0_deg}, duration_s=180.0))
    imu = _imu(plan)
    C0 = initial_attitude(plan, imu)
    assert misalignment(C0, plan.q_ned_from_body)[0] == pytest.approx(np.radians(psi0_deg), rel=1e-9)
    x0 = np.concatenate([np.zeros(3), np.radians(psi0_deg), plan.accel_bias_body, plan.gyro_drift_body])
    F = error_model.system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, C0[0])
    ins = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    for k in range(1, plan.n_steps + 1):
        a, f = imu.increments(4)
        ins.step(a, f)
        if k % 1500 == 0:                              # every 60 s
            v_lin = expm(F * k * plan.step_dt_s) @ x0
            err = np.linalg.norm(ins.v_ned[0] - v_lin[:3]) / np.linalg.norm(v_lin[:3])
            assert err < 0.01, f"t = {k * plan.step_dt_s} s: {err:.2%}"
            psi = misalignment(ins.C_ned_from_body, plan.q_ned_from_body)[0]
            assert psi == pytest.approx(v_lin[3:6], rel=0.01, abs=1e-7)
    assert np.linalg.norm(ins.v_ned) > 0.1            # 3 min of growth: a strong signal


def _coning_increments(half_angle, freq, h, n):
    """Exact angular increments of classic coning motion over n sub-intervals of h.

    Attitude (inertial→body rotation) q(t) = [cos(a/2), 0, sin(a/2) cos Ωt, sin(a/2) sin Ωt];
    body rate ω = [−2Ω sin²(a/2), −Ω sin a sin Ωt, Ω sin a cos Ωt].
    """
    t = np.arange(n + 1) * h
    sa = np.sin(half_angle)
    ax = np.full(n, -2 * freq * np.sin(half_angle / 2) ** 2 * h)
    ay = sa * np.diff(np.cos(freq * t))
    az = sa * np.diff(np.sin(freq * t))
    return np.stack([ax, ay, az], axis=-1)


def _coning_truth(half_angle, freq, t):
    s = np.sin(half_angle / 2)
    return np.array([np.cos(half_angle / 2), 0.0, s * np.cos(freq * t), s * np.sin(freq * t)])


def test_coning_truth_satisfies_the_quaternion_kinematics():
    a, w, t, dt = 0.02, 2 * np.pi * 5, 0.3, 1e-6
    q = _coning_truth(a, w, t)
    qdot = (_coning_truth(a, w, t + dt) - _coning_truth(a, w, t - dt)) / (2 * dt)
    omega = np.array([-2 * w * np.sin(a / 2) ** 2, -w * np.sin(a) * np.sin(w * t), w * np.sin(a) * np.cos(w * t)])
    assert qdot == pytest.approx(0.5 * quat_multiply(q, np.r_[0.0, omega]), abs=1e-7)


@pytest.mark.parametrize("coning", [True, False])
def test_four_sample_algorithm_under_pure_coning(coning):
    """One-sample update drifts at the analytic coning rate; the 4-sample one ~1000× less."""
    a, freq, h = np.radians(1.0), 2 * np.pi * 10.0, 0.01      # 1° cone at 10 Hz, 100 Hz samples
    steps = 2500                                               # 100 s at 25 Hz
    inc = _coning_increments(a, freq, h, 4 * steps).reshape(steps, 4, 3)
    q0 = _coning_truth(a, freq, 0.0)
    ins = StrapdownINS(C_from_quat(q0)[None], np.zeros(3), np.zeros(3), 4 * h, coning=coning)
    for k in range(steps):
        ins.step(inc[k][None], np.zeros((1, 4, 3)))
    q_true = _coning_truth(a, freq, 4 * h * steps)
    err = rotvec_from_quat(quat_multiply(quat_conjugate(q_true), ins.q_ned_from_body[0]))
    drift = np.linalg.norm(err) / (4 * h * steps)              # rad/s
    H = 4 * h
    # classic result for the uncompensated (one-sample over H) update, small cone angle
    analytic = 0.5 * a**2 * freq * (1 - np.sin(freq * H) / (freq * H))
    if coning:
        assert drift < 1e-3 * analytic
    else:
        assert drift == pytest.approx(analytic, rel=0.05)


def test_phi_equals_scipy_zero_order_hold(rng):
    plan = make_plan(make_scenario())
    C = plan.C_body_from_ned.T @ expm(np.cross(np.eye(3), rng.normal(scale=1e-3, size=3)))
    F = error_model.system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, C)
    A_zoh, *_ = cont2discrete((F, np.zeros((12, 1)), np.eye(12), np.zeros((12, 1))), plan.step_dt_s, method="zoh")
    disc = error_model.Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s)
    Phi = disc.transition(C)
    assert Phi == pytest.approx(A_zoh, abs=1e-15, rel=1e-12)
    # and a batch of DCMs gives the per-DCM matrices
    Phis = disc.transition(np.stack([C, C.T]))
    assert Phis[0] == pytest.approx(Phi, abs=1e-16)
