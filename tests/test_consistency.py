"""Filter consistency at the assignment's own sensor grade (issue 14): per-run TRIAD P(0),
second-order states, first-estimate Jacobians.

Every band is derived here: containment from the binomial law of 3σ exceedances, RMS/σ and
ANEES from χ² over the runs; the floor is the covariance recursion at the true attitude with
the nominal P(0) (the σ no consistent filter can beat on the unobservable subspace).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.stats import binom, chi2

from insalign.core.states import BIAS, DRIFT, PSI, SECOND_ORDER, layout_for
from insalign.engine.batch import run_batch
from insalign.engine.covariance import riccati
from insalign.filter.kalman import nees
from insalign.physics.second_order import second_order_moments, second_order_term
from insalign.scenario.config import scenario_from_dict
from insalign.scenario.plan import make_plan

from .conftest import ROOT, make_scenario

P_OUT_3SIGMA = chi2.sf(9.0, 1)                         # P(|x| > 3σ) of a normal: 0.0027
HIDDEN = slice(PSI.start, DRIFT.stop)                  # ψ, ∇, ε: the states P describes honestly
#: Drawn truth at the assignment's sensor grade (issue 14): 1 mg, 0.01 °/h per run.
DRAWN = {"accel_bias_mg": 0.0, "gyro_drift_dph": 0.0, "accel_bias_sigma_mg": 1.0, "gyro_drift_sigma_dph": 0.01}


def min_containment(n_runs: int, level: float = 0.999) -> float:
    """Least fraction of runs inside ±3σ that a consistent filter shows with probability ``level``
    (binomial; records of one run are correlated, so the runs are the independent trials)."""
    return 1.0 - binom.ppf(level, n_runs, P_OUT_3SIGMA) / n_runs


def rms_ratio_band(n_runs: int, level: float = 0.99) -> tuple[float, float]:
    """Band of RMS(e)/σ over n runs: RMS²/σ² ~ χ²_n / n."""
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], n_runs) / n_runs
    return float(np.sqrt(lo)), float(np.sqrt(hi))


def drawn_lkf(n_runs: int, **filter_kw):
    sc = make_scenario(duration_s=300.0, imu=DRAWN, filter={"p0": "triad", **filter_kw},
                       output={"path": "unused.h5", "record_every": 125},
                       monte_carlo={"runs": n_runs, "n_jobs": 1})
    plan = make_plan(sc)
    return plan, run_batch(plan, range(n_runs))


@pytest.fixture(scope="module")
def lkf_triad():
    return drawn_lkf(200)


@pytest.fixture(scope="module")
def lkf_second_order():
    return drawn_lkf(200, second_order=True)


def test_triad_p0_is_each_runs_own_and_the_nominal_one_stays_in_the_plan(lkf_triad):
    plan, res = lkf_triad
    P0 = res.P0
    assert P0.shape == (200, 12, 12)
    # each run's P(0) differs (its TRIAD attitude does), is symmetric positive semi-definite, and
    # differs from the nominal one only by the attitude lever: relative size |Ψ0| ≈ mrad
    assert np.ptp(P0[:, PSI.start, BIAS.start]) > 0
    np.testing.assert_allclose(P0, np.swapaxes(P0, 1, 2), rtol=0, atol=0)
    assert np.linalg.eigvalsh(P0).min() > -1e-12 * np.abs(P0).max()
    rel = np.abs(P0 - plan.P0).max(axis=(1, 2)) / np.abs(plan.P0).max()
    assert 0 < rel.max() < 1e-2
    # bias and drift blocks are the prior's, whatever the attitude
    np.testing.assert_array_equal(P0[:, BIAS, BIAS], np.broadcast_to(plan.P0[BIAS, BIAS], (200, 3, 3)))


def test_diagonal_p0_is_the_same_for_every_run():
    plan = make_plan(make_scenario(duration_s=1.0))
    res = run_batch(plan, range(3))
    np.testing.assert_array_equal(res.P0, np.broadcast_to(plan.P0, res.P0.shape))


def test_lkf_with_triad_p0_is_consistent_at_1_mg(lkf_triad):
    """Issue 14 acceptance: containment, RMS/σ in its χ² band, σ on the floor (not below it)."""
    plan, res = lkf_triad
    n = len(res.runs)
    e, s = res.error_post[:, 1:], res.sigma_post[:, 1:]
    runs_inside = (np.abs(e) <= 3 * s).all(axis=1).mean(axis=0)      # runs never outside, per state
    records_inside = (np.abs(e) <= 3 * s).mean(axis=(0, 1))
    least = min_containment(n)
    assert np.all(records_inside[HIDDEN] >= least), (records_inside[HIDDEN], least)
    assert runs_inside[HIDDEN].min() >= min_containment(n, 0.999) - 0.05   # sanity: not a few bad runs
    lo, hi = rms_ratio_band(n)
    floor = riccati(plan).sigma_post[-1]
    names = plan.layout.names
    for name in ("psi_N", "bias_x", "bias_z"):
        i = names.index(name)
        ratio = np.sqrt(np.mean(res.error_post[:, -1, i] ** 2)) / res.sigma_post[:, -1, i].mean()
        assert lo <= ratio <= hi, (name, ratio, lo, hi)
    for name in ("psi_N", "bias_z"):
        i = names.index(name)
        assert 0.98 <= res.sigma_post[:, -1, i].mean() / floor[i] <= 1.02, name


def test_without_second_order_states_the_anees_is_optimistic_with_them_inside_its_band(lkf_triad,
                                                                                     lkf_second_order):
    """The vertical ½ g |Ψ_h|² term (≈ 1.4 µg RMS at 1 mg) is resolved by 300 s of velocity: the
    12-state model's ψ/∇/ε ANEES lies far above its band, the 15-state one inside it."""
    n = 200
    lo, hi = chi2.ppf([0.025, 0.975], 9 * n) / n
    anees = {}
    for tag, (_, res) in (("linear", lkf_triad), ("second_order", lkf_second_order)):
        anees[tag] = nees(res.error_post[:, -1, HIDDEN], res.P_post_final[:, HIDDEN, HIDDEN]).mean()
    assert anees["linear"] > hi
    assert lo <= anees["second_order"] <= hi, (anees, lo, hi)
    plan, res = lkf_second_order
    assert plan.layout.names[-3:] == ("c_N", "c_E", "c_D")
    # the recorded ψ/∇/ε/c NEES (every state but the measured velocity) stays in its band
    nh = plan.layout.n - 3
    band = chi2.ppf([0.025, 0.975], nh * n) / n
    a = res.nees_hidden_post[:, 1:].mean(axis=0)
    inside = np.mean((a >= band[0]) & (a <= band[1]))
    assert inside >= 0.90, inside


