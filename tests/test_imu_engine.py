"""The engine with datasheet IMUs: time-varying truth, the general process model (``qd: from_imu``,
``bias_model: gauss_markov``) in both engines, and the filter's honesty against that truth.

Consistency (CI size; the 100 × 600 s figures are in docs/imu-model.md): with Gauss–Markov
biases in the truth and the same model in the filter, the 3σ containment of every ψ/∇/ε state
is above :func:`insalign.analysis.consistency.containment_threshold` and the ψ/∇/ε ANEES lies in its χ²
band (:func:`insalign.analysis.consistency.chi2_band`) at ≥ 90 % of the records (the issue's acceptance);
the same truth with random-constant sensor states is called optimistic by
:func:`insalign.analysis.consistency.assess_arrays` (the verdict of ``align summary``).
"""

from __future__ import annotations

import numpy as np
import pytest

from insalign.analysis.consistency import assess_arrays, chi2_band, containment_fraction, containment_threshold
from insalign.core.seeds import run_streams
from insalign.core.states import LAYOUT
from insalign.engine import batch as engine
from insalign.engine import setup as engine_setup
from insalign.engine.batch import run_batch
from insalign.physics.imu import make_simulator
from insalign.scenario import plan as plan_module
from insalign.scenario.config import scenario_from_dict
from insalign.scenario.plan import make_plan

GM_TRUTH = {"preset": "navigation", "gyro_drift_sigma_dph": 0.0, "accel_bias_sigma_mg": 0.0,
            "gyro_scale_factor_sigma_ppm": 0.0, "accel_scale_factor_sigma_ppm": 0.0}
FROM_IMU = {"qd": "from_imu", "p0": {"from": "triad", "biases": "from_imu"}}
VARIANTS = {
    "lkf-gauss-markov": {"imu": {"preset": "tactical"}, "filter": {**FROM_IMU, "bias_model": "gauss_markov"}},
    "ekf-random-constant": {"imu": {"preset": "industrial-mems"}, "filter": {**FROM_IMU, "kind": "ekf"}},
    "lkf-second-order-gauss-markov-first-estimate": {
        "imu": {"preset": "navigation"},
        "filter": {**FROM_IMU, "bias_model": "gauss_markov", "second_order": True, "jacobian": "first_estimate"}},
}


def _plan(duration_s, runs, record_every, **sections):
    return make_plan(scenario_from_dict({"duration_s": duration_s, "monte_carlo": {"runs": runs, "seed": 5},
                                         "output": {"record_every": record_every}, **sections}))


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_compiled_engine_agrees_with_the_reference_engine_for_datasheet_imus(variant, monkeypatch):
    """Within ten times what a one-ulp change of P(0) does to the reference engine itself."""
    plan = _plan(20.0, 3, 5, **VARIANTS[variant])
    assert plan.general_process_model and plan.truth_mode == "drawn" and plan.p0_per_run
    ref = run_batch(plan, np.arange(3), engine="reference")
    got = run_batch(plan, np.arange(3), engine="compiled")
    exact = plan_module.initial_covariance
    monkeypatch.setattr(plan_module, "initial_covariance", lambda *a: exact(*a) * (1 + 2.0 ** -52))
    ulp = run_batch(plan, np.arange(3), engine="reference")
    s = ref.sigma_post
    scale = np.abs(ref.truth).max(axis=(0, 1))
    # the INS does not see the LKF: its truth agrees to rounding (1e-12 of its size: the c states
    # are products of ψ, and 20 s of a free INS accumulate the libm differences)
    if variant.startswith("lkf"):
        assert (np.abs(got.truth - ref.truth) / scale).max() < 1e-12
    # the error inherits the truth's rounding, which P(0) does not touch
    truth_part = 1e-12 * scale / s
    for name in ("sigma_post", "error_post"):
        gap = np.abs(getattr(got, name) - getattr(ref, name)) / s
        gap_ulp = (np.abs(getattr(ulp, name) - getattr(ref, name)) / s).max()
        allowed = 10 * gap_ulp + 1e-12 + (truth_part if name == "error_post" else 0.0)
        assert np.all(gap <= allowed), (name, gap.max(), gap_ulp)


def test_a_run_with_bias_walks_is_bit_identical_whatever_its_batch_or_chunk(monkeypatch):
    plan = _plan(3.0, 20, 2, **VARIANTS["lkf-gauss-markov"])
    full = run_batch(plan, np.arange(20))
    assert full.rows([17]).equal(run_batch(plan, np.array([17])))
    monkeypatch.setattr(engine_setup, "LANES", 8)
    monkeypatch.setattr(engine, "CHUNK_STEPS", 7)
    assert full.equal(run_batch(plan, np.arange(20)))


def test_the_recorded_truth_follows_the_time_varying_bias():
    """truth ∇, ε at record k = the simulator's total effective bias at the step's last sample
    (TRIAD window + 4k samples), and it changes along the run."""
    plan = _plan(20.0, 2, 25, imu={"preset": "consumer-mems"})
    res = run_batch(plan, np.arange(2))
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, [run_streams(5, r) for r in range(2)])
    n = plan.n_coarse + plan.n_sub * plan.n_steps
    imu.increments(n)
    hist = imu.sensor_errors(imu.last_variation)                        # (B, n, 6) [ε | ∇]
    rows = plan.n_coarse + plan.n_sub * plan.record_steps - 1
    np.testing.assert_array_equal(res.truth[:, :, LAYOUT.slice("accel_bias")], hist[:, rows, 3:6])
    np.testing.assert_array_equal(res.truth[:, :, LAYOUT.slice("gyro_drift")], hist[:, rows, 0:3])
    assert np.all(np.ptp(res.truth[:, :, LAYOUT.slice("accel_bias")], axis=1) > 0)


def _consistency(model: str, runs: int = 40, duration_s: float = 300.0):
    plan = _plan(duration_s, runs, 25, imu=GM_TRUTH, filter={**FROM_IMU, "bias_model": model})
    res = run_batch(plan, np.arange(runs))
    groups = [LAYOUT.slice(g) for g in ("misalignment", "accel_bias", "gyro_drift")]
    idx = np.concatenate([np.arange(sl.start, sl.stop) for sl in groups])
    e, s = res.error_post[..., idx], res.sigma_post[..., idx]
    inside = containment_fraction(e[:, 1:], s[:, 1:])
    anees = ((e[:, 1:] / s[:, 1:]) ** 2).sum(axis=-1).mean(axis=0)
    lo, hi = chi2_band(len(idx), runs)
    verdicts = assess_arrays(e, s)["verdict"]
    return inside, np.mean((anees >= lo) & (anees <= hi)), anees, hi, verdicts


def test_gauss_markov_filter_is_consistent_with_gauss_markov_biases():
    runs = 40
    inside, in_band, _, _, verdicts = _consistency("gauss_markov", runs)
    assert np.all(inside >= containment_threshold(runs)), inside
    assert in_band >= 0.90, in_band
    assert "optimistic" not in verdicts, verdicts


def test_random_constant_filter_is_flagged_optimistic_by_gauss_markov_biases():
    _, in_band, anees, hi, verdicts = _consistency("random_constant")
    assert "optimistic" in verdicts, verdicts
    assert anees[-1] > hi and in_band < 0.5
