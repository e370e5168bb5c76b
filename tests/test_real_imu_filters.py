"""Filters for real IMUs (issue 25): the turn-on bias and the bias instability as separate states,
and the EKF with every state (second-order terms, scale factors fed back, the reset's Jacobian).

CI-sized runs of the report's experiments (``configs/assignment/``); the full-size figures are in
the closing note. Every band is derived: with N independent runs of a consistent filter,
``Σ_runs (e/σ)²`` of a state at one record is χ²_N, and the hidden-state NEES summed over the runs
is χ² with N·n degrees of freedom; the bands are two-sided 99.9 %.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from insalign.core.states import ACCEL_INSTABILITY, ACCEL_SCALE, layout_for
from insalign.engine.batch import run_batch
from insalign.physics.imu_spec import bias_rates_rps, spec_from_config
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan, split_instability

from .conftest import ROOT

CONFIGS = ROOT / "configs" / "assignment"
P = 0.001                                              # two-sided tail of every band


def _plan(name: str, runs: int, **overrides):
    sc = load_scenario(CONFIGS / f"{name}.yaml", overrides={"monte_carlo.runs": runs, "monte_carlo.n_jobs": 1,
                                                            **overrides})
    return make_plan(sc)


def _hidden_anees_band(n_runs: int, n_states: int) -> tuple[float, float]:
    dof = n_runs * n_states
    return chi2.ppf(P / 2, dof) / n_runs, chi2.ppf(1 - P / 2, dof) / n_runs


def _z2_upper(n_runs: int) -> float:
    """Upper 99.95 % point of Σ (e/σ)² over n independent runs, per run."""
    return chi2.ppf(1 - P / 2, n_runs) / n_runs


def test_turn_on_plus_instability_is_consistent_where_one_gauss_markov_state_is_not():
    """Turn-on σ 0.3 mg / 0.003 °/h plus an instability of 0.05 mg / 0.005 °/h (τ_c 300 s), 32 runs
    of 300 s: with both as states the NEES of ψ, ∇, ε, ∇ᴳᴹ, εᴳᴹ (15 states, full P) summed over the
    runs lies in its χ² band at the end; with one Gauss–Markov state for their sum (the constant part
    decays in the model) the same runs are far above it."""
    n = 32
    over = {"duration_s": 300.0, "output.record_every": 125}
    plan = _plan("tactical-turn-on-plus-instability", n, **over)
    assert plan.layout.has(ACCEL_INSTABILITY) and plan.layout.n == 18
    res = run_batch(plan, range(n))
    lo, hi = _hidden_anees_band(n, 15)
    anees = res.arrays["nees_hidden_post"][:, -1].mean()
    assert lo <= anees <= hi, (anees, lo, hi)
    # the instability states alone: their e/σ over the runs, each inside its χ²_N band
    gm = plan.layout.slice(ACCEL_INSTABILITY).start
    z2 = (res.error_post[:, -1, gm:] / res.sigma_post[:, -1, gm:]) ** 2
    assert np.all(z2.mean(axis=0) <= _z2_upper(n)), z2.mean(axis=0)

    old = run_batch(_plan("tactical-turn-on-plus-instability", n, **over, **{"filter.bias_model": "gauss_markov"}),
                    range(n))
    assert old.arrays["nees_hidden_post"][:, -1].mean() > 2 * _hidden_anees_band(n, 9)[1]


def test_the_instability_prior_shares_the_coarse_alignments_correlations_in_proportion():
    """P(0) of turn_on_plus_instability: the two parts of each sensor error sum to the total the
    TRIAD map saw (the same covariance of b₀ + g with every other state), are independent of each
    other, and the instability's σ is σ_GM; Q_d's instability diagonal is the exact AR(1)'s."""
    plan = _plan("tactical-turn-on-plus-instability", 2)
    P0 = plan.P0
    gm = plan.layout.slice(ACCEL_INSTABILITY).start
    b, g = np.arange(6, 12), np.arange(gm, gm + 6)
    T = np.zeros((18, 18))                               # (nav, b₀ + g, …) ← (nav, b₀, g)
    T[:6, :6] = np.eye(6)
    T[b, b] = 1.0
    T[b, g] = 1.0
    total = T @ P0 @ T.T
    sc = load_scenario(CONFIGS / "tactical-turn-on-plus-instability.yaml",
                       overrides={"filter.bias_model": "random_constant"})
    ref = make_plan(sc).P0                               # the total as one random constant
    np.testing.assert_allclose(total[:12, :12], ref, rtol=1e-12, atol=1e-30)
    spec = plan.sensor_spec
    sig_gm = np.concatenate([spec.gm_sigma[3:6], spec.gm_sigma[0:3]])
    np.testing.assert_allclose(np.sqrt(np.diag(P0)[g]), sig_gm, rtol=1e-12)
    np.testing.assert_allclose(P0[np.ix_(b, g)], 0.0, atol=1e-14 * sig_gm.max() ** 2)
    # Q_d (from the spec, Van Loan over the whole layout): the instability's diagonal is σ²(1 − φ²)
    rate = bias_rates_rps(spec, "turn_on_plus_instability")
    np.testing.assert_allclose(np.diag(plan.process_noise)[g], sig_gm ** 2 * -np.expm1(-2 * rate * plan.step_dt_s),
                               rtol=1e-6)
    # and with typed σ for the other states the same AR(1) diagonal
    typed = make_plan(load_scenario(CONFIGS / "tactical-turn-on-plus-instability.yaml",
                                    overrides={"filter.qd": {"from": "sigmas"}}))
    np.testing.assert_allclose(typed.qd_sigma[g] ** 2, np.diag(plan.process_noise)[g], rtol=1e-6)


