"""Axis misalignment and k₂ (issue 35): the sensor model ``ω̃ = (I + M_g) ω + b_g``,
``f̃ = (I + M_a) f + b_a + k₂ ⊙ f²`` in the simulator, the states' Φ columns (kernel = twin =
Discretisation = finite differences of the strapdown), the EKF's compensation, and a Monte Carlo
of the six-position calibration whose consistency bands are derived here."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom, chi2

from insalign.core.rotations import quat_from_C
from insalign.core.states import (
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    GYRO_MISALIGNMENT,
    N_NAV,
    layout_for,
    misalignment_pairs,
)
from insalign.core.units import ARCSEC, DEG
from insalign.engine.batch import run_batch
from insalign.filter import kernels, plain
from insalign.physics import calibration
from insalign.physics.error_model import Discretisation, misalignment, sensed_terms, system_matrix
from insalign.physics.imu import make_simulator
from insalign.physics.sensor_model import calibration_gain
from insalign.physics.strapdown import StrapdownINS
from insalign.scenario.config import ConfigError
from insalign.scenario.plan import make_plan

from .conftest import make_scenario

W = 8
SIX = ((0.0, 0.0, 0.0), (180.0, 0.0, 0.0), (90.0, 0.0, 0.0), (-90.0, 0.0, 0.0), (0.0, 80.0, 0.0),
       (0.0, -80.0, 90.0), (0.0, 0.0, 0.0))
LAYOUT = layout_for(second_order=True, scale_factors=True, misalignment=True, k2=True)
#: tactical-size calibration terms (issue 35): σ 60″, 300 ppm, 30 µg/g²
TERMS = {"accel_scale_factor_sigma_ppm": 300.0, "gyro_scale_factor_sigma_ppm": 300.0,
         "gyro_misalignment_sigma_arcsec": 60.0, "accel_misalignment_sigma_arcsec": 60.0,
         "accel_k2_sigma_ug_per_g2": 30.0}
P0_TERMS = {"gyro_misalignment_arcsec": 60.0, "accel_misalignment_arcsec": 60.0, "accel_k2_ug_per_g2": 30.0}
DRAWN = {"accel_bias_mg": 0.0, "gyro_drift_dph": 0.0, "accel_bias_sigma_mg": 1.0, "gyro_drift_sigma_dph": 0.01}


def six_positions(dwell_s: float) -> dict:
    return {"kind": "positions", "slew_rate_dps": 10.0, "positions": [
        {"roll_deg": r, "pitch_deg": p, "yaw_deg": y, "dwell_s": dwell_s} for r, p, y in SIX]}


def calibration_scenario(n: int, dwell_s: float, kind: str = "ekf", **imu):
    return make_scenario(imu={**DRAWN, **TERMS, **imu}, motion=six_positions(dwell_s), duration_s=None,
                         attitude=None,
                         filter={"kind": kind, "p0": {"from": "triad", "accel_scale_factor_ppm": 300.0,
                                                      "gyro_scale_factor_ppm": 300.0},
                                 "second_order": True, "estimate_scale_factors": True,
                                 "estimate_misalignment": True, "estimate_k2": True},
                         output={"path": "unused.h5", "record_every": 125}, monte_carlo={"runs": n, "n_jobs": 1})


def test_the_state_groups_keep_the_calibration_files_convention():
    # one convention: component ij is M[i, j], in the calibration file's order
    assert misalignment_pairs(GYRO_MISALIGNMENT) == tuple(ij for _, ij in calibration.GYRO_MISALIGNMENT)
    assert misalignment_pairs(ACCEL_MISALIGNMENT) == tuple(ij for _, ij in calibration.ACCEL_MISALIGNMENT)
    assert all(i > j for i, j in misalignment_pairs(ACCEL_MISALIGNMENT))          # M_a lower-triangular
    mis = np.arange(1.0, 10.0) * 1e-4
    sf = np.array([1, 2, 3, 4, 5, 6]) * 1e-5
    G = calibration_gain(sf, mis)
    np.testing.assert_allclose(G[0:3, 0:3] - np.eye(3), calibration.gyro_matrix(sf[0:3], mis[0:6]), rtol=0, atol=2e-16)
    np.testing.assert_allclose(G[3:6, 3:6] - np.eye(3), calibration.accel_matrix(sf[3:6], mis[6:9]), rtol=0,
                               atol=2e-16)
    assert ACCEL_K2.display_factor * calibration.UG_PER_G2 == pytest.approx(1.0, rel=1e-15)


def test_simulated_sensor_is_the_calibration_files_forward_model_through_a_slew():
    """Noise-free increments on a turning profile equal ``calibration.sense`` of the true rate and
    force (fixed M, b, k₂) integrated over each sample (the profile's exact integrals)."""
    imu = {"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0, "gyro_drift_dph": [1.0, -2.0, 3.0],
           "accel_bias_mg": [0.5, -0.3, 0.2], "gyro_scale_factor_ppm": [100.0, -200.0, 300.0],
           "accel_scale_factor_ppm": [-150.0, 250.0, 50.0],
           "gyro_misalignment_arcsec": [10.0, -20.0, 30.0, -40.0, 50.0, -60.0],
           "accel_misalignment_arcsec": [70.0, -80.0, 90.0], "accel_k2_ug_per_g2": [40.0, -30.0, 20.0]}
    plan = make_plan(make_scenario(imu=imu, motion=six_positions(2.0), duration_s=None, attitude=None,
                                   filter={"estimate_scale_factors": True, "estimate_misalignment": True,
                                           "estimate_k2": True}))
    from insalign.core.seeds import run_streams
    from insalign.physics.motion import sensed_rates

    sim = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, [run_streams(1, 0)])
    n0 = plan.imu_site.samples_before_navigation
    sim.increments(n0 + 4 * 60)                                    # the window and into the first slew
    a, v = sim.increments(400)
    r = sensed_rates(plan.motion, 4 * 60, 400, plan.imu_dt_s, plan.earth_rate_ned_rps, plan.gravity_ned)
    cal = calibration.Calibration(
        accel_scale=np.array([-150.0, 250.0, 50.0]) * 1e-6, gyro_scale=np.array([100.0, -200.0, 300.0]) * 1e-6,
        gyro_misalignment=np.array([10.0, -20.0, 30.0, -40.0, 50.0, -60.0]) * ARCSEC,
        accel_misalignment=np.array([70.0, -80.0, 90.0]) * ARCSEC, accel_k2=np.array([40.0, -30.0, 20.0])
        * calibration.UG_PER_G2, gyro_bias=plan.gyro_drift_body, accel_bias=plan.accel_bias_body)
    w, f = calibration.sense(cal, r[:, 0:3], r[:, 3:6])
    assert np.abs(r[:, 0]).max() > 5 * DEG                      # it turns
    np.testing.assert_allclose(a[0] / plan.imu_dt_s, w, rtol=0, atol=1e-13)
    # k₂ of the sample mean f vs the mean of f²: ≤ k₂ var(f within a sample) ≪ 1e-12 m/s²
    np.testing.assert_allclose(v[0] / plan.imu_dt_s, f, rtol=0, atol=1e-11)


