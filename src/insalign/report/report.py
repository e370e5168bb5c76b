"""The assignment report (``align report DIR``): ``report.md``, ``report.html``, ``values.json``, ``figures/``.

Long because: it answers the assignment part by part, each part's numbers gathered for its
template section; the prose itself is in templates/report.md.j2.

Built from the results of the assignment sweep (``make assignment``): one HDF5 file per
experiment and ``observability.json``. The experiments are the scenarios of the configs folder
(:func:`experiments`: every ``*.yaml`` but ``base.yaml``, the same rule as the Makefile's);
without ``--configs`` they are the results files found in DIR.

* **Numbers** come from the tested functions: per-state statistics, verdicts, ANEES, the subspace
  consistency and the limits σ∞, e∞ from :func:`insalign.analysis.summary.summarize` (the dictionary
  ``align summary --json`` prints); histories at fixed times from the analysis' across-run moments;
  the observability items from ``observability.json``. What is computed here (bias/drift resolved
  in NED, the field's angles, ratios, the automatic checks) is registered as ``derived``.
* **Prose** lives in ``templates/report.md.j2`` (Jinja2); each experiment's first paragraph is
  ``summary_intro.j2``, the same text ``align summary`` prints.
* **Rendering**: :mod:`insalign.report.render` — one Markdown text, HTML from it with markdown-it-py;
  figures are linked (``figures/…``), embedded as base64 only with ``self_contained``.

Every number the text shows is registered, when it is shown, under a key that says where it was
read (:class:`insalign.report.render.Values`) and written to ``values.json`` with its SI value:
``<experiment>:summary:<path>`` is a path in ``align summary --json``, ``observability:<path>``
one in ``observability.json``, ``<experiment>:moments:<name>[record].<state>`` an across-run
moment (``stats/``), ``<experiment>:site:…`` / ``:attrs:…`` / ``:runs:…`` read from the file,
``…derived:…`` computed here from those.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from insalign import __version__
from insalign.analysis.coarse_windows import compare_coarse
from insalign.analysis.consistency import display_unit, honest_groups
from insalign.analysis.results import READ_BUDGET_BYTES, Analysis, analyse
from insalign.analysis.summary import observable_directions, summarize
from insalign.core.errors import BadInputError
from insalign.core.files import atomic_write, write_together
from insalign.core.states import CENTRE_GROUPS, GROUPS, LAYOUT
from insalign.io.store import ResultsError, open_results
from insalign.report import plots
from insalign.report.coarse_figure import coarse_window_figure
from insalign.report.render import Num, Tree, Values, markdown_to_html, render
from insalign.report.summary_text import summary_context
from insalign.scenario.config import ConfigError, load_scenario

#: The scenario every experiment inherits; not an experiment itself (the Makefile filters it out too).
BASE_FILE = "base.yaml"
OBSERVABILITY_FILE = "observability.json"
VALUES_FILE = "values.json"
TEMPLATE = "report.md.j2"
#: Fixed times of the comparison tables (s); the last record is always added.
TIMES_S = (10.0, 60.0, 300.0)
#: Individual runs drawn in the Monte Carlo group figures.
RUNS_SHOWN = 10
#: "The mean oscillates about zero": |mean| ≤ 3σ/√N at the end and in this share of the records …
OSC_BAND_FRACTION = 0.9
#: … and at least this many sign changes of the mean over the run.
OSC_MIN_CROSSINGS = 3
#: Checks: filter σ this much below the unobservable floor, EKF/LKF spread ratio above this.
FLOOR_TOLERANCE = 0.02
SPREAD_RATIO_FLAG = 2.0
#: Checks: relative slack on e∞ before a mean error is flagged (on top of the statistical terms).
LIMIT_TOLERANCE = 0.1
NED = ("N", "E", "D")


class ReportError(BadInputError):
    """Nothing to report on (one-line message; the CLI exits with 2)."""


# ============================================================================ the experiments

@dataclass(frozen=True)
class Spec:
    """One experiment of the sweep: its file stem, a title and its scenario file (None without --configs)."""

    stem: str
    title: str
    source: Path | None = None


def _title(text: str) -> str:
    """A scenario file's title: its first comment line without ``#``; when the sentence goes on
    in the next line, cut at the line's last clause (`` (`` or ``, ``)."""
    lines = [ln.strip() for ln in text.splitlines()]
    for j, line in enumerate(lines):
        if not line.startswith("#"):
            if line:
                break
            continue
        title = line.lstrip("#").strip()
        follows = j + 1 < len(lines) and lines[j + 1].startswith("#") and lines[j + 1].lstrip("#").strip()
        if follows and not title.endswith((".", ",", ";")):
            cut = max(title.rfind(" ("), title.rfind(", "))       # the sentence goes on: end at its last clause
            title = title[:cut] if cut > 20 else title
        return title.rstrip(" .,;:")
    return ""