def test_split_instability_of_a_diagonal_prior():
    """The split of a plain diagonal prior: b₀ gets (1 − r) of the variance, g gets r, nothing else moves."""
    lay = layout_for(instability=True)
    P = np.diag(np.arange(1.0, 19.0))
    P[12:, 12:] = 0.0
    gm_var = np.full(6, 2.0)
    S = split_instability(P, lay, gm_var)
    np.testing.assert_allclose(np.diag(S)[6:12], np.arange(7.0, 13.0) - 2.0)
    np.testing.assert_allclose(np.diag(S)[12:], 2.0)
    np.testing.assert_allclose(S[:6, :6], P[:6, :6])
    np.testing.assert_allclose(S - np.diag(np.diag(S)), 0.0, atol=1e-13)           # b₀, g independent


def test_the_instability_has_its_own_spec_on_every_axis():
    spec = spec_from_config(load_scenario(CONFIGS / "tactical-turn-on-plus-instability.yaml").imu, 0.01)
    assert np.all(spec.gm_sigma > 0) and np.all(np.isfinite(spec.gm_tau_s))


def _final_z2(res, states):
    e, s = res.error_post[:, -1, states], res.sigma_post[:, -1, states]
    return ((e / s) ** 2).mean(axis=0)


@pytest.mark.parametrize("second_order", [True, False], ids=["with-c", "without-c"])
def test_ekf_two_position_with_the_second_order_states_is_not_optimistic(second_order):
    """EKF two-position (drawn 1 mg / 0.01 °/h, 24 runs): with the second-order states moved at each
    reset and P mapped through the reset, every ψ, ∇, ε state's Σ(e/σ)² over the runs at the end is
    below its χ²_N upper band; without them ∇_z is far above (the second-order specific force
    ½ g |Ψ_h|² of the first position is taken for ∇_z; 82 % in ±3σ at full size)."""
    n = 24
    plan = _plan("ekf-two-position", n, **{"filter.second_order": second_order, "output.record_every": 125})
    assert plan.kind == "ekf" and plan.reset_covariance == "jacobian" and not plan.zupt
    res = run_batch(plan, range(n))
    z2 = _final_z2(res, slice(3, 12))
    if second_order:
        assert np.all(z2 <= _z2_upper(n)), z2
    else:
        assert z2[8 - 3] > 2 * _z2_upper(n), z2                  # ∇_z