def test_new_terms_draw_from_their_own_stream():
    """Adding drawn misalignments and k₂ leaves every other draw of a run unchanged."""
    from insalign.core.seeds import run_streams

    base = {**DRAWN, "accel_scale_factor_sigma_ppm": 300.0, "gyro_scale_factor_sigma_ppm": 300.0}
    p1 = make_plan(make_scenario(imu=base))
    p2 = make_plan(make_scenario(imu={**base, **TERMS}))
    s1, s2 = (make_simulator(p.imu_site, p.imu_truth, p.sensor_spec, [run_streams(7, r) for r in range(3)])
              for p in (p1, p2))
    np.testing.assert_array_equal(s1.bias_turn_on, s2.bias_turn_on)
    np.testing.assert_array_equal(s1.scale_factor, s2.scale_factor)
    np.testing.assert_array_equal(s1.draw(50), s2.draw(50))
    assert s1.misalignment is None and s2.misalignment.shape == (3, 9)
    # the misalignment σ is 60″: 27 draws of |z| < 5
    assert 0 < np.abs(s2.misalignment).max() < 5 * 60 * ARCSEC


def test_sensed_rows_kernel_equals_its_twin_and_the_transition_matrix(rng):
    lay = LAYOUT
    terms = sensed_terms(lay)
    assert len(terms) == 12
    C = np.moveaxis(np.linalg.qr(rng.standard_normal((W, 3, 3)))[0], 0, -1).copy()
    fb, wb = rng.standard_normal((3, W)) * 9.8, rng.standard_normal((3, W)) * 0.2
    disc = Discretisation.build(np.array([3e-5, 0.0, -2e-5]), np.array([0.0, 0.0, 9.79]), 0.04, lay)
    M = np.zeros((N_NAV, lay.n - N_NAV, W))
    kernels.constant_rows(disc.constant_rows(), M, W)                      # the c columns, as the loop
    kernels.transition_rows(C, disc.Gamma, M, W)
    sa, sg = lay.slice("accel_scale").start, lay.slice("gyro_scale").start
    kernels.scale_factor_rows(M, fb, wb, sa, sg, W)
    Mk, Mp = M.copy(), M.copy()
    kernels.sensed_rows(Mk, fb, wb, terms, W)
    plain.sensed_rows(Mp, fb, wb, terms, W)
    np.testing.assert_array_equal(Mk, Mp)
    Phi = disc.transition(np.moveaxis(C, -1, 0), None, fb.T, wb.T)          # (W, n, n)
    np.testing.assert_allclose(np.moveaxis(Mk, -1, 0), Phi[:, :N_NAV, N_NAV:], rtol=1e-15, atol=1e-15)
    # F: m_g,ij is −D[:, i] ω_j in ψ̇; m_a,ij is D[:, i] f_j in ΔV̇; k₂_i is D[:, i] f_i²
    F = system_matrix(np.zeros(3), np.array([0.0, 0.0, 9.79]), C[..., 0], lay, f_body=fb[:, 0], w_body=wb[:, 0])
    D = C[..., 0]
    for k, (i, j) in enumerate(misalignment_pairs(GYRO_MISALIGNMENT)):
        np.testing.assert_array_equal(F[3:6, lay.slice(GYRO_MISALIGNMENT).start + k], -D[:, i] * wb[j, 0])
    for k, (i, j) in enumerate(misalignment_pairs(ACCEL_MISALIGNMENT)):
        np.testing.assert_array_equal(F[0:3, lay.slice(ACCEL_MISALIGNMENT).start + k], D[:, i] * fb[j, 0])
    for i in range(3):
        np.testing.assert_array_equal(F[0:3, lay.slice(ACCEL_K2).start + i], D[:, i] * fb[i, 0] ** 2)