def experiments(configs_dir: str | Path) -> list[Spec]:
    """The experiments of a configs folder: every ``*.yaml`` but :data:`BASE_FILE`, by name."""
    d = Path(configs_dir)
    return [Spec(p.stem, _title(p.read_text(encoding="utf-8", errors="replace")), p)
            for p in sorted(d.glob("*.yaml")) if p.name != BASE_FILE]


def time_points(t: np.ndarray) -> list[tuple[int, str]]:
    """Records of :data:`TIMES_S` inside the run, then the last record: (index, label)."""
    out = []
    for T in TIMES_S:
        if T < t[-1] - 1e-9:
            k = int(np.searchsorted(t, T - 1e-9))
            out.append((k, f"{t[k]:g} s"))
    out.append((t.size - 1, f"end ({t[-1]:g} s)"))
    return out


def _attr(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _yaml(text: str):
    import yaml

    try:
        v = yaml.safe_load(text) if text else {}
    except yaml.YAMLError:
        return {}
    return v if isinstance(v, dict) else {}


def _flatten(d, pre: str = "") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{pre}{k}."))
    else:
        out[pre[:-1]] = d
    return out


def scenario_diff(path: Path, stored_yaml: str) -> list[tuple[str, object, object]]:
    """Keys in which a stored scenario differs from its source file: (key, stored, source)."""

    try:
        ref = _yaml(load_scenario(path).to_yaml())
    except ConfigError as err:
        return [("(source)", None, f"does not load: {err}")]
    a, b = _flatten(ref), _flatten(_yaml(stored_yaml))
    return [(k, b.get(k), a.get(k)) for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k) and k != "format_version"]


@dataclass
class Experiment:
    """One results file, analysed, with what the template reads from it."""

    spec: Spec
    path: Path
    problem: str | None = None          #: None when loaded; else why not
    an: Analysis | None = None
    summary: dict | None = None
    attrs: dict = field(default_factory=dict)
    site: dict = field(default_factory=dict)
    runs: np.ndarray | None = None      #: posterior errors of the runs drawn in the figures
    derived: dict = field(default_factory=dict)
    diff: list = field(default_factory=list)
    created: _dt.datetime | None = None
    mtime: _dt.datetime | None = None

    @property
    def stem(self) -> str:
        return self.spec.stem

    @property
    def ok(self) -> bool:
        return self.problem is None

    @property
    def n(self) -> int:
        return self.an.n_runs

    @property
    def t(self) -> np.ndarray:
        return self.an.time_s

    @property
    def layout(self):
        return self.an.layout

    @property
    def honest(self):
        """The groups the verdicts judge (all but velocity, :func:`~insalign.analysis.consistency.honest_groups`)."""
        return honest_groups(self.layout)

    @property
    def error_groups(self):
        """The groups the report tabulates state by state: the navigation and sensor errors, not a
        moving base's centre oscillators (shaping states of the base's motion, judged in the
        ANEES with the rest; their own figures are drawn by ``align plot``)."""
        return tuple(g for g in self.layout.groups if g not in CENTRE_GROUPS)

    # ---------------------------------------------------------------- what the template reads
    @property
    def s(self) -> Tree:
        """The summary (``align summary --json``) as a traced tree."""
        return Tree(self.summary, f"{self.stem}:summary:")

    @property
    def a(self) -> Tree:
        return Tree(self.attrs, f"{self.stem}:attrs:")

    @property
    def site_t(self) -> Tree:
        return Tree({k: np.asarray(v).tolist() if not isinstance(v, str) else v for k, v in self.site.items()},
                    f"{self.stem}:site:")

    @property
    def d(self) -> Tree:
        return Tree(self.derived, f"{self.stem}:derived:")

    def m(self, moment: str, k: int, state: str) -> Num:
        """An across-run moment of ``stats/`` at record k."""
        return Num(f"{self.stem}:moments:{moment}[{k}].{state}",
                   float(self.an.moments[moment][k, self.layout.index(state)]))

    def limit(self, kind: str, state: str) -> Num:
        """``sigma_floor`` or ``mean_error_limit`` of a state from the summary's ``limits`` (shown as
        "—" for a file without the final covariance they need)."""
        lim = (self.summary.get("limits") or {}).get(kind, {})
        return Num(f"{self.stem}:summary:limits.{kind}.{state}", lim.get(state))

    def unit(self, group: str) -> str:
        """The group's unit in this file's tables, by the magnitude shown (as ``align summary``)."""
        rows = [r for r in self.summary["states"] if r["group"] == group]
        big = max((abs(v) for r in rows for v in (r["final_mean_error"], r["final_std_across_runs"],
                                                   r["final_sigma_post_mean"]) if v is not None), default=0.0)
        return display_unit(group, big, self.layout)[0]

    @property
    def times(self) -> list[tuple[int, str]]:
        return time_points(self.t)

    @property
    def k_end(self) -> int:
        return int(self.t.size - 1)

    @property
    def wall_s(self) -> float | None:
        if self.created is None or self.mtime is None:
            return None
        return (self.mtime - self.created).total_seconds()

    def state(self, name: str) -> dict:
        return self.summary["states"][self.layout.index(name)]

    def intro(self) -> dict:
        """The context of ``summary_intro.j2`` for this experiment (its numbers traced)."""
        return summary_context(self.summary, f"{self.stem}:summary:", self.layout)


