"""Multi-position alignment (issue 18): the turntable profile, its exact increments, the INS
through a slew, and the filter converging on the states one attitude cannot separate."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom, chi2

from insalign.core.rotations import C_from_rotvec, C_ned_from_body_euler
from insalign.core.units import DEG
from insalign.engine.batch import run_batch
from insalign.engine.covariance import riccati
from insalign.physics.motion import rotation_integral, sensed_rates
from insalign.scenario.config import ConfigError
from insalign.scenario.plan import make_plan

from .conftest import PERFECT_IMU, make_scenario

DRAWN = {"accel_bias_mg": 0.0, "gyro_drift_dph": 0.0, "accel_bias_sigma_mg": 1.0, "gyro_drift_sigma_dph": 0.01}


def two_positions(dwell_s: float, yaw2: float = 150.0, rate: float = 10.0) -> dict:
    return {"kind": "positions", "slew_rate_dps": rate, "positions": [
        {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": dwell_s},
        {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": yaw2, "dwell_s": dwell_s}]}


def test_profile_slews_about_its_own_axis_onto_the_next_position():
    plan = make_plan(make_scenario(motion=two_positions(2.0, yaw2=150.0, rate=10.0), duration_s=None))
    prof = plan.motion
    dwell1, slew, dwell2 = prof.segments
    # 90° at ≤ 10 °/s: 9 s = 225 steps exactly; the profile's length is the scenario's duration
    assert slew.n_steps == 225 and slew.rate_rps <= 10 * DEG * (1 + 1e-12)
    assert prof.n_steps == plan.n_steps == 50 + 225 + 50
    C2 = C_ned_from_body_euler(2 * DEG, -3 * DEG, 150 * DEG)
    np.testing.assert_allclose(prof.attitude(slew.end_step * plan.step_dt_s), C2, atol=1e-14)
    # the attitude turns about a fixed body axis: C_1ᵀ C(t) = exp([u×] ω τ) with one u
    mid = prof.attitude(np.array([2.5, 5.0, 9.0]) + dwell1.n_steps * plan.step_dt_s)
    for C, tau in zip(mid, (2.5, 5.0, 9.0), strict=True):
        np.testing.assert_allclose(dwell1.C_start.T @ C, C_from_rotvec(slew.axis_body * slew.rate_rps * tau),
                                   atol=1e-14)
    assert plan.true_attitude_q([0]).shape == (1, 4)


def test_sensed_increments_are_the_exact_integrals_of_the_rotating_rate_and_force():
    """Closed form against a fine midpoint quadrature of ω_ib^b(t) = ω u + C_b^t(t) Ω and
    f^b(t) = C_b^t(t)(−g); the midpoint rule's error per sample is ≤ h² T max|x''| / 24 with
    |x''| ≤ ω² |x|, far below the rounding bound asserted."""
    plan = make_plan(make_scenario(motion=two_positions(1.0, yaw2=170.0, rate=30.0), duration_s=None))
    prof, T = plan.motion, plan.imu_dt_s
    slew = prof.segments[1]
    first = slew.start_step * 4 - 2                # straddles the dwell → slew boundary
    n = 12
    got = sensed_rates(prof, first, n, T, plan.earth_rate_ned_rps, plan.gravity_ned)
    m = 4000
    ref = np.zeros((n, 6))
    for i in range(n):
        t = (first + i) * T + (np.arange(m) + 0.5) * T / m
        C = prof.attitude(t)                         # (m, 3, 3) C_ned_from_body
        seg_rate = np.array([prof.segment_at(tt).rate_rps for tt in t])
        w = seg_rate[:, None] * slew.axis_body + np.einsum("mji,j->mi", C, plan.earth_rate_ned_rps)
        f = np.einsum("mji,j->mi", C, -plan.gravity_ned)
        ref[i, :3], ref[i, 3:] = w.mean(axis=0), f.mean(axis=0)
    np.testing.assert_allclose(got[:, 3:], ref[:, 3:], rtol=0, atol=1e-11 * 9.8)
    np.testing.assert_allclose(got[:, :3], ref[:, :3], rtol=0, atol=1e-11 * slew.rate_rps)
    # the integral of the rotation is exact at its ends: d/dτ I = exp(−[u×]ωτ)
    u = slew.axis_body
    h = 1e-6
    dI = (rotation_integral(u, 0.5, 0.0, 1.0 + h) - rotation_integral(u, 0.5, 0.0, 1.0 - h)) / (2 * h)
    np.testing.assert_allclose(dI, C_from_rotvec(-u * 0.5), atol=1e-8)


@pytest.mark.parametrize("engine", ["compiled", "reference"])
@pytest.mark.parametrize("turn", ["yaw 90", "roll 180"])
def test_perfect_sensors_through_a_slew(engine, turn):
    """Issue 18 acceptance: |V_INS| < 1e-4 m/s and |Ψ| < 1e-7 rad after a 90° slew at 10 °/s;
    the 180° roll turns the specific force through the body, where the sculling and the
    second-order rotation term ⅙ θ×(θ×Δv) matter (without the latter: 1.4 mm/s)."""
    motion = two_positions(2.0) if turn == "yaw 90" else {"kind": "positions", "slew_rate_dps": 10.0, "positions": [
        {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 2.0},
        {"roll_deg": 180.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 2.0}]}
    plan = make_plan(make_scenario(imu=PERFECT_IMU, motion=motion, duration_s=None, attitude=None,
                                   output={"path": "unused.h5", "record_every": 1}))
    res = run_batch(plan, range(1), engine=engine)
    truth = res.truth[0]
    after = plan.motion.segments[1].end_step
    assert np.abs(truth[:, 0:3]).max() < 1e-4
    assert np.linalg.norm(truth[after:, 3:6], axis=1).max() < 1e-7


def test_two_positions_separate_tilt_from_bias_and_heading_from_drift():
    """Issue 18 acceptance (LKF with the second-order states, drawn truth, 100 runs): σ of ψ_D
    and of the horizontal accelerometer biases end below 0.3× their single-position floor, the
    filter's σ is the covariance recursion along the profile, and every ψ/∇/ε state keeps its
    3σ containment (binomial 99.9 % bound for 100 runs)."""
    n = 100
    filt = {"p0": "triad", "second_order": True}
    out = {"path": "unused.h5", "record_every": 125}
    plan = make_plan(make_scenario(imu=DRAWN, motion=two_positions(300.0), duration_s=None, filter=filt,
                                   output=out, monte_carlo={"runs": n, "n_jobs": 1}))
    res = run_batch(plan, range(n))
    single = make_plan(make_scenario(imu=DRAWN, duration_s=plan.n_steps * plan.step_dt_s, filter=filt, output=out))
    floor = riccati(single).sigma_post[-1]
    along = riccati(plan).sigma_post[-1]
    sig = res.sigma_post[:, -1].mean(axis=0)
    names = plan.layout.names
    for name in ("psi_D", "bias_x", "bias_y"):
        i = names.index(name)
        assert sig[i] < 0.3 * floor[i], (name, sig[i] / floor[i])
    np.testing.assert_allclose(sig, along, rtol=0.02)
    hidden = slice(3, 12)
    inside = (np.abs(res.error_post) <= 3 * res.sigma_post).mean(axis=(0, 1))[hidden]
    least = 1.0 - binom.ppf(0.999, n, chi2.sf(9.0, 1)) / n
    assert inside.min() >= least, dict(zip(names[hidden], inside, strict=True))
    # one position: ∇_x, ∇_y are tied to the tilt; rank 12 with the second attitude
    from insalign.engine.observability import analyse

    rep = analyse(make_scenario(motion=two_positions(300.0), duration_s=None))
    assert rep.multi.rank.rank == 12 and not rep.positions_default


SIX = [(0, 0, 0), (180, 0, 0), (90, 0, 0), (-90, 0, 0), (0, 80, 0), (0, -80, 90), (0, 0, 0)]


def test_six_positions_calibrate_the_scale_factors():
    """Issue 18 acceptance (CI size: 40 runs, 60 s dwells): with each axis turned up and down
    and slews about every axis, drawn scale factors (100 ppm) are estimated to ≤ 0.3× their prior
    σ with 3σ containment (binomial bound), and the 18 ψ/∇/ε/c/s states' ANEES at the end lies in
    its χ² band."""
    n = 40
    imu = {**DRAWN, "accel_scale_factor_sigma_ppm": 100.0, "gyro_scale_factor_sigma_ppm": 100.0}
    motion = {"kind": "positions", "slew_rate_dps": 10.0, "positions": [
        {"roll_deg": r, "pitch_deg": p, "yaw_deg": y, "dwell_s": 60.0} for r, p, y in SIX]}
    plan = make_plan(make_scenario(imu=imu, motion=motion, duration_s=None, attitude=None,
                                   filter={"p0": "triad", "second_order": True, "estimate_scale_factors": True},
                                   output={"path": "unused.h5", "record_every": 125},
                                   monte_carlo={"runs": n, "n_jobs": 1}))
    assert plan.layout.names[-6:] == ("sfa_x", "sfa_y", "sfa_z", "sfg_x", "sfg_y", "sfg_z")
    res = run_batch(plan, range(n))
    sf = slice(plan.layout.n - 6, plan.layout.n)
    s0, s1 = res.sigma_post[:, 0, sf].mean(axis=0), res.sigma_post[:, -1, sf].mean(axis=0)
    assert np.all(s1 <= 0.3 * s0), s1 / s0
    inside = (np.abs(res.error_post[..., 3:]) <= 3 * res.sigma_post[..., 3:]).mean(axis=(0, 1))
    least = 1.0 - binom.ppf(0.999, n, chi2.sf(9.0, 1)) / n
    assert inside.min() >= least, dict(zip(plan.layout.names[3:], inside, strict=True))
    k = plan.layout.n - 3
    lo, hi = chi2.ppf([0.0005, 0.9995], k * n) / n
    assert lo <= res.nees_hidden_post[:, -1].mean() <= hi


def test_profile_rules():
    with pytest.raises(ConfigError, match="differs from the motion profile's length 609 s"):
        make_scenario(motion=two_positions(300.0), duration_s=100.0)
    with pytest.raises(ConfigError, match="first_estimate assumes one attitude"):
        make_scenario(motion=two_positions(300.0), duration_s=None, filter={"jacobian": "first_estimate"})
    with pytest.raises(ConfigError, match="dwell_s must be a whole number of steps"):
        make_scenario(motion=two_positions(300.01), duration_s=None)
    with pytest.raises(ConfigError, match="need filter.estimate_scale_factors"):
        make_scenario(motion=two_positions(300.0), duration_s=None, imu={"accel_scale_factor_ppm": 50.0})
    with pytest.raises(ConfigError, match="differs from the first motion position"):
        make_scenario(motion=two_positions(300.0), duration_s=None, attitude={"yaw_deg": 10.0})