def test_compensation_kernel_equals_its_twin_and_inverts_the_sensor_model(rng):
    """The EKF's compensation ``K̂⁻¹(x̃ − b̂ − k̂₂ f̃²)`` with K̂ = I + M̂ recovers the true increments of a
    sensor with exactly those terms (to the k₂ f̃² − f² approximation, ≤ 2 k₂ |M f| f)."""
    lay = LAYOUT
    T = 0.01
    n_cal = lay.n_calibration
    assert n_cal == 24
    calib = np.zeros((n_cal, W))
    calib[0:3] = rng.standard_normal((3, W)) * 1e-2                         # ∇̂, m/s²
    calib[3:6] = rng.standard_normal((3, W)) * 1e-5                         # ε̂, rad/s
    calib[6:12] = rng.standard_normal((6, W)) * 3e-4                        # ŝ_a, ŝ_g
    g0, a0, k0 = (lay.calibration_start(g) for g in (GYRO_MISALIGNMENT, ACCEL_MISALIGNMENT, ACCEL_K2))
    assert (g0, a0, k0) == (12, 18, 21)
    calib[g0:g0 + 9] = rng.standard_normal((9, W)) * 60 * ARCSEC
    calib[k0:k0 + 3] = rng.standard_normal((3, W)) * 30 * calibration.UG_PER_G2
    w_true, f_true = rng.standard_normal((4, 3, W)) * 0.2, rng.standard_normal((4, 3, W)) * 9.8
    sf = np.concatenate([calib[9:12], calib[6:9]]).T
    mis = np.concatenate([calib[g0:g0 + 6], calib[a0:a0 + 3]]).T
    K = calibration_gain(sf, mis)                                                      # (W, 6, 6)
    a = (np.einsum("wij,sjw->siw", K[:, 0:3, 0:3], w_true) + calib[3:6][None]) * T
    f = (np.einsum("wij,sjw->siw", K[:, 3:6, 3:6], f_true) + calib[0:3][None]
         + calib[k0:k0 + 3][None] * f_true**2) * T
    comp = np.array([g0, a0, k0])
    ak, fk, ap, fp = a.copy(), f.copy(), a.copy(), f.copy()
    kernels.compensate(ak, fk, calib, comp, T, W)
    plain.compensate(ap, fp, calib, comp, T, W)
    np.testing.assert_allclose(ak, ap, rtol=0, atol=1e-15 * np.abs(a).max())
    np.testing.assert_allclose(fk, fp, rtol=0, atol=1e-15 * np.abs(f).max())
    np.testing.assert_allclose(ak / T, w_true, rtol=0, atol=1e-14)
    bound = 2 * np.abs(calib[k0:k0 + 3]).max() * 30 * 9.8 * 3e-3 * 9.8            # 2 k₂ |δf| |f|, generous
    assert np.abs(fk / T - f_true).max() <= bound