def test_second_order_truth_and_its_initial_second_moment(rng):
    """c = ½[Ψ×]²(−g): the closed form per component, and E[ccᵀ] (Isserlis) against samples."""
    g = 9.78
    f = np.array([0.0, 0.0, -g])
    psi = rng.normal(size=(5, 3)) * 1e-3
    c = second_order_term(psi, f)
    np.testing.assert_allclose(c[:, 0], -0.5 * g * psi[:, 2] * psi[:, 0], rtol=1e-14)
    np.testing.assert_allclose(c[:, 1], -0.5 * g * psi[:, 2] * psi[:, 1], rtol=1e-14)
    np.testing.assert_allclose(c[:, 2], 0.5 * g * (psi[:, 0] ** 2 + psi[:, 1] ** 2), rtol=1e-14)
    # against the exact rotation: (exp(−[Ψ×]) − I) f − [f×]Ψ = c + O(|Ψ|³)
    from insalign.core.rotations import C_from_rotvec, skew

    exact = np.einsum("bij,j->bi", C_from_rotvec(-psi) - np.eye(3), f) - (skew(f) @ psi.T).T
    np.testing.assert_allclose(exact, c, atol=10 * g * 1e-9 * 27)
    A = rng.normal(size=(3, 3)) * 1e-3
    P = A @ A.T + np.diag([1e-6, 2e-6, 4e-6])
    n = 400_000
    samples = second_order_term(rng.multivariate_normal(np.zeros(3), P, size=n), f)
    prods = samples[:, :, None] * samples[:, None, :]
    est, se = prods.mean(axis=0), prods.std(axis=0) / np.sqrt(n)
    mean, cov = second_order_moments(P, f)
    exact = cov + mean[:, None] * mean[None, :]                          # E[ccᵀ] = Cov(c) + E[c] E[c]ᵀ
    assert np.all(np.abs(est - exact) <= 4.5 * se), (est - exact) / se    # |z| ≤ 4.5: 9 stats, p < 1e-4
    m_se = samples.std(axis=0) / np.sqrt(n)
    assert np.all(np.abs(samples.mean(axis=0) - mean) <= 4.5 * m_se)
    # and the plan puts it in P(0)'s c block, uncorrelated with the rest
    plan = make_plan(make_scenario(filter={"second_order": True}))
    sl = plan.layout.slice(SECOND_ORDER)
    np.testing.assert_allclose(plan.P0[sl, sl], second_order_moments(plan.P0[PSI, PSI], -plan.gravity_ned)[1])
    assert not plan.P0[sl, :sl.start].any()


def test_second_order_layout_for_both_filters():
    assert make_plan(make_scenario(filter={"second_order": True, "kind": "ekf"})).layout.n == 15
    assert layout_for(True).n == 15


def _default_ekf(jacobian: str, runs: int):
    data = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    data["filter"].update(kind="ekf", jacobian=jacobian)
    data["output"].update(record_every=125)
    data["monte_carlo"].update(runs=runs, n_jobs=1)
    plan = make_plan(scenario_from_dict(data))
    return plan, run_batch(plan, range(runs))


def test_first_estimate_ekf_stays_on_the_floor_and_the_relinearised_one_drops_below_it():
    """Issue 14 acceptance (default scenario, 100 × 600 s): relinearising Φ at each reset
    attitude rotates the unobservable subspace (Huang, Mourikis & Roumeliotis): σ falls below
    the floor; Jacobians at the first estimate keep it there, with containment and ANEES."""
    n = 100
    plan, fej = _default_ekf("first_estimate", n)
    floor = riccati(plan).sigma_post[-1]
    names = plan.layout.names
    ratio = fej.sigma_post[:, -1].mean(axis=0) / floor
    for name in ("psi_N", "bias_z"):
        assert ratio[names.index(name)] >= 0.98, (name, ratio[names.index(name)])
    inside = (np.abs(fej.error_post) <= 3 * fej.sigma_post).mean(axis=(0, 1))
    assert inside[HIDDEN].min() >= min_containment(n)
    # fixed truth: the k = 3 unobservable directions (two tilt/bias, one heading/drift) carry one
    # common draw d of the prior, dᵀP⁻¹d ~ χ²_k; the observable rest averages over the runs
    a9 = nees(fej.error_post[:, -1, HIDDEN], fej.P_post_final[:, HIDDEN, HIDDEN]).mean()
    k = 3
    assert a9 <= 9 - k + chi2.ppf(0.99, k), a9
    _, cur = _default_ekf("current", n)
    ratio_cur = cur.sigma_post[:, -1].mean(axis=0) / floor
    assert ratio_cur[names.index("psi_N")] < 0.9
