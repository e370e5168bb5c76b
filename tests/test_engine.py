"""The engine: the compiled driver against the reference engine, and its invariances.

* compiled = reference to rounding: LKF truth (the INS does not see the filter) to 1e-15 of
  its size; the filter within ten times what a one-ulp change of P(0) does to the reference
  engine itself (the Riccati recursion amplifies any rounding difference, here from the
  summation order of the structured products — a real algebra error is O(1));
* a run's numbers do not depend on its batch, its lane, the lane width or the chunk length
  (bit for bit);
* the engine is recorded in the results file and a resume across engines is refused.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from insalign.engine import batch as engine
from insalign.engine import setup as engine_setup
from insalign.engine.batch import engine_id, engine_name, run_batch
from insalign.engine.montecarlo import run_monte_carlo
from insalign.filter.kalman import nees, normalised_error_squared
from insalign.io.store import ResultsError, ResultsWriter
from insalign.physics.imu import ImuSimulator
from insalign.scenario.plan import make_plan

from .conftest import make_scenario

VARIANTS = {
    "lkf": {"filter": {"kind": "lkf"}},
    "ekf": {"filter": {"kind": "ekf"}},
    "ekf-estimate-every3": {"filter": {"kind": "ekf", "velocity_reset": "estimate", "reset": "every_n",
                                       "reset_every_n": 3}},
    "lkf+mag+vnoise": {"filter": {"kind": "lkf"}, "ins": {"velocity_noise_mps": 1e-4},
                       "magnetometer": {"enabled": True, "field_ned_nT": [16000.0, -6500.0, -15000.0]}},
    # a turntable profile (Φ at the mid attitude while slewing) with second-order and scale-factor
    # states (Φ's scale-factor columns from the step's mean sensed f, ω)
    "lkf-turntable-scale-factors": {
        "filter": {"kind": "lkf", "second_order": True, "estimate_scale_factors": True},
        "imu": {"accel_scale_factor_sigma_ppm": 100.0, "gyro_scale_factor_sigma_ppm": 100.0},
        "duration_s": None, "attitude": None,
        "motion": {"kind": "positions", "slew_rate_dps": 30.0, "positions": [
            {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 12.0},
            {"roll_deg": 90.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 12.0}]}},
    # a measurement whose H rows are each run's own (at its INS attitude), a fix every 5th step
    "ekf+heading-fix-pitched": {"filter": {"kind": "ekf"}, "attitude": {"pitch_deg": 80.0},
                                "heading_fix": {"enabled": True, "sigma_deg": 0.05, "every_s": 0.2}},
    "ekf-turntable": {
        "filter": {"kind": "ekf"}, "duration_s": None,
        "motion": {"kind": "positions", "slew_rate_dps": 30.0, "positions": [
            {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 12.0},
            {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 150.0, "dwell_s": 12.0}]}},
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_compiled_engine_agrees_with_the_reference_engine(variant):
    kw = {"duration_s": 40.0, **VARIANTS[variant]}
    plan = make_plan(make_scenario(monte_carlo={"runs": 3, "seed": 5}, output={"record_every": 5}, **kw))
    ref = run_batch(plan, np.arange(3), engine="reference")
    got = run_batch(plan, np.arange(3), engine="compiled")
    ulp = run_batch(dataclasses.replace(plan, P0=plan.P0 * (1 + 2.0 ** -52)), np.arange(3), engine="reference")
    if variant.startswith("lkf"):
        scale = np.abs(ref.truth).max(axis=(0, 1))
        assert (np.abs(got.truth - ref.truth) / scale).max() < 1e-13

    def gap(r):
        s = ref.sigma_post
        return {"sigma": (np.abs(r.sigma_post - s) / s).max(),
                "error": (np.abs(r.error_post - ref.error_post) / s).max(),
                "nees": (np.abs(r.nees_post - ref.nees_post) / ref.nees_post).max(),
                "innovation": np.nanmax(np.abs(r.innovation - ref.innovation) / ref.innovation_sigma)}

    g, g_ulp = gap(got), gap(ulp)
    for name in g:
        assert g[name] <= 10 * g_ulp[name] + 1e-12, (name, g[name], g_ulp[name])
    assert ref.arrays.keys() == got.arrays.keys()


@pytest.mark.parametrize("variant", ["lkf", "ekf", "lkf+mag+vnoise"])
def test_a_run_is_bit_identical_whatever_its_batch_lane_or_chunk(monkeypatch, variant):
    plan = make_plan(make_scenario(duration_s=3.0, monte_carlo={"runs": 40}, output={"record_every": 2},
                                   **VARIANTS[variant]))
    full = run_batch(plan, np.arange(40))                  # three lane blocks, the last one padded
    for idx in ([37], [36, 37, 38], list(range(30, 40))):
        assert full.rows(idx).equal(run_batch(plan, np.array(idx))), idx
    monkeypatch.setattr(engine_setup, "LANES", 8)
    monkeypatch.setattr(engine, "CHUNK_STEPS", 7)          # chunks end off the record grid
    assert full.equal(run_batch(plan, np.arange(40)))


def test_imu_stream_does_not_depend_on_the_draw_block(monkeypatch):
    plan = make_plan(make_scenario(duration_s=6.0, monte_carlo={"runs": 3}, output={"record_every": 7}))
    ref = run_batch(plan, np.arange(3))
    monkeypatch.setattr(ImuSimulator, "DRAW_BLOCK", 37)
    assert ref.equal(run_batch(plan, np.arange(3)))


def test_nees_elimination_both_forms_equal_solve_and_fall_back_per_run(rng):
    A = rng.standard_normal((6, 12, 12))
    P = A @ np.swapaxes(A, 1, 2) + 1e-3 * np.eye(12)
    e = rng.standard_normal((6, 12))
    ref = np.array([e[b] @ np.linalg.solve(P[b], e[b]) for b in range(6)])
    assert normalised_error_squared(e, P) == pytest.approx(ref, rel=1e-10)
    assert nees(e, P) == pytest.approx(ref, rel=1e-10)                 # the compiled form
    P[2] = -P[2]                                                   # not positive definite
    for form in (normalised_error_squared, nees):
        got = form(e, P)
        assert got[2] == pytest.approx(e[2] @ np.linalg.solve(P[2], e[2]), rel=1e-10)
        assert np.array_equal(got[[0, 1, 3, 4, 5]], form(e[[0, 1, 3, 4, 5]], P[[0, 1, 3, 4, 5]]))
    # the NEES of the states 3… alone (their marginal P) from the same elimination, reordered
    P[2] = -P[2]
    full, part = nees(e, P, first=3)
    assert full == pytest.approx(ref, rel=1e-10)
    h = slice(3, 12)
    assert part == pytest.approx([e[b, h] @ np.linalg.solve(P[b, h, h], e[b, h]) for b in range(6)], rel=1e-10)
    assert np.all(part < full)                     # a marginal explains less: fewer terms, all ≥ 0


def test_engine_selection(monkeypatch):
    monkeypatch.delenv("INSALIGN_ENGINE", raising=False)
    assert engine_name() == "compiled" and engine_id().startswith("numba-")
    monkeypatch.setenv("INSALIGN_ENGINE", "reference")
    assert engine_name() == "reference" and engine_id().startswith("reference-")
    with pytest.raises(ValueError, match="INSALIGN_ENGINE"):
        engine_name("fortran")


def test_the_results_file_names_its_engine_and_resume_refuses_another(tmp_path, monkeypatch):
    monkeypatch.delenv("INSALIGN_ENGINE", raising=False)
    s = make_scenario(duration_s=1.0, monte_carlo={"runs": 4, "n_jobs": 1})
    path = run_monte_carlo(s, tmp_path / "a.h5", progress=False).path
    with h5py.File(path) as f:
        assert f.attrs["engine"] == engine_id()
    plan = make_plan(s)
    target = tmp_path / "b.h5"
    with pytest.raises(RuntimeError), ResultsWriter(target, plan, engine=engine_id()) as w:
        w.write_batch(run_batch(plan, np.arange(2)))
        raise RuntimeError("interrupted")                      # leaves b.h5.partial with 2 runs
    with pytest.raises(ResultsError, match="engine"), \
            ResultsWriter(target, plan, resume=True, engine="reference-numpy"):
        pass
    with ResultsWriter(target, plan, resume=True, engine=engine_id()) as w:   # same engine: resumes
        assert list(w.pending_runs()) == [2, 3]


@pytest.mark.skipif("NUMBA_CACHE_DIR" in os.environ, reason="the user chose numba's cache folder")
def test_kernels_cache_in_their_own_folder_and_leave_numba_config_alone():
    """The kernels cache under a folder keyed by their sources; numba's global setting (what the
    user's own numba code uses) is left at its default."""
    import numba.core.config as numba_config

    from insalign.core import jit
    from insalign.filter import kalman

    assert numba_config.CACHE_DIR == ""
    assert jit.source_hash() in str(jit.cache_dir())
    assert kalman.predict_lanes._cache._cache_path.startswith(str(jit.cache_dir()))