@pytest.mark.parametrize("group,component", [(GYRO_MISALIGNMENT, 2), (GYRO_MISALIGNMENT, 0),
                                             (ACCEL_MISALIGNMENT, 2), (ACCEL_K2, 1), (ACCEL_K2, 2)])
def test_phi_columns_are_the_finite_differences_of_the_strapdown(group, component):
    """A term m of the sensor model perturbs the INS's velocity and attitude after k steps of a slew
    by Π Φ's column of m times m (linear in m): the strapdown with the sensed increments of
    ``(I + M) r + k₂ r²`` against the same with m = 0, compared with the Φ columns (mean sensed
    value per step, as the loop). A swapped i/j or a missing power fails by O(1)."""
    plan = make_plan(make_scenario(motion=six_positions(1.0), duration_s=None, attitude=None,
                                   imu={"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0, "gyro_drift_dph": 0.0,
                                        "accel_bias_mg": 0.0},
                                   filter={"estimate_scale_factors": True, "estimate_misalignment": True,
                                           "estimate_k2": True, "p0": P0_TERMS}))
    from insalign.physics.motion import sensed_rates

    lay = plan.layout
    state = lay.slice(group).start + component
    prof, T = plan.motion, plan.imu_dt_s
    k0, k = 25, 150                                                # 1 s dwell, then 6 s of the roll slew
    r = sensed_rates(prof, 4 * k0, 4 * k, T, plan.earth_rate_ned_rps, plan.gravity_ned)
    h = 300 * calibration.UG_PER_G2 if group is ACCEL_K2 else 200 * ARCSEC
    x = np.zeros(lay.n)
    x[state] = h
    mis = np.zeros(9)
    k2 = np.zeros(3)
    if group is ACCEL_K2:
        k2[component] = h
    else:
        mis[component + (0 if group is GYRO_MISALIGNMENT else 6)] = h
    G = calibration_gain(np.zeros(6), mis)
    sensed = r @ G.T
    sensed[:, 3:6] += k2 * r[:, 3:6] ** 2
    C0 = prof.attitude(np.array([k0 * plan.step_dt_s]))[0]
    out = []
    for rates in (r, sensed):
        ins = StrapdownINS(C0[None], plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
        for s in range(k):
            blk = rates[4 * s:4 * s + 4] * T
            ins.step(blk[None, :, 0:3], blk[None, :, 3:6])
        out.append((ins.v_ned[0].copy(), ins.C_ned_from_body[0].copy()))
    dv = out[1][0] - out[0][0]
    dpsi = misalignment(out[1][1], quat_from_C(out[0][1]))
    # the error-state prediction along the unperturbed trajectory
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, lay)
    ins = StrapdownINS(C0[None], plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    for s in range(k):
        blk = r[4 * s:4 * s + 4]
        Cs = ins.C_ned_from_body[0].copy()
        ins.step(blk[None, :, 0:3] * T, blk[None, :, 3:6] * T)
        Cm = 0.5 * (Cs + ins.C_ned_from_body[0])
        mean = blk.mean(axis=0)
        Phi = disc.transition(Cm[None], None, mean[None, 3:6], mean[None, 0:3])[0]
        x = Phi @ x
    pred = np.concatenate([x[0:3], x[3:6]])
    # the filter's ΔV is INS − true, ψ the INS attitude's misalignment: the perturbed INS is "INS"
    got = np.concatenate([dv, dpsi])
    scale = np.abs(pred).max()
    assert scale > 0
    # linear in h: what is left is O(h²) and the midpoint linearisation's O(T²ω²), ≪ 2 % here
    np.testing.assert_allclose(got, pred, rtol=0, atol=0.02 * scale)


def test_calibration_term_rules():
    with pytest.raises(ConfigError, match="estimate_misalignment needs estimate_scale_factors"):
        make_scenario(filter={"estimate_misalignment": True})
    with pytest.raises(ConfigError, match="need filter.estimate_misalignment"):
        make_scenario(motion=six_positions(2.0), duration_s=None, attitude=None,
                      imu={"gyro_misalignment_sigma_arcsec": 60.0, "gyro_scale_factor_sigma_ppm": 1.0},
                      filter={"estimate_scale_factors": True})
    with pytest.raises(ConfigError, match="P\\(0\\) must be positive definite"):
        make_scenario(filter={"estimate_scale_factors": True, "estimate_k2": True})


def test_static_scenario_puts_the_misalignment_in_the_effective_bias():
    """At rest without misalignment states a misalignment is a constant bias: the truth of the
    bias states is ∇0 + (M_a f)_off + k₂ f² (the filter estimates what it can see)."""
    imu = {"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0, "accel_misalignment_arcsec": [600.0, -300.0, 200.0],
           "accel_k2_ug_per_g2": [0.0, 0.0, 50.0]}
    plan = make_plan(make_scenario(imu=imu, duration_s=2.0))
    from insalign.core.seeds import run_streams

    sim = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, [run_streams(1, 0)])
    f = plan.C_body_from_ned @ -plan.gravity_ned
    M = calibration.accel_matrix(np.zeros(3), np.array([600.0, -300.0, 200.0]) * ARCSEC)
    expect = plan.accel_bias_body + M @ f + np.array([0, 0, 50.0]) * calibration.UG_PER_G2 * f**2
    np.testing.assert_allclose(sim.bias[0], expect, rtol=0, atol=1e-15)
    _, dv = sim.increments(8)
    np.testing.assert_allclose(dv[0] / plan.imu_dt_s, np.broadcast_to(f + expect, (8, 3)), rtol=0, atol=1e-12)


