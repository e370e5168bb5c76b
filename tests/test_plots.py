"""``align plot`` and ``align summary`` on a small real Monte Carlo run."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from insalign.cli import main
from insalign.config import load_scenario
from insalign.montecarlo import run_monte_carlo
from insalign.plots import figure_names
from insalign.states import N_STATES

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
GROUP_FILES = ["default_velocity", "default_misalignment", "default_accel_bias", "default_gyro_drift",
               "default_consistency"]
DPI = "60"          # small images keep the tests fast


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    scenario = load_scenario(CONFIG, {"monte_carlo.runs": 4, "duration_s": 20.0, "monte_carlo.n_jobs": 1})
    path = tmp_path_factory.mktemp("mc") / "small.h5"
    run_monte_carlo(scenario, path, n_jobs=1, progress=False)
    return path


@pytest.fixture(scope="module")
def plotted(results, tmp_path_factory) -> tuple[Path, list[str], int]:
    """``align plot`` of the small run, PNG + PDF, 2 individual runs: (out dir, stdout lines, exit code)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("figs")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["plot", str(results), "--out", str(out), "--runs", "2", "--dpi", DPI])
    return out, buf.getvalue().split(), code


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _summary_json(path: Path, capsys) -> dict:
    capsys.readouterr()
    assert main(["summary", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_plot_writes_png_and_pdf_per_group(plotted):
    out, printed, code = plotted
    assert code == 0
    assert figure_names("default") == GROUP_FILES
    expected = [out / f"{stem}.{ext}" for stem in GROUP_FILES for ext in ("png", "pdf")]
    assert sorted(map(str, expected)) == sorted(printed)
    for p in expected:
        head = p.read_bytes()[:8]
        assert head.startswith(b"\x89PNG") if p.suffix == ".png" else head.startswith(b"%PDF")
        assert p.stat().st_size > 5000


def test_plot_images_change_with_the_data(results, plotted, tmp_path):
    from insalign.store import write_statistics

    changed = tmp_path / "changed.h5"
    shutil.copyfile(results, changed)
    with h5py.File(changed, "r+") as f:          # triple every posterior error, recompute stats/
        f["runs/error_post"][...] = 3.0 * f["runs/error_post"][...]
        write_statistics(f)
    a, b = plotted[0], tmp_path / "b"
    assert main(["plot", str(changed), "--out", str(b), "--format", "png", "--runs", "2", "--dpi", DPI]) == 0
    for stem in GROUP_FILES:
        pa, pb = a / f"{stem}.png", b / f"{stem}.png"
        assert pa.stat().st_size > 0 and pb.stat().st_size > 0
        assert pa.stat().st_size != pb.stat().st_size, stem


@pytest.mark.parametrize("kind", ["hdf5-not-insalign", "not-hdf5", "missing", "truncated"])
def test_plot_bad_file_is_one_line_exit_2(results, tmp_path, capsys, kind):
    bad = tmp_path / "bad.h5"
    if kind == "hdf5-not-insalign":
        with h5py.File(bad, "w") as f:
            f["x"] = np.arange(3)
    elif kind == "not-hdf5":
        bad.write_text("time,value\n0,1\n")
    elif kind == "truncated":
        data = results.read_bytes()
        bad.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    for cmd in (["plot", str(bad), "--out", str(tmp_path / "o")], ["summary", str(bad)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_bad_options_exit_2(results, tmp_path, capsys):
    for opt in (["--format", "gif"], ["--yscale", "log"], ["--runs", "-1"]):
        capsys.readouterr()
        assert main(["plot", str(results), "--out", str(tmp_path), *opt]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1


def test_summary_json_final_mean_is_the_stored_statistic(results, capsys):
    s = _summary_json(results, capsys)
    with h5py.File(results, "r") as f:
        stored = f["stats/error_post_mean"][-1]
        sig = f["stats/sigma_post_mean"][-1]
    assert [r["final_mean_error"] for r in s["states"]] == stored.tolist()
    assert [r["final_sigma_post_mean"] for r in s["states"]] == sig.tolist()
    assert s["units"]["misalignment"] == "rad" and s["runs_used"] == 4 and not s["partial"]
    assert {r["verdict"] for r in s["states"]} <= {"consistent", "optimistic", "pessimistic"}
    lo, hi = s["anees"]["band95"]
    assert lo < N_STATES < hi
    assert all(0.0 <= r["inside_3sigma_fraction"] <= 1.0 for r in s["states"])


def test_summary_table_and_no_silent_write(results, capsys):
    before = _sha(results)
    capsys.readouterr()
    assert main(["summary", str(results)]) == 0
    out = capsys.readouterr().out
    assert "psi_D" in out and "verdict" in out and "ANEES" in out
    assert _sha(results) == before


def test_summary_write_stores_consistency(results, tmp_path, capsys):
    copy = tmp_path / "w.h5"
    shutil.copyfile(results, copy)
    assert main(["summary", str(copy), "--write"]) == 0
    assert not copy.with_name("w.h5.partial").exists()
    with h5py.File(copy, "r") as f:
        g = f["stats/consistency"]
        assert g["anees_post"].shape == f["time_s"].shape
        assert g["nees_states_post"].shape == (f["time_s"].shape[0], N_STATES)
        assert json.loads(g.attrs["summary_json"])["runs_used"] == 4
    assert _summary_json(copy, capsys)["runs_used"] == 4        # still a valid results file


def test_fewer_finished_runs_than_planned(results, tmp_path, capsys):
    part = tmp_path / "part.h5"
    shutil.copyfile(results, part)
    with h5py.File(part, "r+") as f:          # runs 2, 3 unfinished: fill values, done = False
        done = f["runs/done"][...]
        done[2:] = False
        f["runs/done"][...] = done
        for name in ("truth", "error_prior", "error_post", "sigma_prior", "sigma_post"):
            f["runs"][name][2:] = np.nan
        expected = f["runs/error_post"][:2, -1].mean(axis=0)
    s = _summary_json(part, capsys)
    assert s["runs_used"] == 2 and s["runs_planned"] == 4 and s["partial"]
    np.testing.assert_allclose([r["final_mean_error"] for r in s["states"]], expected)
    assert all(r["inside_3sigma_fraction"] is not None for r in s["states"])
    out = tmp_path / "p"
    assert main(["plot", str(part), "--out", str(out), "--format", "svg", "--yscale", "symlog"]) == 0
    assert "2 of 4 planned runs" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{s}.svg" for s in GROUP_FILES)
    assert "2 of 4 runs finished" in (out / "default_misalignment.svg").read_text()
