"""Seeding, determinism and the results file."""

import h5py
import numpy as np
import pytest

from insalign.core.seeds import run_seed_sequence
from insalign.engine.montecarlo import run_monte_carlo
from insalign.io.store import open_results

from .conftest import make_scenario


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[...]
        f.visititems(visit)
    return out


def test_run_seed_sequence_is_the_spawned_child():
    children = np.random.SeedSequence(2019).spawn(7)
    for r in (0, 3, 6):
        a = np.random.default_rng(children[r]).standard_normal(5)
        b = np.random.default_rng(run_seed_sequence(2019, r)).standard_normal(5)
        assert np.array_equal(a, b)


def test_same_seed_identical_files_for_n_jobs_and_batch_size(tmp_path):
    """Batches of whole chunks (compressed, with their moments, in the workers) and batches off
    the chunk grid (written and read back by the parent) give the same file, stats/ included."""
    s = make_scenario(duration_s=4.0, monte_carlo={"runs": 40, "seed": 7}, output={"record_every": 2})
    ref = run_monte_carlo(s, tmp_path / "a.h5", n_jobs=1, batch_size=40, progress=False).path
    other = [run_monte_carlo(s, tmp_path / "b.h5", n_jobs=2, batch_size=16, progress=False).path,
             run_monte_carlo(s, tmp_path / "c.h5", n_jobs=2, batch_size=7, progress=False).path,
             run_monte_carlo(s, tmp_path / "d.h5", n_jobs=1, batch_size=1, progress=False).path]
    a = _datasets(ref)
    assert {"runs/error_post", "stats/error_post_mean", "time_s"} <= set(a)
    for p in other:
        b = _datasets(p)
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k  # coordinates: strings


def test_different_seeds_and_runs_differ(tmp_path):
    s = make_scenario(duration_s=2.0, monte_carlo={"runs": 3, "seed": 1})
    a = _datasets(run_monte_carlo(s, tmp_path / "a.h5", progress=False).path)["runs/truth"]
    s2 = make_scenario(duration_s=2.0, monte_carlo={"runs": 3, "seed": 2})
    b = _datasets(run_monte_carlo(s2, tmp_path / "b.h5", progress=False).path)["runs/truth"]
    assert not np.array_equal(a[0], a[1])          # runs are independent realisations
    assert not np.array_equal(a, b)


def test_results_file_schema_and_statistics(tmp_path):
    s = make_scenario(duration_s=2.0, monte_carlo={"runs": 4}, output={"record_every": 5})
    path = run_monte_carlo(s, tmp_path / "r.h5", progress=False).path
    assert not (tmp_path / "r.h5.partial").exists()
    with open_results(path) as f:
        assert f.attrs["format"] == "insalign-results" and f.attrs["format_version"] == 1
        assert "name: default" in f.attrs["config_yaml"]
        K = f["time_s"].shape[0]
        assert K == 2.0 * 25 // 5 + 1 and f["time_s"][1] == pytest.approx(0.2)
        for name in ("truth", "error_prior", "error_post", "sigma_prior", "sigma_post"):
            assert f["runs"][name].shape == (4, K, 12)
        assert f["site/C_body_from_ned"].shape == (3, 3)
        e = f["runs/error_post"][...]
        assert f["stats/error_post_mean"][...] == pytest.approx(e.mean(axis=0), abs=1e-18)
        assert f["stats/error_post_std"][...] == pytest.approx(e.std(axis=0, ddof=1), rel=1e-12, abs=1e-18)
        # errors are estimate − truth; the posterior σ never exceeds the prior σ
        assert np.all(f["runs/sigma_post"][:, 1:] <= f["runs/sigma_prior"][:, 1:] * (1 + 1e-12))
        # record 0 is the initial condition: x̂ = 0 so error = −truth
        assert f["runs/error_post"][:, 0] == pytest.approx(-f["runs/truth"][:, 0])


def test_zero_noise_zero_bias_scenario_is_accepted_and_runs_stay_still(tmp_path):
    s = make_scenario(imu={"gyro_noise_dph": 0, "accel_noise_mg": 0, "gyro_drift_dph": 0, "accel_bias_mg": 0},
                      duration_s=20.0)
    path = run_monte_carlo(s, tmp_path / "z.h5", progress=False).path
    with h5py.File(path) as f:
        truth = f["runs/truth"][...]
    assert np.max(np.abs(truth[..., 0:3])) < 1e-9      # INS velocity stays zero
    assert np.max(np.abs(truth[..., 3:6])) < 1e-11     # and the attitude exact