def test_six_position_monte_carlo_is_consistent_on_every_calibration_term():
    """Issue 35 acceptance, CI size (24 runs, 30-s dwells, EKF with the terms fed back): drawn
    misalignments (60″), scale factors (300 ppm) and k₂ (30 µg/g²); at the end the ANEES of the
    calibration block (bias, drift, scale factors, misalignments, k₂: 24 states) lies in its
    N-run χ² band, and per state at most k runs are outside ±3σ, k the binomial(N, 0.0027)
    quantile at family-wise 1 % over the 24 states."""
    n = 24
    plan = make_plan(calibration_scenario(n, 30.0))
    lay = plan.layout
    res = run_batch(plan, range(n))
    cal = np.array(lay.calibration_states)
    assert len(cal) == 24
    e = res.error_post[:, -1][:, cal]
    P = res.arrays["P_post_final"][:, cal][:, :, cal]
    nees = np.einsum("bi,bi->b", e, np.linalg.solve(P, e[..., None])[..., 0])
    lo, hi = chi2.ppf([0.005, 0.995], len(cal) * n) / n
    assert lo <= nees.mean() <= hi, (lo, nees.mean(), hi)
    z = np.abs(e) / np.sqrt(np.diagonal(P, axis1=1, axis2=2))
    k = binom.ppf(1 - 0.01 / len(cal), n, 2 * chi2.sf(9.0, 1) / 2)
    outside = (z > 3).sum(axis=0)
    assert outside.max() <= k, dict(zip(np.array(lay.names)[cal], outside, strict=True))


