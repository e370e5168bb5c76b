"""``align report``: the assignment report built end to end from a small sweep.

The sweep is the one of ``make assignment-quick`` — every experiment of ``configs/assignment``
(:func:`insalign.report.report.experiments`, the Makefile's list) with ``QUICK_SET``-like overrides —
smaller still: 4 runs × 30 s (lkf-single 1 run), run through the Python API, plus
``observability.json`` as the Makefile writes it (horizon = the runs' duration).
"""

from __future__ import annotations

import contextlib
import html as html_lib
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest

from insalign.analysis.results import file_layout
from insalign.cli import main
from insalign.engine.montecarlo import run_monte_carlo
from insalign.engine.observability import analyse
from insalign.report.render import fmt
from insalign.report.report import OBSERVABILITY_FILE, VALUES_FILE, experiments
from insalign.scenario.config import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs" / "assignment"
STEMS = [s.stem for s in experiments(CONFIGS)]
DPI = "40"                                  # small figures keep the test fast
DURATION_S = 30.0
#: The targets of issue 16 for the full sweep; the quick one must meet them too.
MAX_MD_LINES, MAX_HTML_BYTES = 600, 1_000_000


def _quick_overrides(stem: str) -> dict:
    """As the Makefile's QUICK_SET: a turntable profile (motion.kind: positions) keeps its own length."""
    out = {"monte_carlo.runs": 1 if stem == "lkf-single" else 4, "output.record_every": 25, "monte_carlo.n_jobs": 1}
    if load_scenario(CONFIGS / f"{stem}.yaml").motion.kind != "positions":
        out["duration_s"] = DURATION_S
    return out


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
    rep = analyse(load_scenario(CONFIGS / "base.yaml", {"magnetometer.enabled": True, "duration_s": DURATION_S}))
    (d / OBSERVABILITY_FILE).write_text(json.dumps(rep.to_dict(), indent=2, allow_nan=False, default=float))
    return d


@pytest.fixture(scope="module")
def built(sweep) -> tuple[Path, int, str, str]:
    code, out, err = _run(["report", str(sweep), "--configs", str(CONFIGS), "--dpi", DPI])
    return sweep, code, out, err


def _values(d: Path) -> dict[str, object]:
    """``values.json``: key → SI value of every number the report shows."""
    return {k: v["value"] for k, v in json.loads((d / VALUES_FILE).read_text())["values"].items()}


def _table(md: str, header_start: str) -> list[list[str]]:
    """The body rows of the first table whose header line starts with ``header_start``."""
    lines = md.splitlines()
    i = next(j for j, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[i + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split(" | ")])
    return rows


def _get(d, path: str):
    cur = d
    for part in path.split("."):
        if isinstance(cur, list):
            cur = cur[int(part)] if part.isdigit() else next(x for x in cur if x.get("state", x.get("name")) == part)
        else:
            cur = cur[part]
    return cur