def test_ekf_six_position_feeds_the_scale_factors_back_with_the_lkfs_sigma():
    """EKF six-position (12 runs): the calibration holds the scale factors (12 components), the EKF's
    scale-factor σ at the end is within 5 % of the LKF's on the same runs, and its scale-factor
    errors are not optimistic (Σ(e/σ)² over the runs below the χ²_N band)."""
    n = 12
    over = {"output.record_every": 125}
    ekf = _plan("ekf-six-position", n, **over)
    lkf = _plan("six-position", n, **over)
    re, rl = run_batch(ekf, range(n)), run_batch(lkf, range(n))
    assert re.arrays["calibration"].shape[-1] == 12
    sa = ekf.layout.slice(ACCEL_SCALE).start
    sl = slice(sa, sa + 6)
    ratio = re.sigma_post[:, -1, sl].mean(axis=0) / rl.sigma_post[:, -1, sl].mean(axis=0)
    assert np.all(np.abs(ratio - 1) < 0.05), ratio
    assert np.all(_final_z2(re, sl) <= _z2_upper(n)), _final_z2(re, sl)
    # the fed-back scale factors are what the INS compensates with: the calibration's own estimate
    # minus the truth is the recorded error (e = −(what is left), exactly)
    cal = re.arrays["calibration"][:, -1, 6:12]
    s_true = re.truth[:, 0, sl]                           # before any reset: the scale factors themselves
    np.testing.assert_allclose(re.error_post[:, -1, sl], -(s_true - cal) / (1 + cal), rtol=1e-9, atol=1e-15)


def test_qd_from_the_spec_is_each_runs_own_at_its_coarse_attitude():
    """``qd: from_imu`` with unequal per-axis densities: each run's Q_d is the spec's Van Loan Q_d at
    the run's own TRIAD attitude (what the filter knows, as its P(0)), not the true attitude's; a
    filter 30° off in heading gets a visibly different Q_d. The engine's lanes hold exactly these."""
    from insalign.core.rotations import C_from_rotvec
    from insalign.engine.setup import make_setup
    from insalign.filter.loop import from_lanes
    from insalign.scenario.plan import spec_process_noise

    sc = load_scenario(CONFIGS / "base.yaml", overrides={
        "monte_carlo.runs": 3, "imu.gyro_noise_dph": [0.01, 0.03, 0.1], "imu.accel_noise_mg": [0.02, 0.05, 0.2],
        "filter.qd": "from_imu", "duration_s": 10.0})
    plan = make_plan(sc)
    setup = make_setup(plan, np.arange(3))
    qd, Q_off = (from_lanes(a, 3) for a in (setup.qd, setup.Q_off))
    for b in range(3):
        want = spec_process_noise(sc, plan.sensor_spec, plan.layout, setup.C_first[b], plan.step_dt_s, None)
        np.testing.assert_array_equal(qd[b], np.diag(want))
        np.testing.assert_array_equal(Q_off[b] + np.diag(qd[b]), want)
    C_true = plan.C_body_from_ned.T
    turned = C_from_rotvec(np.array([0.0, 0.0, np.radians(30.0)])) @ C_true
    Q_true, Q_turned = plan.process_noise, plan.process_noise_at(turned[None])[0]
    np.testing.assert_array_equal(plan.process_noise_at(C_true[None])[0], Q_true)
    assert np.abs(np.diag(Q_turned) - np.diag(Q_true))[0:6].max() > 0.01 * np.diag(Q_true)[0:6].min()


@pytest.mark.parametrize("kind", ["lkf", "ekf"])
def test_six_position_calibration_of_an_imu_with_turn_on_bias_instability_and_scale_factors(kind):
    """Every part of a datasheet IMU's error a state at once (27 states: the 12, c, s_a, s_g and the
    instability): the six-position calibration, 16 runs, LKF and the EKF that feeds ∇, ε, s back.
    Σ(e/σ)² over the runs at the end is below its χ²_N bound for every state but c (not Gaussian)."""
    n = 16
    over = {"output.record_every": 125, "imu.accel_bias_instability_mg": 0.05, "imu.gyro_bias_instability_dph": 0.005,
            "imu.accel_bias_correlation_s": 300.0, "imu.gyro_bias_correlation_s": 300.0,
            "filter.bias_model": "turn_on_plus_instability", "filter.qd": "from_imu"}
    if kind == "ekf":
        over.update({"filter.kind": "ekf", "filter.reset_covariance": "jacobian", "filter.velocity_reset": "estimate"})
    plan = _plan("six-position", n, **over)
    assert plan.layout.n == 27 and plan.layout.n_calibration == 12
    res = run_batch(plan, range(n))
    c = plan.layout.slice("second_order")
    states = [i for i in range(3, 27) if not c.start <= i < c.stop]
    z2 = _final_z2(res, states)
    assert np.all(z2 <= _z2_upper(n)), dict(zip(np.array(plan.layout.names)[states], z2.round(2), strict=True))
