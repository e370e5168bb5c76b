"""``align report``: the assignment report built end to end from a small sweep.

The sweep is the one of ``make assignment-quick`` (every ``configs/assignment`` scenario with
``QUICK_SET``-like overrides), smaller still — 4 runs × 30 s, lkf-single 1 run — run through the
Python API, plus ``observability.json`` exactly as the Makefile writes it.
"""

from __future__ import annotations

import ast
import contextlib
import io
import json
import re
import shutil
from pathlib import Path

import pytest

from insalign.cli import main
from insalign.config import load_scenario
from insalign.montecarlo import run_monte_carlo
from insalign.observability import analyse
from insalign.report import EXPERIMENTS, OBSERVABILITY_FILE, fmt

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs" / "assignment"
STEMS = [s for s, _ in EXPERIMENTS]
DPI = "40"                                  # small figures keep the test fast


def _quick_overrides(stem: str) -> dict:
    return {"duration_s": 30.0, "monte_carlo.runs": 1 if stem == "lkf-single" else 4, "output.record_every": 25,
            "monte_carlo.n_jobs": 1}


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("assignment-quick")
    for stem in STEMS:
        scenario = load_scenario(CONFIGS / f"{stem}.yaml", _quick_overrides(stem))
        run_monte_carlo(scenario, d / f"{stem}.h5", n_jobs=1, progress=False)
    rep = analyse(load_scenario(CONFIGS / "base.yaml", {"magnetometer.enabled": True}))
    (d / OBSERVABILITY_FILE).write_text(json.dumps(rep.to_dict(), indent=2, allow_nan=False, default=float))
    return d


@pytest.fixture(scope="module")
def built(sweep) -> tuple[Path, int, str, str]:
    code, out, err = _run(["report", str(sweep), "--configs", str(CONFIGS), "--dpi", DPI])
    return sweep, code, out, err


def _values(md: str) -> dict[str, object]:
    """The machine-readable "Values" table of the report: key → SI value."""
    part = md.split("<!-- table: values -->", 1)[1]
    vals = {}
    for line in part.splitlines():
        m = re.match(r"^\| `([^`]+)` \| (.*?) \| (.*?) \|$", line)
        if m:
            raw = m.group(2)
            vals[m.group(1)] = None if raw == "null" else ast.literal_eval(raw)
    return vals


def _table(md: str, name: str) -> list[list[str]]:
    part = md.split(f"<!-- table: {name} -->", 1)[1].strip().splitlines()
    rows = []
    for line in part:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split(" | ")])
    return rows[2:]                              # drop the header and the alignment row


def _get(d, path: str):
    cur = d
    for part in path.split("."):
        if isinstance(cur, list):
            cur = cur[int(part)] if part.isdigit() else next(x for x in cur if x.get("state", x.get("name")) == part)
        else:
            cur = cur[part]
    return cur


def test_report_is_written_and_names_every_experiment(built):
    d, code, out, err = built
    assert code == 0, err
    assert "warning" not in err
    md = (d / "report.md").read_text()
    html = (d / "report.html").read_text()
    assert f"report: {d / 'report.md'}" in out
    for stem in STEMS:
        assert f"`{stem}" in md, stem
        assert stem in html
    for section in ("Part 1 (a)", "Part 1 (b)", "Effect of P(0)", "Part 1 (c)", "Part 2", "Observability analysis",
                    "drawn-triad", "Scenario files", "Values"):
        assert section in md, section
    assert "Not available" not in md
    # provenance: version, seeds, stored scenarios
    from insalign import __version__

    assert f"insalign {__version__}" in md
    for stem in STEMS:
        assert f"{stem}: scenario stored in {stem}.h5 (config_yaml)" in md
        assert f"{stem}: source {stem}.yaml" in md
    rows = {r[0]: r for r in _table(md, "experiments")}
    assert all(rows[f"`{stem}.h5`"][5] == "2019" for stem in STEMS)          # the seed of base.yaml