def _read_mean_over_runs(f, name: str, rows: np.ndarray, budget: int = READ_BUDGET_BYTES) -> np.ndarray:
    ds = f[name]
    N, K = ds.shape[0], ds.shape[1]
    out = np.empty(ds.shape[1:])
    step = max(1, budget // max(1, N * int(np.prod(ds.shape[2:])) * 8))
    for k0 in range(0, K, step):
        block = ds[:, k0:k0 + step]
        out[k0:k0 + step] = (block if rows.size == N else block[rows]).mean(axis=0)
    return out


def load_experiment(results_dir: Path, spec: Spec) -> Experiment:
    """Analyse one results file and read what the report needs beyond the summary."""

    path = results_dir / f"{spec.stem}.h5"
    x = Experiment(spec, path)
    if not path.exists():
        x.problem = "missing"
        return x
    try:
        with open_results(path) as f:
            mode = str(_attr(f.attrs.get("mode", "monte_carlo")))
            if mode != "monte_carlo":        # no runs to compare: not an experiment of the report
                x.problem = (f"a {mode} results file, not a Monte Carlo run (the report compares Monte Carlo "
                             "experiments; align summary and align plot read it)")
                return x
            an = analyse(f)
            x.an, x.summary = an, summarize(an)
            x.attrs = {k: _attr(v) for k, v in f.attrs.items() if k not in ("state_names", "config_yaml")}
            x.attrs["config_yaml"] = str(_attr(f.attrs.get("config_yaml", "")))
            x.site = {k: np.asarray(v[...]) for k, v in f["site"].items()}
            x.site.update({f"attr_{k}": _attr(v) for k, v in f["site"].attrs.items()})
            if an.n_runs > 1:
                sel = [int(r) for r in an.rows[:RUNS_SHOWN]]
                x.runs = np.asarray(f["runs/error_post"][sel, :, :])
            x.derived = _derived(f, x)
    except (ResultsError, OSError, KeyError, ValueError) as err:
        x.problem = f"unreadable ({str(err).splitlines()[0] if str(err) else err.__class__.__name__})"
        x.an = x.summary = None
        return x
    try:
        x.created = _dt.datetime.fromisoformat(str(x.attrs.get("created_utc")))
    except ValueError:
        x.created = None
    x.mtime = _dt.datetime.fromtimestamp(os.stat(path).st_mtime, tz=_dt.timezone.utc)
    if spec.source is not None and spec.source.exists():
        x.diff = scenario_diff(spec.source, x.attrs["config_yaml"])
    return x


def _derived(f, x: Experiment) -> dict:
    """The numbers computed here from the file (``<stem>:derived:`` / ``:runs:`` keys)."""
    an, layout = x.an, x.an.layout
    C = np.asarray(x.site["C_body_from_ned"]).T                      # C_ned←body
    bsl, dsl = layout.slice("accel_bias"), layout.slice("gyro_drift")
    truth_body = np.concatenate([x.site["accel_bias_body_mps2"], x.site["gyro_drift_body_rps"]])
    d: dict = {"truth_ned": [*(C @ truth_body[:3]), *(C @ truth_body[3:])]}
    ned = {}
    rows = an.rows
    for k, _ in time_points(an.time_s):
        e = np.asarray(f["runs/error_post"][:, k, :])
        e = e if rows.size == e.shape[0] else e[rows]
        v = np.concatenate([e[:, bsl] @ C.T, e[:, dsl] @ C.T], axis=1)
        ned[str(k)] = {"mean": v.mean(axis=0).tolist(),
                       "std": (v.std(axis=0, ddof=1) if v.shape[0] > 1 else np.zeros(6)).tolist()}
    d["error_post_ned"] = ned
    end = np.asarray(ned[str(an.time_s.size - 1)]["mean"])
    tn = np.asarray(d["truth_ned"])
    d["error_reduced_fraction"] = [None if t == 0 else float(1.0 - abs(e) / abs(t)) for e, t in zip(end, tn,
                                                                                                     strict=True)]
    m = an.moments
    d["estimate_mean_end"] = dict(zip(layout.names, (m["truth_mean"][-1] + m["error_post_mean"][-1]).tolist(),
                                      strict=True))
    P0 = np.asarray(x.site["P0"])
    sig0 = np.sqrt(np.diag(P0))
    d["P0_sigma"] = dict(zip(layout.names, sig0.tolist(), strict=True))
    d["P0_max_abs_correlation"] = (float(np.abs(P0 / np.outer(sig0, sig0) - np.eye(layout.n)).max())
                                   if np.all(sig0 > 0) else 0.0)
    s = x.summary
    d["abs_e_over_sigma"] = {r["state"]: (abs(r["final_mean_error"]) / r["final_sigma_post_mean"]
                                          if r["final_mean_error"] is not None and r["final_sigma_post_mean"]
                                          else None) for r in s["states"]}
    d["verdict_counts"] = {v: sum(r["verdict"] == v for r in s["states"])
                           for v in ("consistent", "pessimistic", "optimistic")}
    g = float(x.site["gravity_mps2"])
    lat = float(x.site["latitude_rad"])
    d["omega_cos_lat"] = float(np.linalg.norm(x.site["earth_rate_ned_rps"])) * math.cos(lat)
    d["gravity"] = g
    if "mag_field_ned_nT" in x.site:
        mf = np.asarray(x.site["mag_field_ned_nT"], float)
        H = math.hypot(mf[0], mf[1])
        d["mag"] = {"H_nT": H, "F_nT": float(np.linalg.norm(mf)), "inclination": math.atan2(mf[2], H),
                    "declination": math.atan2(mf[1], mf[0]),
                    "heading_sigma": float(x.site.get("mag_sigma_nT", math.nan)) / H}
    if "calibration" in f["runs"]:
        cal = _read_mean_over_runs(f, "runs/calibration", rows)
        last = np.asarray(f["runs/calibration"][:, -1])
        last = last if rows.size == last.shape[0] else last[rows]
        names = [layout.names[i] for i in layout.calibration_states]
        d["calibration_mean_end"] = dict(zip(names, cal[-1].tolist(), strict=True))
        d["calibration_std_end"] = dict(zip(names, (last.std(axis=0, ddof=1) if last.shape[0] > 1
                                                    else np.zeros(last.shape[1])).tolist(), strict=True))
    d["truth_body"] = dict(zip([layout.names[i] for i in range(bsl.start, bsl.stop)]
                               + [layout.names[i] for i in range(dsl.start, dsl.stop)], truth_body.tolist(),
                               strict=True))
    d["oscillation"] = _oscillation(x)
    return d


def _oscillation(x: Experiment) -> dict:
    """Per state: share of the records with |mean| ≤ 3σ/√N, sign changes of the mean, the word for it."""
    an = x.an
    m, N, j0 = an.moments, an.n_runs, an.post.first_record
    out = {}
    for i, n in enumerate(an.layout.names):
        mean = m["error_post_mean"][j0:, i]
        band = 3.0 * m["sigma_post_mean"][j0:, i] / math.sqrt(N)
        frac = float(np.mean(np.abs(mean) <= band)) if mean.size else math.nan
        signs = np.sign(mean)
        changes = int(np.count_nonzero(np.diff(signs[signs != 0]) != 0))
        final_ok = bool(x.state(n)["mean_within_3sigma_sqrtN"])
        if final_ok and frac >= OSC_BAND_FRACTION and changes >= OSC_MIN_CROSSINGS:
            word = "oscillates"
        elif final_ok and frac >= OSC_BAND_FRACTION:
            word = "offset inside"
        else:
            word = "offset outside"
        out[n] = {"mean_in_band_fraction": frac, "mean_sign_changes": changes, "word": word}
    return out


# ============================================================================ checks

def checks(xs: dict[str, Experiment], obs: dict | None) -> list[dict]:
    """Automatic flags on the numbers (a flag is not necessarily a defect: the template says which
    ones the set-up predicts). Each item: kind, stem, and the traced numbers it quotes."""
    out = []
    for x in xs.values():
        if not x.ok or "limits" not in x.summary:
            continue
        s = x.s
        lim = x.summary["limits"]
        below, off = [], []
        for g in honest_groups(x.layout):
            for n in g.names:
                r = x.state(n)
                floor, e_inf = lim["sigma_floor"][n], lim["mean_error_limit"][n]
                sig, mean, sd = r["final_sigma_post_mean"], r["final_mean_error"], r["final_std_across_runs"]
                if None in (sig, mean, sd) or floor <= 0:
                    continue
                unit = x.unit(g.name)
                if sig < (1.0 - FLOOR_TOLERANCE) * floor:
                    below.append({"state": n, "unit": unit, "sigma": s.states[n].final_sigma_post_mean,
                                  "floor": s.limits.sigma_floor[n],
                                  "short": Num(f"{x.stem}:derived:sigma_below_floor.{n}", 1.0 - sig / floor)})
                # σ of the part still observable-but-unresolved: the mean may still be that far from e∞
                sig_obs = math.sqrt(max(sig * sig - floor ** 2, 0.0))
                tol = LIMIT_TOLERANCE * abs(e_inf) + 3.0 * sig_obs + 3.0 * sd / math.sqrt(x.n)
                if x.an.truth == "fixed" and abs(mean - e_inf) > tol:
                    off.append({"state": n, "unit": unit, "mean": s.states[n].final_mean_error,
                                "limit": s.limits.mean_error_limit[n]})
        if below:
            out.append({"kind": "below_floor", "stem": x.stem, "items": below, "x": x,
                        "sigma_v": x.an.config.get("filter", {}).get("velocity_sigma_mps")})
        if off:
            out.append({"kind": "off_limit", "stem": x.stem, "items": off, "x": x})
        opt = [n for n in x.layout.names if x.state(n)["verdict"] == "optimistic"]
        if opt:
            out.append({"kind": "optimistic", "stem": x.stem, "x": x,
                        "items": [{"state": n, "rho": s.states[n].rms_ratio} for n in opt]})
    for a, b in (("lkf-mc", "ekf"), ("lkf-mag", "ekf-mag")):
        xa, xb = xs.get(a), xs.get(b)
        if xa is None or xb is None or not (xa.ok and xb.ok):
            continue
        big = []
        for n in xa.layout.names:
            sa, sb = xa.state(n)["final_std_across_runs"], xb.state(n)["final_std_across_runs"]
            if sa and sb and sb > SPREAD_RATIO_FLAG * sa:
                big.append({"state": n, "ratio": Num(f"derived:spread_ratio_{b}_over_{a}.{n}", sb / sa)})
        if big:
            out.append({"kind": "spread", "stem": b, "other": a, "items": big})
    x = xs.get("drawn-triad")
    if x is not None and x.ok and (x.summary["anees"]["fraction_in_band"] or 0.0) < 0.8:
        out.append({"kind": "drawn_band", "stem": x.stem, "x": x})
    return out


# ============================================================================ figures

class Figures:
    """Figures asked for by the template. The first (dry) rendering only records what is asked;
    :meth:`draw` then draws them (with progress); the second rendering returns the same text."""

    def __init__(self, report_dir: Path, xs: dict[str, Experiment], dpi: int) -> None:
        self.dir, self.xs, self.dpi = report_dir, xs, dpi
        self.wanted: dict[str, tuple] = {}

    def _md(self, rel: str, caption: str) -> str:
        alt = re.sub(r"[\[\]*`]", "", caption)[:120]
        return f"![{alt}]({rel})\n*{caption}*"

    def figure(self, stem: str, kind: str, caption: str) -> str:
        """One figure of an experiment (a state group or ``consistency``)."""
        x = self.xs.get(stem)
        if x is None or not x.ok:
            return ""
        rel = f"figures/{stem}_{kind}.png"
        self.wanted.setdefault(rel, ("one", stem, kind))
        return self._md(rel, caption)

    def compare(self, fname: str, kind: str, stems, caption: str, title: str = "") -> str:
        """A comparison figure ``figures/<fname>.png`` of several experiments; ``kind`` is ``p0``
        (:func:`insalign.report.plots.p0_figure`), ``state:<name>`` (``state_figure``) or ``filters``."""
        items = tuple(s for s in stems if s in self.xs and self.xs[s].ok)
        if not items:
            return ""
        rel = f"figures/{fname}.png"
        self.wanted.setdefault(rel, ("compare", kind, items, title))
        return self._md(rel, caption)

    def coarse(self, comparison, stem: str, caption: str) -> str:
        """The base-motion figure (TRIAD vs the inertial frame by window) of ``stem``'s scenario."""
        if comparison is None:
            return ""
        rel = f"figures/{stem}_coarse_windows.png"
        self.wanted.setdefault(rel, ("coarse", comparison, stem))
        return self._md(rel, caption)

    def draw(self, progress=None) -> list[Path]:

        written = []
        total = len(self.wanted)
        for i, (rel, spec) in enumerate(self.wanted.items()):
            if progress is not None:
                progress(f"figure {i + 1}/{total}: {Path(rel).stem}")
            if spec[0] == "coarse":
                fig = coarse_window_figure(spec[1], spec[2])
            elif spec[0] == "one":
                x = self.xs[spec[1]]
                kind = spec[2]
                if kind == "consistency":
                    fig = plots.consistency_figure(x.an)
                else:
                    fig = plots.group_figure(x.an, kind, x.layout.slice(kind), x.runs)
            else:
                _, name, stems, title = spec
                items = [(s, self.xs[s].an) for s in stems]
                if name == "p0":
                    fig = plots.p0_figure(items)
                elif name.startswith("state:"):
                    fig = plots.state_figure(items, name.split(":", 1)[1], title)
                else:
                    fig = plots.filters_figure(items, title)
            written.append(plots.save(fig, self.dir / rel, self.dpi))
        return written


# ============================================================================ the report

@dataclass
class ReportResult:
    markdown: Path
    html: Path
    values_path: Path
    figures: list[Path]
    warnings: list[str]
    missing: list[str]
    values: dict
    lines: int = 0


def _load_observability(path: Path) -> tuple[dict | None, str | None]:
    if not path.exists():
        return None, "missing"
    try:
        obs = json.loads(path.read_text())
        _ = obs["cases"][0]["states"]
    except (ValueError, KeyError, IndexError, TypeError) as err:
        return None, f"unreadable ({err.__class__.__name__})"
    return obs, None


def build_report(results_dir: str | Path, configs_dir: str | Path | None = None, dpi: int = 110,
                 self_contained: bool = False, progress=None) -> ReportResult:
    """Write ``report.md``, ``report.html``, ``values.json`` and ``figures/`` in ``results_dir``.

    ``progress(text)`` is called before each step (loading a file, drawing a figure, writing).
    Raises :class:`ReportError` when the directory holds no results at all. Missing or unreadable
    experiment files are noted in their sections and in ``warnings``.
    """
    rdir = Path(results_dir)
    if not rdir.exists():
        raise ReportError(f"{rdir}: no such directory")
    if not rdir.is_dir():
        raise ReportError(f"{rdir}: not a directory")
    warnings: list[str] = []
    cdir = None if configs_dir is None else Path(configs_dir)
    if cdir is not None and not cdir.is_dir():
        raise ReportError(f"{cdir}: --configs is not a directory (expected the folder of the sweep's scenarios)")
    specs = experiments(cdir) if cdir is not None else [Spec(p.stem, "") for p in sorted(rdir.glob("*.h5"))]
    if cdir is not None and not specs:
        raise ReportError(f"{cdir}: no scenario files (*.yaml other than {BASE_FILE})")
    present = [s for s in specs if (rdir / f"{s.stem}.h5").exists()]
    if not present and not (rdir / OBSERVABILITY_FILE).exists():
        raise ReportError(f"{rdir}: no results files (expected "
                          + (f"{specs[0].stem}.h5 … and " if specs else "*.h5 and ")
                          + f"{OBSERVABILITY_FILE} from make assignment)")
    step = progress or (lambda text: None)
    xs: dict[str, Experiment] = {}
    for i, spec in enumerate(specs):
        step(f"reading {spec.stem}.h5 ({i + 1}/{len(specs)})")
        xs[spec.stem] = load_experiment(rdir, spec)
    obs, obs_problem = _load_observability(rdir / OBSERVABILITY_FILE)
    missing = [f"{s.stem}.h5" for s in specs if xs[s.stem].problem == "missing"]
    if obs_problem == "missing":
        missing.append(OBSERVABILITY_FILE)
    if missing:
        warnings.append(f"{len(missing)} of {len(specs) + 1} results missing in {rdir}: {', '.join(missing)} "
                        "(their sections say so)")
    for x in xs.values():
        if x.problem and x.problem != "missing":
            warnings.append(f"{x.path}: {x.problem}; left out of the report")
    if obs_problem and obs_problem != "missing":
        warnings.append(f"{rdir / OBSERVABILITY_FILE}: {obs_problem}; left out of the report")
    if not any(x.ok for x in xs.values()) and obs is None:
        bad = [x for x in xs.values() if x.problem and x.problem != "missing"]
        why = [f"{x.path.name}: {x.problem if i == 0 else x.problem.split(' (')[0]}" for i, x in enumerate(bad)]
        raise ReportError(f"{rdir}: no results the report can use" + (f" — {'; '.join(why)}" if why else ""))
    figs = Figures(rdir, xs, dpi)
    ctx = _context(rdir, cdir, xs, obs, obs_problem, figs)
    comparison, stem = _coarse_comparison(xs, step)
    ctx["coarse"] = None if comparison is None else Tree(comparison.to_dict(), "coarse:")
    ctx["coarse_figure"] = lambda caption: figs.coarse(comparison, stem, caption)
    render(TEMPLATE, Values(), **ctx)                  # dry: which figures the text asks for
    written = figs.draw(step)
    step("writing report.md, report.html")
    values = Values()
    md = _tidy(render(TEMPLATE, values, **ctx))
    html = markdown_to_html(md, "insalign assignment report")
    if self_contained:
        html = _embed_images(html, rdir)
    paths = {"md": rdir / "report.md", "html": rdir / "report.html", "values": rdir / VALUES_FILE}
    texts = {"md": md, "html": html,
             "values": json.dumps({"note": "every number the report shows: key → SI value (or text) and the unit "
                                           "it is shown in; keys as in the report's Values section",
                                   "values": values.as_dict()}, indent=1, ensure_ascii=False, allow_nan=False)}
    with write_together():                   # the three appear together or not at all
        for k, target in paths.items():
            with atomic_write(target, suffix=".tmp") as tmp:
                tmp.write_text(texts[k], encoding="utf-8")
    return ReportResult(paths["md"], paths["html"], paths["values"], written, warnings, missing,
                        {k: v for k, (v, _u) in values.items.items()}, md.count("\n"))


#: The experiment whose scenario the base-motion section re-runs coarse alignments of, and its runs.
COARSE_STEM, COARSE_RUNS = "sway-inertial", 10


def _coarse_comparison(xs: dict[str, Experiment], step):
    """TRIAD vs the inertial frame by window on the swaying base of :data:`COARSE_STEM` (its
    scenario file; None without it)."""
    x = xs.get(COARSE_STEM)
    if x is None or x.spec.source is None or not Path(x.spec.source).exists():
        return None, COARSE_STEM
    step(f"coarse alignments by window ({COARSE_STEM}, {COARSE_RUNS} runs)")
    try:
        c = compare_coarse(load_scenario(x.spec.source), runs=COARSE_RUNS)
    except ConfigError:
        return None, COARSE_STEM
    return c, COARSE_STEM


def _tidy(md: str) -> str:
    """At most one blank line in a row; one final newline."""
    return re.sub(r"\n{3,}", "\n\n", md).strip() + "\n"


def _embed_images(html: str, base: Path) -> str:
    def repl(m: re.Match) -> str:
        p = base / m.group(1)
        if not p.is_file():
            return m.group(0)
        return 'src="data:image/png;base64,' + base64.b64encode(p.read_bytes()).decode("ascii") + '"'

    return re.sub(r'src="(figures/[^"]+\.png)"', repl, html)


def _context(rdir: Path, cdir: Path | None, xs: dict[str, Experiment], obs: dict | None, obs_problem: str | None,
             figs: Figures) -> dict:
    """Everything the template reads."""

    ok = [x for x in xs.values() if x.ok]
    layout = LAYOUT                          # the assignment's 12 states; each experiment has its own
    versions = sorted({str(x.attrs.get("insalign_version")) for x in ok})
    horizon = obs["cases"][0]["horizon_s"] if obs else None
    return {
        "version": __version__, "built_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "results_dir": str(rdir), "configs_dir": None if cdir is None else str(cdir), "base_file": BASE_FILE,
        "xs": xs, "order": list(xs), "x": {k: v for k, v in xs.items() if v.ok},
        "obs": None if obs is None else Tree(obs, "observability:"), "obs_raw": obs, "obs_problem": obs_problem,
        "obs_file": OBSERVABILITY_FILE, "values_file": VALUES_FILE,
        "riccati_matches": {x.stem: horizon is not None and abs(float(x.t[-1]) - float(horizon)) < 1e-6 for x in ok},
        "versions": versions, "layout": layout,
        "labels": {n: lab for g in GROUPS.values() for n, lab in zip(g.names, g.labels, strict=True)},
        "honest": honest_groups(layout), "ned": NED,
        "figure": figs.figure, "compare": figs.compare, "checks": checks(xs, obs),
        "observable_directions": lambda key: _directions(obs, key, ok),
        "ratio": _ratio, "num": Num,
        "changed": [x.stem for x in ok if x.diff],
        "rule": {"osc_fraction": OSC_BAND_FRACTION, "osc_crossings": OSC_MIN_CROSSINGS,
                 "floor_tolerance": FLOOR_TOLERANCE, "limit_tolerance": LIMIT_TOLERANCE,
                 "spread_flag": SPREAD_RATIO_FLAG, "runs_shown": RUNS_SHOWN},
    }


def _ratio(key: str, a, b) -> Num:
    """``a / b`` of two numbers (Num or float) as a derived Num (None when b is 0 or missing)."""
    av = a.value if isinstance(a, Num) else a
    bv = b.value if isinstance(b, Num) else b
    return Num(key, None if av is None or not bv else float(av) / float(bv))


def _directions(obs: dict | None, key: str, ok: list[Experiment]) -> list[str]:
    """Observable directions in NED of the bias (``bias_ned_mps2``) or drift (``drift_ned_rps``)
    parts of the velocity-only null vectors, in words."""
    if obs is None or not ok:
        return []
    basis = obs["cases"][0]["unobservable_basis"]
    B = np.array([u[key] for u in basis]).reshape(-1, 3)
    site = ok[0].site
    om = np.asarray(site["earth_rate_ned_rps"], float)
    om = om / np.linalg.norm(om)
    out = []
    for v in observable_directions(B):
        v = v / np.linalg.norm(v)
        k = int(np.argmax(np.abs(v)))
        if v[k] < 0:
            v = -v
        text = "(" + ", ".join(format(c, "+.3f").replace("-", "−") for c in v) + ")"
        if abs(abs(v @ om) - 1.0) < 1e-6:
            text += " = along Earth's rotation axis Ω"
        elif abs(v[k] - 1.0) < 1e-6:
            text += f" = {('north', 'east', 'down')[k]}"
        out.append(text)
    return out
