"""``align plot`` and ``align summary`` on a small real Monte Carlo run."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from insalign.analysis.results import analyse
from insalign.cli import main
from insalign.core.files import TargetError
from insalign.core.states import N_STATES
from insalign.engine.montecarlo import run_monte_carlo
from insalign.io.store import open_results
from insalign.report import plots
from insalign.report.plots import figure_names
from insalign.scenario.config import load_scenario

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
    from insalign.io.store import write_statistics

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


# ---------------------------------------------------------------------------------------------
# Layout: distinguishable legends, no overlapping text (matplotlib's tight bounding boxes)
# ---------------------------------------------------------------------------------------------

def _texts(ax) -> list:
    """The visible, non-empty text artists inside an axes (titles, labels, offset texts,
    annotations, legends) — what may not overlap each other."""
    items = [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label,
             ax.xaxis.get_offset_text(), ax.yaxis.get_offset_text(), *ax.texts]
    if ax.get_legend() is not None:
        items.append(ax.get_legend())
    return [a for a in dict.fromkeys(items)
            if a.get_visible() and (not hasattr(a, "get_text") or a.get_text())]


def layout_problems(fig) -> list[str]:
    """Overlaps between the panels' tight bounding boxes (ticks, labels, titles, offset texts
    included), the figure's own texts and legends, and texts inside one panel; anything
    outside the figure."""
    import itertools

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [(f"panel {i} ({ax.get_title() or ax.get_ylabel()})", ax.get_tightbbox(r))
             for i, ax in enumerate(fig.axes) if ax.get_visible()]
    own = [t for t in dict.fromkeys(([fig._suptitle] if fig._suptitle else []) + list(fig.texts) + list(fig.legends))
           if t.get_visible()]
    boxes += [(f"figure text {getattr(t, 'get_text', lambda: 'legend')()[:25]!r}", t.get_window_extent(r))
              for t in own]
    out = [f"{a} overlaps {b}" for (a, ba), (b, bb) in itertools.combinations(boxes, 2) if ba.overlaps(bb)]
    fb = fig.bbox
    out += [f"{n} leaves the figure" for n, b in boxes
            if b.x0 < fb.x0 - 0.5 or b.y0 < fb.y0 - 0.5 or b.x1 > fb.x1 + 0.5 or b.y1 > fb.y1 + 0.5]
    for i, ax in enumerate(fig.axes):
        for a, b in itertools.combinations(_texts(ax), 2):
            if a.get_window_extent(r).overlaps(b.get_window_extent(r)):
                out.append(f"panel {i}: {a} overlaps {b}")
    return out


def _style_of(h) -> tuple:
    """What tells a legend entry apart: line colour, dash pattern and marker, or fill colour and hatch."""
    from matplotlib.colors import to_rgba

    if hasattr(h, "get_linestyle") and hasattr(h, "get_marker"):
        dashes = getattr(h, "_unscaled_dash_pattern", None)
        return ("line", to_rgba(h.get_color(), 1.0), h.get_linestyle(), repr(dashes), h.get_marker())
    fc = h.get_facecolor()
    fc = fc[0] if np.ndim(fc) > 1 else fc
    return ("fill", tuple(np.round(to_rgba(fc), 3)), h.get_hatch())


def legend_clashes(fig) -> list[str]:
    """Pairs of entries of one legend drawn in the same style."""
    out = []
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    for leg in legends:
        labels = [t.get_text() for t in leg.get_texts()]
        styles = [_style_of(h) for h in leg.legend_handles]
        for i in range(len(styles)):
            for j in range(i + 1, len(styles)):
                if styles[i] == styles[j]:
                    out.append(f"{labels[i]!r} and {labels[j]!r} look the same")
    return out


def _analysis(path: Path, runs_shown: int):
    with open_results(path) as f:
        an = analyse(f)
        runs = plots.read_runs(f, an.rows, runs_shown if an.n_runs > 1 else 0)
    return an, runs


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> Path:
    scenario = load_scenario(CONFIG, {"monte_carlo.runs": 1, "duration_s": 20.0, "monte_carlo.n_jobs": 1})
    path = tmp_path_factory.mktemp("one") / "one.h5"
    run_monte_carlo(scenario, path, n_jobs=1, progress=False)
    return path


@pytest.fixture(scope="module")
def turning(tmp_path_factory) -> Path:
    """A two-position turntable run (issue 18): the figures carry the true attitude on top."""
    motion = {"kind": "positions", "slew_rate_dps": 10.0, "positions": [
        {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 20.0},
        {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 150.0, "dwell_s": 20.0}]}
    scenario = load_scenario(CONFIG, {"monte_carlo.runs": 4, "duration_s": None, "monte_carlo.n_jobs": 1,
                                      "motion": motion, "output.record_every": 5})
    path = tmp_path_factory.mktemp("turn") / "turn.h5"
    run_monte_carlo(scenario, path, n_jobs=1, progress=False)
    return path


def test_a_turntable_profile_is_drawn_above_the_errors(turning, results):
    an, runs = _analysis(turning, 2)
    angles = plots.profile_angles_deg(an)
    # the yaw goes from 60° to 150° during the slew (20 s … 29 s), roll and pitch stay
    t = an.time_s
    assert abs(angles[t <= 20.0, 2] - 60.0).max() < 1e-9 and abs(angles[t >= 29.0, 2] - 150.0).max() < 1e-9
    assert np.ptp(angles[:, 0]) < 1e-9 and np.ptp(angles[:, 1]) < 1e-9
    fig = plots.group_figure(an, "misalignment", an.layout.slice("misalignment"), runs)
    assert len(fig.axes) == 4 and "attitude" in fig.axes[0].get_ylabel()
    assert not layout_problems(fig) and not legend_clashes(fig)
    static, _ = _analysis(results, 0)
    assert plots.profile_angles_deg(static) is None
    assert len(plots.group_figure(static, "misalignment", static.layout.slice("misalignment"), None).axes) == 3


def _every_figure(results, single):
    an, runs = _analysis(results, 3)
    one, _ = _analysis(single, 3)
    figs = {f"{g}": plots.group_figure(an, g, sl, runs) for g, sl in an.layout.slices}
    figs.update({f"one run {g}": plots.group_figure(one, g, sl, None) for g, sl in one.layout.slices})
    figs["symlog velocity"] = plots.group_figure(an, "velocity", an.layout.slice("velocity"), runs, "symlog")
    figs["consistency"] = plots.consistency_figure(an)
    figs["one run consistency"] = plots.consistency_figure(one)
    pair = [("a", an), ("b", one)]
    figs["p0"] = plots.p0_figure(pair)
    figs["state psi_D"] = plots.state_figure(pair, "psi_D", r"$\psi_D$")
    figs["filters"] = plots.filters_figure(pair, "filters")
    return figs


@pytest.fixture(scope="module")
def every_figure(results, single) -> dict:
    """Every kind of figure, drawn once for the layout tests."""
    return _every_figure(results, single)


def test_no_text_overlaps_and_every_legend_entry_has_its_own_style(every_figure):
    figs = every_figure
    problems = {k: layout_problems(f) + legend_clashes(f) for k, f in figs.items()}
    assert not {k: v for k, v in problems.items() if v}, problems
    # no axis multiplier anywhere: the units are chosen so that the tick labels say it all
    offsets = [k for k, f in figs.items() for ax in f.axes if ax.yaxis.get_offset_text().get_text()]
    assert not offsets


def test_the_checks_see_an_overlap_and_a_style_clash():
    """The two checks above can fail: stacked panels with an axis multiplier and no room for it,
    two legend entries in the same style."""
    fig = plots.new_figure(4.0)
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"hspace": 0.05})
    for ax in axes:
        ax.plot(np.arange(10), 4e-5 * np.sin(np.arange(10)), color="k")
    axes[1].plot(np.arange(10), np.zeros(10), color="k")
    fig.legend(axes[1].get_lines(), ["one", "two"], loc="lower center")
    assert any("overlaps" in p for p in layout_problems(fig))
    assert legend_clashes(fig) == ["'one' and 'two' look the same"]


def test_log_axes_have_two_labelled_ticks(every_figure):
    for name, fig in every_figure.items():
        fig.canvas.draw()
        for ax in fig.axes:
            if ax.get_yscale() != "log":
                continue
            lo, hi = ax.get_ylim()
            shown = [t for t in ax.yaxis.get_major_ticks() if t.label1.get_text() and lo <= t.get_loc() <= hi]
            assert len(shown) >= 2, (name, ax.get_title(), lo, hi)


def test_one_run_has_no_band_of_the_mean_and_says_run(single):
    one, _ = _analysis(single, 3)
    fig = plots.group_figure(one, "misalignment", one.layout.slice("misalignment"), None)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert not any("sqrt{N}" in s or "individual" in s for s in labels)
    assert "posterior error of the run" in labels
    assert "1 run," in fig._suptitle.get_text() and "1 runs" not in fig._suptitle.get_text()


def test_consistency_titles_say_where_the_records_are(results):
    an, _ = _analysis(results, 0)
    fig = plots.consistency_figure(an)
    titles = [ax.get_title() for ax in fig.axes]
    for title, (_g, sl) in zip(titles[-len(an.layout.groups):], an.layout.slices, strict=True):
        below, inside, above = an.post.band_shares(an.post.anees_group(sl), 3)
        assert f"{100 * inside:.0f} % in band" in title
        if below > 0:
            assert f"{100 * below:.0f} % below" in title


def test_plot_refuses_to_overwrite_a_figure_without_force(results, tmp_path, capsys):
    """Every target is checked before a figure is drawn: one existing figure and nothing is written."""
    out = tmp_path / "figs"
    out.mkdir()
    existing = out / "default_misalignment.png"
    existing.write_bytes(b"an existing figure")
    capsys.readouterr()
    assert main(["plot", str(results), "--out", str(out), "--format", "png", "--dpi", DPI]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {existing}: exists; pass --force to overwrite it\n"
    assert sorted(p.name for p in out.iterdir()) == [existing.name] and existing.read_bytes() == b"an existing figure"
    from insalign.report.plots import check_figures

    check_figures(results, [existing], force=True)   # with --force the same targets pass the check
    with pytest.raises(TargetError, match="is also the results file"):
        check_figures(results, [results], force=True)