def test_the_experiments_are_the_configs_folder_for_the_report_and_the_makefile(tmp_path):
    assert "base" not in STEMS and {"lkf-mc", "ekf", "drawn-triad"} <= set(STEMS)
    # the Makefile reads the same folder: every experiment, and nothing else, gets a run line
    stamp = tmp_path / "stamp"
    stamp.touch()
    r = subprocess.run(["make", "-n", "assignment-quick", f"QUICK_DIR={tmp_path / 'q'}", f"STAMP={stamp}", "-o",
                        str(stamp)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    ran = re.findall(r"align run configs/assignment/([\w.-]+)\.yaml", r.stdout)
    assert sorted(ran) == sorted(STEMS)
    # a new scenario file is a new experiment; base.yaml is not one
    (tmp_path / "base.yaml").write_text("name: b\n")
    (tmp_path / "zeta.yaml").write_text("# Zeta: a title\n# that goes on\nbase: base.yaml\nname: zeta\n")
    (tmp_path / "alpha.yaml").write_text("base: base.yaml\nname: alpha\n")
    assert [(s.stem, s.title) for s in experiments(tmp_path)] == [("alpha", ""), ("zeta", "Zeta: a title")]


def test_report_is_written_with_every_section_and_meets_the_size_targets(built):
    d, code, out, err = built
    assert code == 0, err
    assert "warning" not in err
    md = (d / "report.md").read_text()
    page = (d / "report.html").read_text()
    assert f"report: {d / 'report.md'}" in out
    for stem in STEMS:
        assert f"`{stem}" in md, stem
        assert stem in page
    for section in ("Overview", "one realisation", "Part 1 (a)", "Part 1 (b)", "Effect of P(0)", "Part 1 (c)",
                    "Part 2", "Observability analysis", "drawn-triad", "Checks on the numbers", "Scenario files",
                    "Values"):
        assert re.search(rf"^#+ .*{re.escape(section)}", md, re.M), section          # a heading
    assert "Not available" not in md
    from insalign import __version__

    assert f"insalign {__version__}" in md
    rows = {r[0]: r for r in _table(md, "| file | experiment |")}
    assert all(rows[f"`{stem}.h5`"][5] == "2019" for stem in STEMS)          # the seed of base.yaml
    assert md.count("\n") <= MAX_MD_LINES
    assert len(page.encode()) <= MAX_HTML_BYTES
    # the report says how long it took, step by step, on stderr
    assert err.count("report: reading ") == len(STEMS) and "figures" in err


def test_every_experiment_starts_with_the_verdict_that_applies(built):
    d, *_ = built
    md = (d / "report.md").read_text()
    overview = {r[0]: r for r in _table(md, "| experiment | truth | verdict on |")}
    for stem in STEMS:
        s = json.loads(_run(["summary", str(d / f"{stem}.h5"), "--json"])[1])
        v = s["experiment"]["verdict"]
        row = overview[f"`{stem}`"]
        assert row[1] == s["experiment"]["truth"] and row[6] == f"**{v['verdict']}**", stem
        # fixed truth is judged with the band of one draw, drawn truth with that of N draws
        assert v["draws"] == (s["runs_used"] if s["experiment"]["truth"] == "drawn" else 1)
    assert "Experiment: fixed truth" in md and "Experiment: drawn truth" in md


def test_figures_are_linked_and_embedded_only_on_request(built, tmp_path):
    d, *_ = built
    md = (d / "report.md").read_text()
    refs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(refs) >= 15
    for rel in set(refs):
        assert (d / rel).is_file(), rel
    for extra in ("p0_effect.png", "psi_d_magnetometer.png", "ekf_vs_lkf.png"):
        assert f"figures/{extra}" in refs
    page = (d / "report.html").read_text()
    assert "data:image/png;base64," not in page
    assert sorted(re.findall(r'<img src="(figures/[^"]+)"', page)) == sorted(refs)
    copy = tmp_path / "sc"
    shutil.copytree(d, copy)
    code, _, err = _run(["report", str(copy), "--configs", str(CONFIGS), "--dpi", DPI, "--self-contained", "-q"])
    assert code == 0 and err == ""
    assert (copy / "report.html").read_text().count("data:image/png;base64,") == len(refs)


def test_html_has_no_unrendered_markdown(built):
    d, *_ = built
    page = (d / "report.html").read_text()
    body = page.split("<body>", 1)[1]
    assert "<table>" in body and "<h2>" in body and "<code>" in body and "<strong>" in body
    text = html_lib.unescape(re.sub(r"<[^>]+>", " ", re.sub(r"<code>.*?</code>", " ", body, flags=re.S)))
    for leftover in ("](", "**", "|:---", "---:|", "`", "![", "{{", "{%"):
        assert leftover not in text, leftover
    anchors = set(re.findall(r'id="([^"]+)"', body))
    for target in re.findall(r'href="#([^"]+)"', body):
        assert target in anchors, target


def test_every_number_is_traceable_to_its_source(built):
    """Each key of values.json names where its value was read; read it there again."""
    d, *_ = built
    vals = _values(d)
    summaries = {}
    counts = {"summary": 0, "observability": 0, "moments": 0, "attrs": 0, "site": 0}
    obs = json.loads((d / OBSERVABILITY_FILE).read_text())
    for key, value in vals.items():
        if key.startswith("observability:"):
            assert _get(obs, key.split(":", 1)[1]) == value, key
            counts["observability"] += 1
            continue
        if key.count(":") < 2:
            continue
        stem, kind, path = key.split(":", 2)
        if kind == "summary":
            if stem not in summaries:
                code, out, _ = _run(["summary", str(d / f"{stem}.h5"), "--json"])
                assert code == 0
                summaries[stem] = json.loads(out)
            assert _get(summaries[stem], path) == value, key
        elif kind == "moments":
            name, k, state = re.fullmatch(r"(\w+)\[(\d+)\]\.(\w+)", path).groups()
            with h5py.File(d / f"{stem}.h5") as f:
                i = file_layout(f).index(state)
                assert f[f"stats/{name}"][int(k), i] == value, key
        elif kind == "attrs":
            with h5py.File(d / f"{stem}.h5") as f:
                stored = f.attrs[path]
                assert (stored.decode() if isinstance(stored, bytes) else stored) == value, key
        elif kind == "site":
            name, *idx = path.split(".")
            with h5py.File(d / f"{stem}.h5") as f:
                if name.startswith("attr_"):
                    got = f["site"].attrs[name[5:]]
                else:
                    got = np.asarray(f[f"site/{name}"][...])
                    got = got[tuple(int(i) for i in idx)] if idx else got
                got = got.item() if isinstance(got, np.generic) else got
                assert got == value, key
        else:
            continue
        counts[kind] += 1
    assert {k.split(":")[0] for k in vals if ":summary:" in k} == set(STEMS)
    assert counts["summary"] > 300 and counts["observability"] > 30 and counts["moments"] > 20, counts
    assert counts["attrs"] >= len(STEMS) and counts["site"] > 5, counts


def test_body_tables_show_the_values(built):
    """A few cells of the body tables are the registered values, formatted (the same numbers)."""
    d, *_ = built
    md = (d / "report.md").read_text()
    vals = _values(d)
    rows = {r[0]: r for r in _table(md, "| state | mean | std | σ |")}       # lkf-mc's summary table
    summary = json.loads(_run(["summary", str(d / "lkf-mc.h5"), "--json"])[1])
    psi_d = _get(summary, "states.psi_D")
    unit = re.search(r"\*\*misalignment\*\* \((\w+)\)", md).group(1)
    assert rows["ψ_D"][3] == fmt(psi_d["final_sigma_post_mean"], unit)
    assert rows["ψ_D"][1] == fmt(psi_d["final_mean_error"], unit, "+.3g")
    assert rows["ψ_D"][-1] == psi_d["verdict"]
    assert vals["lkf-mc:summary:states.psi_D.final_sigma_post_mean"] == psi_d["final_sigma_post_mean"]
    ekf = json.loads(_run(["summary", str(d / "ekf.h5"), "--json"])[1])
    row = {r[0]: r for r in _table(md, "| state | LKF mean | LKF std | LKF σ | LKF verdict | EKF mean")}["∇_z"]
    unit_z = row[-1]
    assert row[6] == fmt(_get(ekf, "states.bias_z.final_std_across_runs"), unit_z)
    with h5py.File(d / "lkf-mag.h5") as f:
        m = np.asarray(f["site/mag_field_ned_nT"][...])
    inc = np.arctan2(m[2], np.hypot(m[0], m[1]))
    assert f"inclination I = {fmt(inc, '°', '+.1f')}°" in md
    assert -60 < np.degrees(inc) < -20                       # default site: about −41°


def test_missing_experiment_is_reported_and_exit_0(sweep, tmp_path):
    partial = tmp_path / "partial"
    partial.mkdir()
    for name in ("lkf-mc.h5", OBSERVABILITY_FILE):
        shutil.copy2(sweep / name, partial / name)
    code, out, err = _run(["report", str(partial), "--configs", str(CONFIGS), "--dpi", DPI, "-q"])
    assert code == 0
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "ekf.h5" in warnings[0] and "lkf-mc.h5" not in warnings[0]
    md = (partial / "report.md").read_text()
    assert "**Not available:** `ekf.h5` is missing" in md
    assert "**Not available:** `lkf-mag.h5` is missing" in md
    assert "### Consistency statistics" in md            # lkf-mc's part is there
    # without --configs the experiments are the files found
    code, _, err = _run(["report", str(partial), "--dpi", DPI, "-q"])
    assert code == 0 and "warning" not in err


def test_no_results_is_a_one_line_error(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, out, err = _run(["report", str(empty)])
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and "no results files" in err
    code, _, err = _run(["report", str(tmp_path / "nope")])
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1
    assert not (empty / "report.md").exists()
