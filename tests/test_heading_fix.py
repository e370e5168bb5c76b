"""The external heading fix (``heading_fix``), the measurement added through the table's seam.

* H is ∂yaw/∂ψ of the INS attitude: at pitch 80° a tilt error is 5.7 times a heading error, and
  the row the kernels write agrees with central differences of the exact yaw to 1e-7 (the
  rounding of the difference, ε·π/δ ≈ 1e-9, and its truncation, δ² tan³θ ≈ 2e-10, are far below);
* the compiled z and row kernels equal their plain twins, a NaN fix giving z = 0 and a zero row;
* a fix every n steps is NaN between, whatever the chunking; its draws are a stream of its own;
* ANEES in band with the fix on: a static run at pitch 80° and a six-position run (CI size). N
  runs give N·ANEES ~ χ²(N n) at each record (the runs are independent); four records are
  checked, so each gets α/4 of a family-wise α = 1 %.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from insalign.core.rotations import C_from_rotvec, C_ned_from_body_euler
from insalign.core.seeds import STREAMS, run_streams
from insalign.engine.batch import run_batch
from insalign.physics import measurements as ms
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan

from .conftest import ROOT

DEG = np.pi / 180.0
ALPHA = 0.01          #: family-wise, over the records checked in one run
RECORDS = 4           #: records checked per run (Bonferroni)


def _yaw(C):
    return np.arctan2(C[1, 0], C[0, 0])


@pytest.mark.parametrize(("roll", "yaw"), [(0.0, 0.0), (30.0, 0.0), (-20.0, 135.0), (10.0, -100.0)])
def test_the_rows_are_the_yaw_derivative_at_pitch_80(roll, yaw):
    C = C_ned_from_body_euler(roll * DEG, 80.0 * DEG, yaw * DEG)
    h = ms.heading_rows(C)
    d = 1e-6
    fd = np.empty(3)
    for j in range(3):
        e = np.zeros(3)
        e[j] = d
        # D_p^b = D_p^t D_t^b with D_p^t = exp(−[ψ×]): the INS attitude for a misalignment ψ
        up, down = C_from_rotvec(-e) @ C, C_from_rotvec(e) @ C
        fd[j] = (_yaw(up) - _yaw(down)) / (2 * d)
    np.testing.assert_allclose(h, fd, rtol=0, atol=1e-7)
    # not the level row [0, 0, −1]: the north/east tilt enters as −tan θ (cos ψ, sin ψ)
    np.testing.assert_allclose(np.hypot(h[0], h[1]), np.tan(80.0 * DEG), rtol=1e-12)


def _attitudes(rng, W):
    C = np.stack([C_ned_from_body_euler(*(rng.uniform(-1, 1, 3) * [np.pi, 1.5, np.pi])) for _ in range(W)])
    return np.ascontiguousarray(np.moveaxis(C, 0, -1))                   # (3, 3, W)


def test_the_kernels_equal_their_twins_and_a_missing_fix_is_a_zero_row(rng):
    W, B, n, m = 8, 6, 3, 4
    C = _attitudes(rng, W)
    samples = rng.uniform(-np.pi, np.pi, (B, n, m))
    samples[2, 1, 3] = np.nan
    parts = np.array([[ms.VELOCITY, 0], [ms.HEADING_FIX, 3]], dtype=np.int64)
    Hc = np.zeros((m, 6))
    Hc[:3, :3] = np.eye(3)
    v, consts = rng.standard_normal((3, W)), np.zeros(m)
    for i in range(n):
        z, zt = np.empty((m, W)), np.empty((m, W))
        H, Ht = np.empty((m, 6, W)), np.empty((m, 6, W))
        ms.aiding_z_lanes(parts, v, C, samples, consts, i, 0, B, z, W)
        ms.aiding_z_lanes_numpy(parts, v, C, samples, consts, i, 0, B, zt, W)
        ms.aiding_rows_lanes(parts, C, Hc, samples, i, 0, B, H, W)
        ms.aiding_rows_lanes_numpy(parts, C, Hc, samples, i, 0, B, Ht, W)
        np.testing.assert_allclose(z, zt, rtol=0, atol=1e-15)
        np.testing.assert_allclose(H, Ht, rtol=1e-15, atol=1e-15)
        assert np.all(np.abs(z[3]) <= np.pi)                               # wrapped
        lanes = np.minimum(np.arange(W), B - 1)
        gone = np.isnan(samples[lanes, i, 3])
        assert np.all(z[3, gone] == 0) and np.all(H[3, :, gone] == 0)
        assert np.all(H[:3] == Hc[:3, :, None])                              # the constant rows kept
        assert np.all(H[3, 5, ~gone] == -1.0)


def _fix(every=1, noise=0.01, max_pitch=85.0):
    spec = ms.HeadingFixSpec(0.01, noise, every, max_pitch * DEG)
    return ms.HeadingFix(spec, C_ned_from_body_euler(0.0, 10.0 * DEG, 60.0 * DEG).T)


def test_a_fix_every_n_steps_is_missing_between_whatever_the_chunks():
    aiding = ms.Aiding([_fix(every=5)])
    whole = aiding.samples([run_streams(3, 0)], 20)
    streams = [run_streams(3, 0)]
    parts = np.concatenate([aiding.samples(streams, 7, k0=0), aiding.samples(streams, 13, k0=7)], axis=1)
    np.testing.assert_array_equal(whole, parts)
    have = ~np.isnan(whole[0, :, 0])
    np.testing.assert_array_equal(np.flatnonzero(have) + 1, [5, 10, 15, 20])      # steps k = 5, 10, …


def test_the_fix_follows_the_true_yaw_and_stops_near_vertical():
    fix = _fix(noise=0.0, max_pitch=85.0)
    C_nb = np.stack([C_ned_from_body_euler(0.0, p * DEG, 30.0 * DEG) for p in (0.0, 84.0, 86.0, -86.0)])
    out = fix.simulate([run_streams(1, 0)], 4, np.swapaxes(C_nb, -1, -2)[None])
    np.testing.assert_allclose(out[0, :2, 0], 30.0 * DEG, rtol=1e-12)
    assert np.all(np.isnan(out[0, 2:, 0]))


def test_its_draws_are_a_stream_of_its_own():
    s = run_streams(7, 2)
    first = s["imu"].standard_normal(4)
    t = run_streams(7, 2)
    t["heading_fix"].standard_normal(100)                   # asked for first: the others are as they were
    np.testing.assert_array_equal(t["imu"].standard_normal(4), first)
    assert "heading_fix" not in STREAMS
    a, b = run_streams(7, 2)["heading_fix"].standard_normal(3), run_streams(7, 3)["heading_fix"].standard_normal(3)
    assert not np.allclose(a, b)


def _anees_in_band(plan, N):
    res = run_batch(plan, np.arange(N))
    n = plan.layout.n
    K = res.nees_post.shape[1]
    rows = np.linspace(K // RECORDS, K - 1, RECORDS).astype(int)
    a = res.nees_post[:, rows].mean(axis=0)
    a_lo, a_hi = (chi2.ppf(q, N * n) / N for q in (ALPHA / RECORDS / 2, 1 - ALPHA / RECORDS / 2))
    assert np.all((a > a_lo) & (a < a_hi)), (a, a_lo, a_hi)
    return res


def test_anees_is_in_band_on_a_static_run_pitched_80_degrees():
    """drawn-triad (truth drawn from P(0)) at pitch 80° with a 0.05° fix every 0.2 s, 16 runs, 60 s."""
    N = 16
    plan = make_plan(load_scenario(ROOT / "configs/assignment/drawn-triad.yaml", overrides={
        "monte_carlo.runs": N, "attitude.pitch_deg": 80.0, "duration_s": 60.0, "output.record_every": 25,
        "heading_fix.enabled": True, "heading_fix.sigma_deg": 0.05, "heading_fix.every_s": 0.2}))
    H = ms.Aiding.of(plan.aiding_spec).H
    assert plan.n_meas == 4 and np.hypot(H[3, 3], H[3, 4]) > 5               # tilted: tan 80° = 5.7
    res = _anees_in_band(plan, N)
    # the fix observes the heading: its σ falls well below TRIAD's (≈ 0.04°)
    assert res.sigma_post[:, -1, 5].mean() < 0.01 * DEG


def test_anees_is_in_band_on_a_six_position_run_with_the_fix():
    """configs/assignment/six-position.yaml with a 0.05° fix at every step, 8 runs, 15-s dwells."""
    N = 8
    sc = load_scenario(ROOT / "configs/assignment/six-position.yaml", overrides={"monte_carlo.runs": N})
    positions = [{**p.model_dump(), "dwell_s": 15.0} for p in sc.motion.positions]
    plan = make_plan(load_scenario(ROOT / "configs/assignment/six-position.yaml", overrides={
        "monte_carlo.runs": N, "motion.positions": positions, "output.record_every": 125,
        "heading_fix.enabled": True, "heading_fix.sigma_deg": 0.05}))
    assert plan.moving and plan.n_meas == 4
    _anees_in_band(plan, N)


def test_the_covariance_mode_takes_the_fix_at_its_rate_and_attitude():
    """``align covariance``'s Riccati recursion (H at the true attitude, zero rows between fixes)
    against the engine's own P (H at the INS attitude, which ``alignment: given`` with ψ0 = 0 holds
    at the true one to the drift, ≈ 1e-7 rad in 20 s: σ agree to 1e-4); a fix at every step (5
    times as many) leaves the σ of the combination it measures, h ψ, well below (≈ 1/√5)."""
    from insalign.engine.covariance import riccati

    over = {"monte_carlo.runs": 1, "attitude.pitch_deg": 80.0, "duration_s": 20.0, "output.record_every": 5,
            "ins.alignment": "given", "ins.initial_misalignment_deg": 0.0,
            "heading_fix.enabled": True, "heading_fix.sigma_deg": 0.05, "heading_fix.every_s": 0.2}
    plan = make_plan(load_scenario(ROOT / "configs/default.yaml", overrides=over))
    hist = riccati(plan)
    res = run_batch(plan, np.arange(1))
    np.testing.assert_allclose(hist.sigma_post, res.sigma_post[0], rtol=1e-4)
    every = make_plan(load_scenario(ROOT / "configs/default.yaml", overrides={**over, "heading_fix.every_s": None}))
    h = ms.heading_rows(plan.C_body_from_ned.T)

    def sigma_h(history):
        return np.sqrt(h @ history.P_post_final[3:6, 3:6] @ h)

    assert sigma_h(riccati(every)) < 0.6 * sigma_h(hist)