def test_positions_may_point_an_axis_straight_up_or_down():
    """pitch ±90° in motion.positions (the x axis vertical): the profile ends each slew on the
    position's DCM; the first position (the scenario attitude) keeps |pitch| < 90°."""
    from insalign.core.rotations import C_ned_from_body_euler

    motion = {"kind": "positions", "slew_rate_dps": 10.0, "positions": [
        {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 2.0},
        {"roll_deg": 0.0, "pitch_deg": 90.0, "yaw_deg": 0.0, "dwell_s": 2.0},
        {"roll_deg": 0.0, "pitch_deg": -90.0, "yaw_deg": 0.0, "dwell_s": 2.0}]}
    plan = make_plan(make_scenario(motion=motion, duration_s=None, attitude=None))
    prof = plan.motion
    for seg, pitch in ((prof.segments[2], 90.0), (prof.segments[4], -90.0)):
        np.testing.assert_allclose(seg.C_start, C_ned_from_body_euler(0.0, pitch * DEG, 0.0), atol=1e-14)
        # the x axis is vertical: it senses ∓g
        f_x = (seg.C_start.T @ -plan.gravity_ned)[0]
        assert abs(abs(f_x) - plan.gravity_mps2) < 1e-9
    with pytest.raises(ConfigError, match="pitch_deg"):
        make_scenario(motion={**motion, "positions": [{**motion["positions"][1]}]}, duration_s=None, attitude=None)


def test_covariance_names_the_terms_a_sequence_does_not_calibrate():
    from insalign.engine.covariance import CovarianceHistory, calibration_verdict

    lay = LAYOUT
    s0 = np.ones(lay.n)
    s1 = np.full(lay.n, 0.1)
    k2 = lay.slice(ACCEL_K2)
    s1[k2] = [0.92, 0.4, 0.63]
    s1[lay.slice("accel_bias")] = 0.9                      # a bias is no calibration term of the sequence
    h = CovarianceHistory(np.zeros(2), np.stack([s0, s1]), np.stack([s0, s1]), np.eye(lay.n))
    assert calibration_verdict(lay, h) == ("not calibrated by this sequence (σ(T)/σ(0) > 0.5): "
                                           "k₂_x 0.92, k₂_z 0.63")
    s1[k2] = 0.5
    h = CovarianceHistory(np.zeros(2), np.stack([s0, s1]), np.stack([s0, s1]), np.eye(lay.n))
    assert calibration_verdict(lay, h).startswith("every scale factor, misalignment and k₂ calibrated")
    assert calibration_verdict(layout_for(scale_factors=True), h) is None      # no misalignment or k₂ states