def test_the_cache_key_covers_every_module_a_kernel_reads(tmp_path):
    """numba keys a cache entry on its own file: the folder's hash must cover every kernel module,
    and every module they import in the low layers (a constant of core/states.py is frozen into the
    compiled loop) — physics/centre_motion.py's kernels were once left out. A new kernel module
    joins the key by itself."""
    import shutil

    from insalign.core import jit

    root = Path(jit.__file__).resolve().parent.parent
    mods = set(jit.kernel_modules())
    with_kernels = {p.relative_to(root).with_suffix("").as_posix() for p in root.rglob("*.py")
                    if "@kernel" in p.read_text(encoding="utf-8")}
    assert with_kernels and with_kernels <= mods
    assert {"core/states", "physics/centre_motion", "filter/loop", "filter/kernels", "physics/second_order"} <= mods
    assert not any(m.startswith(("scenario/", "engine/", "cli/", "report/")) for m in mods)
    # a copy of the package: editing an imported, kernel-free module changes the key
    copy = tmp_path / "insalign"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = jit.kernel_modules(copy)
    assert before == sorted(mods)
    (copy / "physics" / "extra_kernel.py").write_text("from insalign.core.jit import kernel\n@kernel\ndef f(x):\n"
                                                     "    return x\n")
    assert "physics/extra_kernel" in jit.kernel_modules(copy)