def test_every_referenced_figure_exists_and_html_is_self_contained(built):
    d, *_ = built
    md = (d / "report.md").read_text()
    refs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    links = re.findall(r"\]\((figures/[^)]+)\)", md)
    assert len(refs) >= 20
    for rel in set(refs) | set(links):
        assert (d / rel).is_file(), rel
    for extra in ("p0_effect.png", "psi_d_magnetometer.png", "ekf_vs_lkf.png"):
        assert f"figures/{extra}" in refs
    html = (d / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(refs)
    assert 'src="figures/' not in html


def test_numbers_equal_align_summary_json(built):
    d, *_ = built
    md = (d / "report.md").read_text()
    vals = _values(md)
    summaries = {}
    checked = 0
    for key, value in vals.items():
        stem, kind, path = key.split(":", 2) if key.count(":") >= 2 else (None, None, None)
        if kind != "summary":
            continue
        if stem not in summaries:
            code, out, _ = _run(["summary", str(d / f"{stem}.h5"), "--json"])
            assert code == 0
            summaries[stem] = json.loads(out)
        assert _get(summaries[stem], path) == value, key
        checked += 1
    assert checked > 300
    assert {k.split(":")[0] for k in vals if ":summary:" in k} == set(STEMS)
    obs = json.loads((d / OBSERVABILITY_FILE).read_text())
    n_obs = 0
    for key, value in vals.items():
        if key.startswith("observability:"):
            assert _get(obs, key.split(":", 1)[1]) == value, key
            n_obs += 1
    assert n_obs > 50


def test_body_tables_show_the_values(built):
    """A few cells of the body tables are the registered values, formatted (the same numbers)."""
    d, *_ = built
    md = (d / "report.md").read_text()
    vals = _values(md)
    rows = {r[0]: r for r in _table(md, "lkf-mc-summary")}
    summary = json.loads(_run(["summary", str(d / "lkf-mc.h5"), "--json"])[1])
    psi_d = _get(summary, "states.psi_D")
    unit = re.search(r"\*\*misalignment\*\* \((\w+)\)", md).group(1)
    assert rows["ψ_D"][3] == fmt(psi_d["final_sigma_post_mean"], unit)
    assert rows["ψ_D"][1] == fmt(psi_d["final_mean_error"], unit, "+.3g")
    assert rows["ψ_D"][-1] == psi_d["verdict"]
    assert vals["lkf-mc:summary:states.psi_D.final_sigma_post_mean"] == psi_d["final_sigma_post_mean"]
    # EKF vs LKF table: the EKF σ of ∇_z in mg
    ekf = json.loads(_run(["summary", str(d / "ekf.h5"), "--json"])[1])
    row = {r[0]: r for r in _table(md, "ekf-vs-lkf")}["∇_z"]
    assert row[8] == fmt(_get(ekf, "states.bias_z.final_sigma_post_mean"), "mg")
    # magnetometer inclination from site/mag_field_ned_nT
    import h5py
    import numpy as np

    with h5py.File(d / "lkf-mag.h5") as f:
        m = np.asarray(f["site/mag_field_ned_nT"][...])
    inc = np.degrees(np.arctan2(m[2], np.hypot(m[0], m[1])))
    assert f"inclination I = {fmt(np.radians(inc), '°', '+.1f')}°" in md
    assert -60 < inc < -20                       # default site: about −41°


def test_missing_experiment_is_reported_and_exit_0(sweep, tmp_path):
    partial = tmp_path / "partial"
    partial.mkdir()
    for name in ("lkf-mc.h5", OBSERVABILITY_FILE):
        shutil.copy2(sweep / name, partial / name)
    code, out, err = _run(["report", str(partial), "--dpi", DPI])
    assert code == 0
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "ekf.h5" in warnings[0] and "lkf-mc.h5" not in warnings[0]
    md = (partial / "report.md").read_text()
    assert "**Not available:** `ekf.h5` is missing" in md
    assert "**Not available:** `lkf-mag.h5` is missing" in md
    assert "### Consistency statistics" in md            # lkf-mc's part is there


def test_no_results_is_a_one_line_error(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, out, err = _run(["report", str(empty)])
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and "no results files" in err
    code, _, err = _run(["report", str(tmp_path / "nope")])
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1
    assert not (empty / "report.md").exists()
