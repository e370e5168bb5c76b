"""The assignment report (``align report DIR``): ``DIR/report.md`` and a self-contained ``DIR/report.html``.

Built from the results of the assignment sweep (``make assignment``, ``configs/assignment/``):
one HDF5 file per experiment (:data:`EXPERIMENTS`) and ``observability.json``. Every number in
the report is read from those files when the report is built:

* per-state statistics, verdicts and ANEES come from :func:`insalign.statistics.summarize` of
  :func:`insalign.statistics.analyse` — the same dictionary ``align summary --json`` prints;
* time histories (σ, mean error, spread at fixed times) from the same analysis' moments;
* the observability rank, unobservable combinations and Riccati σ from ``observability.json``.

Each number shown is also registered under a key (:class:`Values`) and listed with its SI
value in the last section ("Values"), so tests and readers can check it against its source:
keys ``<experiment>:summary:<path>`` are paths into the ``align summary --json`` dictionary,
``observability:<path>`` paths into ``observability.json``; ``<experiment>:moments:…``,
``…:site:…``, ``…:runs:…`` and ``…:derived:…`` say what else was read or computed.

Figures are drawn with :func:`insalign.plots.plot_results` (five per experiment) plus three
comparison figures drawn here, all under ``DIR/figures/``; the HTML embeds them as base64 PNG.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, units
from . import statistics as st
from .states import ACCEL_BIAS, GYRO_DRIFT, LAYOUT, N_STATES, PSI, SENSOR, STATE_NAMES, V

#: The experiments of the sweep, in report order: (file stem, short description).
EXPERIMENTS: tuple[tuple[str, str], ...] = (
    ("lkf-single", "LKF, one realisation (Part 1)"),
    ("lkf-mc", "LKF Monte Carlo (Part 1 a, b)"),
    ("lkf-p0-small", "LKF, P(0) ten times too confident"),
    ("lkf-p0-large", "LKF, P(0) ten times more cautious"),
    ("lkf-p0-triad", "LKF, P(0) from the linearised TRIAD map"),
    ("lkf-mag", "LKF with magnetometer (Part 1 c)"),
    ("ekf", "EKF with reset (Part 2)"),
    ("ekf-mag", "EKF with reset and magnetometer (Part 2)"),
    ("drawn-triad", "truth drawn from the filter's prior, P(0) from TRIAD"),
)
OBSERVABILITY_FILE = "observability.json"
#: Fixed times of the comparison tables (s); the last record is always added.
TIMES_S = (10.0, 60.0, 300.0)
P0_EXPERIMENTS = ("lkf-mc", "lkf-p0-small", "lkf-p0-large", "lkf-p0-triad")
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

#: Table label of each state name (``psi_D`` → ``ψ_D``), from :data:`insalign.states.LAYOUT`.
PRETTY = dict(zip(LAYOUT.names, LAYOUT.labels, strict=True))
#: Index of ψ_D, the state of Part 1 (c).
PSI_D = LAYOUT.index("psi_D")
UNIT_FACTOR = {"m/s": 1.0, "arcsec": 1.0 / units.ARCSEC, "arcmin": 1.0 / units.ARCMIN, "deg": 1.0 / units.DEG,
               "mg": 1.0 / units.MILLI_G, "µg": 1.0 / units.MICRO_G, "deg/h": 1.0 / units.DEG_PER_HOUR,
               "%": 100.0, "1": 1.0, "s": 1.0, "nT": 1.0, "µT": 1e-3, "°": 1.0 / units.DEG}
# The comparison tables show each group in its fixed ``display_unit`` (insalign.states); the
# summary tables choose by magnitude (statistics.display_unit).
NED = ("N", "E", "D")


class ReportError(ValueError):
    """Nothing to report on (one-line message; the CLI exits with 2)."""


# ============================================================================ document model

@dataclass
class Block:
    kind: str
    data: dict


class Doc:
    """A small document model rendered to Markdown and to HTML (inline: `code`, **bold**, [a](b))."""

    def __init__(self) -> None:
        self.blocks: list[Block] = []

    def h(self, level: int, text: str, anchor: str | None = None) -> None:
        self.blocks.append(Block("h", {"level": level, "text": text, "anchor": anchor}))

    def p(self, text: str) -> None:
        self.blocks.append(Block("p", {"text": text}))

    def note(self, text: str) -> None:
        self.blocks.append(Block("note", {"text": text}))

    def ul(self, items: list[str]) -> None:
        if items:
            self.blocks.append(Block("ul", {"items": list(items)}))

    def table(self, header: list[str], rows: list[list[str]], align: str | None = None, caption: str = "",
              name: str = "") -> None:
        self.blocks.append(Block("table", {"header": header, "rows": rows, "align": align or "l" + "r" *
                                           (len(header) - 1), "caption": caption, "name": name}))

    def figure(self, path: Path, rel: str, caption: str) -> None:
        self.blocks.append(Block("figure", {"path": path, "rel": rel, "caption": caption}))

    def details(self, summary: str, text: str, lang: str = "") -> None:
        self.blocks.append(Block("details", {"summary": summary, "text": text, "lang": lang}))

    # ---------------------------------------------------------------- Markdown
    def to_markdown(self) -> str:
        out: list[str] = []
        for b in self.blocks:
            d = b.data
            if b.kind == "h":
                if d["anchor"]:
                    out.append(f'<a id="{d["anchor"]}"></a>\n')
                out.append("#" * d["level"] + " " + d["text"] + "\n")
            elif b.kind == "p":
                out.append(d["text"] + "\n")
            elif b.kind == "note":
                out.append("> " + d["text"].replace("\n", "\n> ") + "\n")
            elif b.kind == "ul":
                out.append("\n".join(f"* {it}" for it in d["items"]) + "\n")
            elif b.kind == "table":
                lines = []
                if d["name"]:
                    lines.append(f"<!-- table: {d['name']} -->")
                lines.append("| " + " | ".join(_md_cell(c) for c in d["header"]) + " |")
                lines.append("|" + "|".join(":---" if a == "l" else "---:" for a in d["align"]) + "|")
                for r in d["rows"]:
                    lines.append("| " + " | ".join(_md_cell(c) for c in r) + " |")
                out.append("\n".join(lines) + "\n")
                if d["caption"]:
                    out.append(d["caption"] + "\n")
            elif b.kind == "figure":
                out.append(f"![{_md_alt(d['caption'])}]({d['rel']})\n\n*{d['caption']}*\n")
            elif b.kind == "details":
                fence = "```"
                out.append(f"<details><summary>{html.escape(d['summary'])}</summary>\n\n{fence}{d['lang']}\n"
                           f"{d['text'].rstrip()}\n{fence}\n\n</details>\n")
        return "\n".join(out)

    # ---------------------------------------------------------------- HTML
    def to_html(self, title: str, embed: bool = True) -> str:
        body: list[str] = []
        for b in self.blocks:
            d = b.data
            if b.kind == "h":
                anchor = f' id="{d["anchor"]}"' if d["anchor"] else ""
                body.append(f"<h{d['level']}{anchor}>{_inline(d['text'])}</h{d['level']}>")
            elif b.kind == "p":
                body.append(f"<p>{_inline(d['text'])}</p>")
            elif b.kind == "note":
                body.append(f"<blockquote>{_inline(d['text'])}</blockquote>")
            elif b.kind == "ul":
                body.append("<ul>" + "".join(f"<li>{_inline(it)}</li>" for it in d["items"]) + "</ul>")
            elif b.kind == "table":
                name = f' data-table="{html.escape(d["name"])}"' if d["name"] else ""
                rows = ["<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in d["header"]) + "</tr>"]
                for r in d["rows"]:
                    rows.append("<tr>" + "".join(
                        f'<td class="{"l" if a == "l" else "r"}">{_inline(c)}</td>'
                        for c, a in zip(r, d["align"], strict=False)) + "</tr>")
                cap = f"<p class='caption'>{_inline(d['caption'])}</p>" if d["caption"] else ""
                body.append(f"<div class='tw'><table{name}>" + "".join(rows) + "</table></div>" + cap)
            elif b.kind == "figure":
                if embed and d["path"].exists():
                    src = "data:image/png;base64," + base64.b64encode(d["path"].read_bytes()).decode("ascii")
                else:
                    src = html.escape(d["rel"])
                body.append(f"<figure><img src=\"{src}\" alt=\"{html.escape(d['caption'])}\">"
                            f"<figcaption>{_inline(d['caption'])}</figcaption></figure>")
            elif b.kind == "details":
                body.append(f"<details><summary>{html.escape(d['summary'])}</summary>"
                            f"<pre>{html.escape(d['text'].rstrip())}</pre></details>")
        return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
                f"<title>{html.escape(title)}</title><style>{_CSS}</style></head>\n<body>\n"
                + "\n".join(body) + "\n</body></html>\n")


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:72rem;margin:2rem auto;
padding:0 1rem;line-height:1.45;color:#222}
h1,h2,h3{line-height:1.2} h2{border-bottom:1px solid #ccc;padding-bottom:.2rem;margin-top:2.2rem}
code{background:#f3f3f3;padding:0 .2rem;border-radius:3px;font-size:90%}
pre{background:#f6f6f6;padding:.6rem;overflow-x:auto;font-size:85%}
.tw{overflow-x:auto} table{border-collapse:collapse;margin:.6rem 0;font-size:88%}
th,td{border:1px solid #ccc;padding:.15rem .45rem} th{background:#f0f0f0} td.r{text-align:right;
font-variant-numeric:tabular-nums} td.l{text-align:left}
figure{margin:1rem 0} img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption,.caption{font-size:88%;color:#444} blockquote{border-left:4px solid #e0a000;margin:.8rem 0;
padding:.3rem .8rem;background:#fff8e6}
details{margin:.4rem 0} summary{cursor:pointer}
"""


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _md_alt(text: str) -> str:
    return re.sub(r"[\[\]*`]", "", text)[:120]


def _inline(text: str) -> str:
    """HTML of the inline Markdown subset used in the report."""
    parts = re.split(r"(`[^`]*`)", str(text))
    out = []
    for part in parts:
        if part.startswith("`") and part.endswith("`") and len(part) >= 2:
            out.append(f"<code>{html.escape(part[1:-1])}</code>")
            continue
        s = html.escape(part, quote=False)
        s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
        s = re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)", r'<a href="\2">\1</a>', s)
        out.append(s)
    return "".join(out)


# ============================================================================ numbers

class Values:
    """Every number shown in the report: key → SI value (listed in the "Values" section)."""

    def __init__(self) -> None:
        self.items: dict[str, tuple[object, str]] = {}

    def put(self, key: str, value, unit: str = "1", spec: str = ".3g") -> str:
        """Register ``value`` (SI, or a string/bool) under ``key``; return it formatted in ``unit``."""
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            self.items.setdefault(key, (None, unit))
            return "—"
        if isinstance(value, (bool, np.bool_)):
            self.items.setdefault(key, (bool(value), unit))
            return "yes" if value else "no"
        if isinstance(value, str):
            self.items.setdefault(key, (value, unit))
            return value
        if isinstance(value, (int, np.integer)) and unit == "1":
            self.items.setdefault(key, (int(value), unit))
            return str(int(value))
        v = float(value)
        self.items.setdefault(key, (v, unit))
        return fmt(v, unit, spec)


def fmt(v, unit: str = "1", spec: str = ".3g") -> str:
    if v is None or not math.isfinite(float(v)):
        return "—"
    x = float(v) * UNIT_FACTOR[unit]
    s = format(x, spec)
    if "e" in s:                      # 1.2e-05 → 1.2·10⁻⁵ is harder to compare; keep e-notation, tidy
        m, e = s.split("e")
        s = f"{m}e{int(e)}"
    return s.replace("-", "−")


def _jpath(d, path: str):
    """Value at a dotted path (``states.psi_D.final_mean_error``; list items by index or by state name)."""
    cur = d
    for part in path.split("."):
        if isinstance(cur, list):
            if part.isdigit():
                cur = cur[int(part)]
            else:
                cur = next(x for x in cur if x.get("state", x.get("name")) == part)
        else:
            cur = cur[part]
    return cur


# ============================================================================ experiments

@dataclass
class Experiment:
    stem: str
    title: str
    path: Path
    problem: str | None = None          #: None when loaded; else why not
    an: st.Analysis | None = None
    summary: dict | None = None
    attrs: dict = field(default_factory=dict)
    site: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)      #: group or "consistency" → png path
    calibration_mean: np.ndarray | None = None       #: (K, 6) mean over runs of runs/calibration
    calibration_std_final: np.ndarray | None = None  #: (6,)
    ned_err: dict = field(default_factory=dict)      #: record → (mean (6,), std (6,)) of ∇, ε errors in NED
    created: _dt.datetime | None = None
    mtime: _dt.datetime | None = None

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
    def C_ned_from_body(self) -> np.ndarray:
        return np.asarray(self.site["C_body_from_ned"]).T

    @property
    def wall_s(self) -> float | None:
        if self.created is None or self.mtime is None:
            return None
        return (self.mtime - self.created).total_seconds()

    def state(self, name: str) -> dict:
        return self.summary["states"][LAYOUT.index(name)]


def _attr(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def time_points(t: np.ndarray) -> list[tuple[int, str]]:
    """Records of :data:`TIMES_S` inside the run, then the last record: (index, label)."""
    out = []
    for T in TIMES_S:
        if T < t[-1] - 1e-9:
            k = int(np.searchsorted(t, T - 1e-9))
            out.append((k, f"{t[k]:g} s"))
    out.append((t.size - 1, f"end ({t[-1]:g} s)"))
    return out


def _read_mean_over_runs(f, name: str, rows: np.ndarray, budget: int = st.READ_BUDGET_BYTES) -> np.ndarray:
    ds = f[name]
    N, K = ds.shape[0], ds.shape[1]
    out = np.empty(ds.shape[1:])
    step = max(1, budget // max(1, N * int(np.prod(ds.shape[2:])) * 8))
    for k0 in range(0, K, step):
        block = ds[:, k0:k0 + step]
        out[k0:k0 + step] = (block if rows.size == N else block[rows]).mean(axis=0)
    return out


def load_experiment(results_dir: Path, stem: str, title: str, fig_dir: Path, dpi: int) -> Experiment:
    """Analyse one results file and draw its figures (``plots.plot_results``)."""
    from . import plots
    from .store import ResultsError, open_results

    path = results_dir / f"{stem}.h5"
    exp = Experiment(stem, title, path)
    if not path.exists():
        exp.problem = "missing"
        return exp
    try:
        with open_results(path) as f:
            name = str(_attr(f.attrs.get("name", stem)))
        out = fig_dir if plots.safe_name(name) == stem else fig_dir / stem
        shown = 1 if stem == "lkf-single" else RUNS_SHOWN
        written, an = plots.plot_results(path, out, "png", runs_shown=shown, dpi=dpi)
        exp.an = an
        exp.summary = st.summarize(an)
        groups = [g.name for g in LAYOUT.groups] + ["consistency"]
        exp.figures = dict(zip(groups, written, strict=True))
        with open_results(path) as f:
            exp.attrs = {k: _attr(v) for k, v in f.attrs.items() if k != "state_names"}
            exp.site = {k: np.asarray(v[...]) for k, v in f["site"].items()}
            exp.site.update({f"attr:{k}": _attr(v) for k, v in f["site"].attrs.items()})
            rows = an.rows
            C = np.asarray(exp.site["C_body_from_ned"]).T
            for k, _ in time_points(an.time_s):
                e = np.asarray(f["runs/error_post"][:, k, SENSOR])
                e = e if rows.size == e.shape[0] else e[rows]
                ned = np.concatenate([e[:, :3] @ C.T, e[:, 3:] @ C.T], axis=1)
                exp.ned_err[k] = (ned.mean(axis=0), ned.std(axis=0, ddof=1) if ned.shape[0] > 1
                                  else np.zeros(6))
            if "runs/calibration" in f:
                exp.calibration_mean = _read_mean_over_runs(f, "runs/calibration", rows)
                last = np.asarray(f["runs/calibration"][:, -1])
                last = last if rows.size == last.shape[0] else last[rows]
                exp.calibration_std_final = last.std(axis=0, ddof=1) if last.shape[0] > 1 else np.zeros(6)
    except (ResultsError, plots.PlotError, OSError, KeyError, ValueError) as err:
        exp.problem = f"unreadable ({str(err).splitlines()[0] if str(err) else err.__class__.__name__})"
        exp.an = exp.summary = None
        return exp
    try:
        exp.created = _dt.datetime.fromisoformat(str(exp.attrs.get("created_utc")))
    except ValueError:
        exp.created = None
    exp.mtime = _dt.datetime.fromtimestamp(os.stat(path).st_mtime, tz=_dt.timezone.utc)
    return exp


# ============================================================================ the report

@dataclass
class ReportResult:
    markdown: Path
    html: Path
    figures: list[Path]
    warnings: list[str]
    missing: list[str]
    values: dict


class _Builder:
    def __init__(self, results_dir: Path, configs_dir: Path | None, dpi: int) -> None:
        self.dir = results_dir
        self.configs = configs_dir
        self.dpi = dpi
        self.fig_dir = results_dir / "figures"
        self.doc = Doc()
        self.V = Values()
        self.warnings: list[str] = []
        self.exps: dict[str, Experiment] = {}
        self.obs: dict | None = None
        self.obs_problem: str | None = None
        self.extra_figures: list[Path] = []

    # ------------------------------------------------------------------ helpers
    def e(self, stem: str) -> Experiment | None:
        x = self.exps.get(stem)
        return x if x is not None and x.ok else None

    def unavailable(self, *stems: str) -> bool:
        """Note every missing experiment of a section; True if any of them is missing."""
        bad = [s for s in stems if self.e(s) is None]
        for s in bad:
            x = self.exps[s]
            self.doc.note(f"**Not available:** `{s}.h5` is {x.problem} in `{self.dir}` — this part of the section "
                          f"is left out (run `make assignment` to produce it).")
        return bool(bad)

    def sv(self, x: Experiment, path: str, unit: str = "1", spec: str = ".3g") -> str:
        """A number from the summary dictionary (``align summary --json``)."""
        return self.V.put(f"{x.stem}:summary:{path}", _jpath(x.summary, path), unit, spec)

    def mv(self, x: Experiment, moment: str, k: int, state: str, unit: str, spec: str = ".3g",
           absolute: bool = False) -> str:
        v = float(x.an.moments[moment][k, LAYOUT.index(state)])
        key = f"{x.stem}:moments:{moment}[{k}].{state}"
        if absolute:
            return self.V.put(f"{x.stem}:derived:abs({moment}[{k}].{state})", abs(v), unit, spec)
        return self.V.put(key, v, unit, spec)

    def ov(self, path: str, unit: str = "1", spec: str = ".3g") -> str:
        return self.V.put(f"observability:{path}", _jpath(self.obs, path), unit, spec)

    def fig(self, x: Experiment, group: str, caption: str) -> None:
        p = x.figures.get(group)
        if p is not None:
            self.doc.figure(p, p.relative_to(self.dir).as_posix(), caption)

    def fig_links(self, x: Experiment) -> str:
        return ", ".join(f"[{g}]({p.relative_to(self.dir).as_posix()})" for g, p in x.figures.items())

    # ------------------------------------------------------------------ build
    def load(self) -> None:
        if not self.dir.exists():
            raise ReportError(f"{self.dir}: no such directory")
        if not self.dir.is_dir():
            raise ReportError(f"{self.dir}: not a directory")
        present = [s for s, _ in EXPERIMENTS if (self.dir / f"{s}.h5").exists()]
        if not present and not (self.dir / OBSERVABILITY_FILE).exists():
            raise ReportError(f"{self.dir}: no results files (expected {EXPERIMENTS[0][0]}.h5 … and "
                              f"{OBSERVABILITY_FILE} from make assignment)")
        self.fig_dir.mkdir(parents=True, exist_ok=True)
        for stem, title in EXPERIMENTS:
            self.exps[stem] = load_experiment(self.dir, stem, title, self.fig_dir, self.dpi)
        p = self.dir / OBSERVABILITY_FILE
        if not p.exists():
            self.obs_problem = "missing"
        else:
            try:
                self.obs = json.loads(p.read_text())
                _ = self.obs["cases"][0]["states"]
            except (ValueError, KeyError, IndexError, TypeError) as err:
                self.obs, self.obs_problem = None, f"unreadable ({err.__class__.__name__})"
        missing = [f"{s}.h5" for s, _ in EXPERIMENTS if self.exps[s].problem == "missing"]
        if self.obs_problem == "missing":
            missing.append(OBSERVABILITY_FILE)
        self.missing = missing
        if missing:
            self.warnings.append(f"{len(missing)} of {len(EXPERIMENTS) + 1} results missing in {self.dir}: "
                                 f"{', '.join(missing)} (their sections say so)")
        for s, _ in EXPERIMENTS:
            x = self.exps[s]
            if x.problem and x.problem != "missing":
                self.warnings.append(f"{x.path}: {x.problem}; left out of the report")
        if self.obs_problem and self.obs_problem != "missing":
            self.warnings.append(f"{p}: {self.obs_problem}; left out of the report")
        if not any(x.ok for x in self.exps.values()) and self.obs is None:
            raise ReportError(f"{self.dir}: no readable results files")
        self.diffs: dict[str, str] = {}
        if self.configs is not None and self.configs.is_dir():
            for stem, _ in EXPERIMENTS:
                x, src = self.exps[stem], self.configs / f"{stem}.yaml"
                if x.ok and src.exists():
                    self.diffs[stem] = self._diff(src, str(x.attrs.get("config_yaml", "")))

    def build(self) -> None:
        self.header()
        self.overview()
        self.single()
        self.part1a()
        self.part1b()
        self.p0_effect()
        self.part1c()
        self.part2()
        self.observability()
        self.drawn()
        self.checks()
        self.scenarios()
        self.values_section()

    # ------------------------------------------------------------------ header
    def header(self) -> None:
        d = self.doc
        d.h(1, "Initial alignment and calibration of a stationary strapdown INS — assignment report")
        now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        d.p(f"Built by `align report` (insalign {__version__}) on {now} from the results in `{self.dir}`. "
            "Every number below is read from those files when the report is built (the "
            "[Values](#values) section lists each one with its source); per-state statistics are those of "
            "`align summary --json` (`insalign.statistics`).")
        rows = []
        for stem, _title in EXPERIMENTS:
            x = self.exps[stem]
            if not x.ok:
                rows.append([f"`{stem}.h5`", x.problem] + [""] * 8)
                continue
            a = x.attrs
            wall = x.wall_s
            rows.append([f"`{stem}.h5`", x.title, str(a.get("filter_kind", "?")).upper()
                         + (" + mag" if a.get("magnetometer") else ""),
                         self.V.put(f"{stem}:summary:runs_used", x.summary["runs_used"])
                         + ("" if not x.an.partial else f" of {x.an.runs_planned}"),
                         self.V.put(f"{stem}:summary:t_final_s", x.summary["t_final_s"], "s", "g"),
                         self.V.put(f"{stem}:attrs:seed", int(a.get("seed", -1))),
                         f"{a.get('truth_mode', '?')} / {a.get('p0_mode', '?')}",
                         str(a.get("insalign_version", "?")), str(a.get("created_utc", "?")),
                         "—" if wall is None else self.V.put(f"{stem}:derived:wall_s", wall, "s", ".0f")])
        d.table(["file", "experiment", "filter", "runs", "duration [s]", "seed", "truth / P(0)", "version",
                 "created (UTC)", "run time [s]"], rows, align="lllrrrllll", name="experiments")
        versions = {str(x.attrs.get("insalign_version")) for x in self.exps.values() if x.ok}
        extra = ""
        if versions and versions != {__version__}:
            extra = (f" **The files were written by insalign {', '.join(sorted(versions))}, the report by "
                     f"{__version__}.**")
        d.p("Run time: the results files store only their creation time (`created_utc`, written when the "
            "file is opened, before the first run); the column is the file's modification time (the rename "
            "when the last run is stored) minus `created_utc`, to the second — the simulation and writing, "
            "without process start-up. Copying the files changes it." + extra)
        changed = [s for s, v in self.diffs.items() if v != "same"]
        if changed:
            d.note(f"{len(changed)} of {len(self.diffs)} results were run with overrides of their scenario file "
                   f"(e.g. the short sweep of `make assignment-quick`): {', '.join(f'`{c}`' for c in changed)} — "
                   "the differences are listed under [Scenario files](#scenarios).")
        missing = [s for s, _ in EXPERIMENTS if not self.exps[s].ok]
        if missing or self.obs is None:
            d.note("Missing or unreadable: " + ", ".join(
                [f"`{s}.h5` ({self.exps[s].problem})" for s in missing]
                + ([f"`{OBSERVABILITY_FILE}` ({self.obs_problem})"] if self.obs is None else [])) + ".")
        d.p("Contents: [overview](#overview) · [single realisation](#single) · [Part 1 (a)](#part1a) · "
            "[Part 1 (b)](#part1b) · [effect of P(0)](#p0) · [Part 1 (c)](#part1c) · [Part 2](#part2) · "
            "[observability](#observability) · [drawn truth](#drawn) · [scenarios](#scenarios) · "
            "[values](#values)")

    # ------------------------------------------------------------------ overview
    def overview(self) -> None:
        d = self.doc
        d.h(2, "Overview: consistency of every experiment", "overview")
        d.p(f"Per experiment at the last record: the {N_STATES}-state ANEES (full covariance eᵀP⁻¹e when the "
            "file stores it, else the diagonal Σ(e/σ)²), its 95 % χ² band, the share of records inside the band, "
            f"and how many of the {N_STATES} states the summary's verdict rule calls consistent / pessimistic / "
            "optimistic (rule: [`align summary`](#part1a)).")
        rows = []
        for stem, _ in EXPERIMENTS:
            x = self.e(stem)
            if x is None:
                rows.append([f"`{stem}`", self.exps[stem].problem, "", "", "", "", "", ""])
                continue
            s = x.summary
            counts = {v: sum(r["verdict"] == v for r in s["states"]) for v in ("consistent", "pessimistic",
                                                                              "optimistic")}
            rows.append([f"`{stem}`", "full P" if s["anees"]["method"].startswith("full") else "diagonal",
                         self.sv(x, "anees.final"), f"[{self.sv(x, 'anees.band95.0', spec='.2f')}, "
                         f"{self.sv(x, 'anees.band95.1', spec='.2f')}]",
                         self.sv(x, "anees.fraction_in_band", "%", ".0f") + " %",
                         str(counts["consistent"]), str(counts["pessimistic"]), str(counts["optimistic"])])
        d.table(["experiment", "ANEES", "final", "95 % band", "records in band", "consistent", "pessimistic",
                 "optimistic"], rows, align="llrrrrrr", name="overview")
        d.p("All figures (`figures/`, drawn with `insalign.plots`): " + "; ".join(
            f"`{s}`: {self.fig_links(self.exps[s])}" for s, _ in EXPERIMENTS if self.exps[s].ok) + ".")
        x = self.e("lkf-mc")
        if x is not None and x.attrs.get("truth_mode") == "fixed":
            d.p("In every experiment except `drawn-triad` the sensor bias and drift are the **same in every run** "
                "(`truth_mode = fixed`): the part of the error along the unobservable directions is then a "
                "common offset, not a zero-mean random error, and the ±3σ and ANEES checks say whether P(0) "
                "covered that offset rather than whether the filter is unbiased. `drawn-triad` draws the truth "
                "from the filter's own prior, the set-up in which the checks are meaningful in every "
                "direction.")

    # ------------------------------------------------------------------ single run
    def single(self) -> None:
        d = self.doc
        d.h(2, "Part 1 — one realisation (`lkf-single`)", "single")
        if self.unavailable("lkf-single"):
            return
        x = self.e("lkf-single")
        if x.n == 1:
            d.p(f"The assignment starts with one realisation: {self.sv(x, 'runs_used')} run, {len(x.t)} records "
                f"over {fmt(x.t[-1], 's', 'g')} s. The black line is that run's posterior error, the grey line "
                "the same run; the orange and blue lines are ±3σ before and after each update.")
        else:
            d.note(f"`lkf-single.h5` holds {self.sv(x, 'runs_used')} runs, not one (an override at run time?): the "
                   "figures show the mean of those runs and the first run in grey.")
        for g in LAYOUT.groups:
            self.fig(x, g.name, f"lkf-single: {g.title} — error of the single run and ±3σ "
                                "propagated / updated")
        rows = []
        for i, name in enumerate(STATE_NAMES):
            u = LAYOUT.group_of(i).display_unit
            e = x.summary["states"][i]["final_mean_error"]
            sig = x.summary["states"][i]["final_sigma_post_mean"]
            rows.append([PRETTY[name], self.sv(x, f"states.{name}.final_mean_error", u, "+.3g"),
                         self.sv(x, f"states.{name}.final_sigma_post_mean", u),
                         self.V.put(f"lkf-single:derived:abs_e_over_sigma.{name}",
                                    abs(e) / sig if e is not None and sig else None, "1", ".2f"), u])
        d.table(["state", "error e (end)", "σ (end)", "|e|/σ", "unit"], rows, name="lkf-single-final")

    # ------------------------------------------------------------------ summary table
    def summary_table(self, x: Experiment, name: str) -> None:
        s = x.summary
        rows = []
        for gname, sl in LAYOUT.slices:
            block = s["states"][sl]
            big = max((abs(v) for r in block for v in (r["final_mean_error"], r["final_std_across_runs"],
                                                        r["final_sigma_post_mean"]) if v is not None),
                      default=0.0)
            label, _k = st.display_unit(gname, big)
            unit = {"µg": "µg", "mg": "mg", "arcsec": "arcsec", "arcmin": "arcmin", "deg": "deg"}.get(label, label)
            rows.append([f"**{LAYOUT.group(gname).title}** ({label})"] + [""] * 9)
            for r in block:
                n = r["state"]
                rows.append([PRETTY[n], self.sv(x, f"states.{n}.final_mean_error", unit, "+.3g"),
                             self.sv(x, f"states.{n}.final_std_across_runs", unit),
                             self.sv(x, f"states.{n}.final_sigma_post_mean", unit),
                             self.sv(x, f"states.{n}.spread_ratio", "1", ".2f"),
                             self.sv(x, f"states.{n}.rms_ratio", "1", ".2f"),
                             self.sv(x, f"states.{n}.mean_within_3sigma_sqrtN"),
                             self.sv(x, f"states.{n}.inside_3sigma_fraction", "%", ".2f") + " %",
                             self.sv(x, f"states.{n}.nees_fraction_in_band", "%", ".0f") + " %",
                             self.sv(x, f"states.{n}.verdict")])
        rule = s["rule"]
        cap = (f"{x.stem}: {s['filter_kind'].upper()}, {self.sv(x, 'runs_used')} runs, posterior at "
               f"t = {self.sv(x, 't_final_s', 's', 'g')} s (the table of `align summary`). mean, std (across "
               f"runs), σ (mean filter σ) at the last record; RMS/σ = RMS over runs of e/σ, 99 % band "
               f"[{self.sv(x, 'rule.rms_ratio_band99.0', spec='.2f')}, "
               f"{self.sv(x, 'rule.rms_ratio_band99.1', spec='.2f')}]; μ≈0: |mean| ≤ 3σ/√N; in ±3σ: all runs "
               f"and records, expected {self.sv(x, 'rule.inside_3sigma_expected', '%', '.2f')} %, optimistic "
               f"below {self.sv(x, 'rule.inside_3sigma_min', '%', '.1f')} %; NEES ok: share of records whose "
               "per-state ANEES lies in its 95 % χ² band.")
        del rule
        self.doc.table(["state", "mean", "std", "σ", "std/σ", "RMS/σ", "μ≈0", "in ±3σ", "NEES ok", "verdict"],
                       rows, align="lrrrrrrrrl", caption=cap, name=name)

    def anees_list(self, x: Experiment) -> None:
        s = x.summary
        items = []
        blocks = [("anees", s["anees"])]
        if s["anees"]["method"].startswith("full"):
            blocks.append(("anees_diagonal", s["anees_diagonal"]))
        for key, a in blocks:
            label = "full P" if a["method"].startswith("full") else "diagonal"
            items.append(f"ANEES, {N_STATES} states ({label}): final {self.sv(x, key + '.final')}, mean "
                         f"{self.sv(x, key + '.mean')}, 95 % band [{self.sv(x, key + '.band95.0', spec='.2f')}, "
                         f"{self.sv(x, key + '.band95.1', spec='.2f')}], inside in "
                         f"{self.sv(x, key + '.fraction_in_band', '%', '.0f')} % of the records")
        for g, a in s["groups"].items():
            items.append(f"{LAYOUT.group(g).title} (n = {a['n_states']}, diagonal): final "
                         f"{self.sv(x, f'groups.{g}.final')}, "
                         f"band [{self.sv(x, f'groups.{g}.band95.0', spec='.2f')}, "
                         f"{self.sv(x, f'groups.{g}.band95.1', spec='.2f')}], inside "
                         f"{self.sv(x, f'groups.{g}.fraction_in_band', '%', '.0f')} %")
        self.doc.ul(items)

    # ------------------------------------------------------------------ Part 1 (a)
    def group_sentences(self, x: Experiment) -> list[str]:
        """Per group: does the mean oscillate about zero, does ±3σ contain the samples (Part 1 a)."""
        s = x.summary
        m = x.an.moments
        N = x.n
        j0 = x.an.post.first_record
        out = []
        thr = s["rule"]["inside_3sigma_min"]
        fixed = x.attrs.get("truth_mode") == "fixed"
        for g, sl in LAYOUT.slices:
            names = STATE_NAMES[sl]
            unit = LAYOUT.group(g).display_unit
            mean = m["error_post_mean"][j0:, sl]
            band = 3.0 * m["sigma_post_mean"][j0:, sl] / math.sqrt(N)
            frac = np.mean(np.abs(mean) <= band, axis=0)
            signs = np.sign(mean)
            changes = [int(np.count_nonzero(np.diff(signs[:, j][signs[:, j] != 0]) != 0)) for j in range(len(names))]
            outcome = []
            for j, n in enumerate(names):
                fr = self.V.put(f"{x.stem}:derived:mean_in_band_fraction.{n}", float(frac[j]), "%", ".0f")
                ch = self.V.put(f"{x.stem}:derived:mean_sign_changes.{n}", changes[j])
                final_ok = bool(x.state(n)["mean_within_3sigma_sqrtN"])
                if final_ok and frac[j] >= OSC_BAND_FRACTION and changes[j] >= OSC_MIN_CROSSINGS:
                    word = "**oscillates about 0**"
                elif final_ok and frac[j] >= OSC_BAND_FRACTION:
                    word = "**offset inside ±3σ/√N** (does not cross zero often)"
                else:
                    word = "**offset outside ±3σ/√N**"
                outcome.append(f"{PRETTY[n]} {word} (in the band {fr} % of the records, {ch} sign changes)")
            inside = [x.state(n)["inside_3sigma_fraction"] for n in names]
            contained = all(v is not None and v >= thr for v in inside)
            verdicts = [x.state(n)["verdict"] for n in names]
            text = (f"**{LAYOUT.group(g).title.capitalize()}.** Mean error at the end "
                    + ", ".join(self.sv(x, f"states.{n}.final_mean_error", unit, "+.3g") for n in names)
                    + f" {unit}; within ±3σ/√N at the end: "
                    + ", ".join(self.sv(x, f"states.{n}.mean_within_3sigma_sqrtN") for n in names)
                    + ". Over the run: " + "; ".join(outcome) + ". ±3σ contains "
                    + ", ".join(self.sv(x, f"states.{n}.inside_3sigma_fraction", "%", ".2f") + " %" for n in names)
                    + f" of the samples (expected {self.sv(x, 'rule.inside_3sigma_expected', '%', '.2f')} %, "
                      f"flagged below {self.sv(x, 'rule.inside_3sigma_min', '%', '.1f')} %) → "
                      f"**{'yes' if contained else 'no'}**. Verdicts: {', '.join(verdicts)}.")
            if g == "misalignment" and s.get("psi_steady_state_rad") is not None and fixed:
                text += (" The velocity-only theory puts the mean error of the unobservable combinations at −Ψ_ss = "
                         + ", ".join(self.V.put(f"{x.stem}:derived:minus_psi_ss.{NED[j]}",
                                                -s["psi_steady_state_rad"][j], unit, "+.3g") for j in range(3))
                         + f" {unit} ([Part 1 (b)](#part1b)): where the mean sits there instead of at zero it is the "
                           "offset of the unobserved part, common to every run, not a filter bias.")
            elif g in ("accel_bias", "gyro_drift") and fixed:
                text += (" With the same bias and drift in every run, the unestimated (unobservable) part of the "
                         "truth is an offset common to all runs; see [Part 1 (b)](#part1b).")
            out.append(text)
        return out

    def part1a(self) -> None:
        d = self.doc
        d.h(2, "Part 1 (a) — LKF Monte Carlo: mean errors and ±3σ (`lkf-mc`)", "part1a")
        if self.unavailable("lkf-mc"):
            return
        x = self.e("lkf-mc")
        d.p(f"{self.sv(x, 'runs_used')} independent realisations (run r draws only from "
            f"`SeedSequence({x.attrs.get('seed')}).spawn(N)[r]`), {fmt(x.t[-1], 's', 'g')} s each. In each "
            f"figure: the mean posterior error over the runs (black), ±3σ propagated (prior, orange) and updated "
            f"(posterior, blue), the ±3σ/√N band of the mean (green) and {min(RUNS_SHOWN, x.n)} individual runs "
            "(grey).")
        for g in LAYOUT.groups:
            self.fig(x, g.name, f"lkf-mc: {g.title} — mean error over the runs, ±3σ prior/posterior, "
                                "±3σ/√N, individual runs")
        self.fig(x, "consistency", f"lkf-mc: ANEES over time with 95 % χ² bands ({N_STATES} states and per group)")
        d.h(3, "Consistency statistics")
        self.summary_table(x, "lkf-mc-summary")
        self.anees_list(x)
        d.h(3, "Does the mean oscillate about zero, does ±3σ contain the samples?")
        d.p(f"Rule used for the sentences, per state: the mean **oscillates about 0** when |mean| ≤ 3σ/√N at the "
            f"last record (the summary's μ≈0 column), in at least {100 * OSC_BAND_FRACTION:.0f} % of the records, "
            f"and it changes sign at least {OSC_MIN_CROSSINGS} times; an **offset inside ±3σ/√N** meets the first "
            "two but not the third; otherwise it is an **offset outside ±3σ/√N**. \"±3σ contains the samples\" = "
            "every state's containment is above the summary's threshold.")
        d.ul(self.group_sentences(x))

    # ------------------------------------------------------------------ Part 1 (b)
    def null_limit(self, x: Experiment, case_index: int) -> tuple[np.ndarray, np.ndarray] | None:
        """What the filter converges to when every observable combination is known exactly (t → ∞, no
        process noise), from the null basis N of ``observability.json`` case ``case_index`` and the file's P(0):

        * σ floor: √diag(N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ) — the prior covariance left on the null space;
        * mean error e∞ = Π e0 with Π = N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ P0⁻¹ (the P0⁻¹-orthogonal projection on the null
          space) and e0 = −x̄(0) the mean initial error (x̂(0) = 0): the part of the initial error the
          measurements cannot remove.

        None when the observability analysis is missing or was made for another attitude.
        """
        if self.obs is None:
            return None
        case = self.obs["cases"][case_index]
        basis = case["unobservable_basis"]
        e0 = -np.asarray(x.an.moments["truth_mean"][0], float)
        if not basis:
            return np.zeros(N_STATES), np.zeros(N_STATES)
        att = case["attitudes_deg"][0]
        cfg = _yaml(x.attrs.get("config_yaml", ""))
        a = cfg.get("attitude", {}) if isinstance(cfg, dict) else {}
        if any(abs(float(a.get(k + "_deg", math.nan)) - float(att[k])) > 1e-9 for k in ("roll", "pitch", "yaw")):
            return None
        Nb = np.array([[u["vector_si"][n] for n in STATE_NAMES] for u in basis]).T
        P0 = np.asarray(x.site["P0"])
        try:
            Pi = np.linalg.solve(P0, Nb)                  # P0⁻¹ N
            M = Nb.T @ Pi
            Pinf = Nb @ np.linalg.solve(M, Nb.T)
            e_inf = Nb @ np.linalg.solve(M, Pi.T @ e0)
        except np.linalg.LinAlgError:
            return None
        floor = np.sqrt(np.clip(np.diag(Pinf), 0.0, None))
        sig0 = np.sqrt(np.clip(np.diag(P0), 0.0, None))
        tiny = floor <= 1e-9 * np.where(sig0 > 0, sig0, 1.0)     # not on the null space: exactly 0 in theory
        return np.where(tiny, 0.0, floor), np.where(tiny, 0.0, e_inf)

    def null_floor(self, x: Experiment, case_index: int) -> np.ndarray | None:
        lim = self.null_limit(x, case_index)
        return None if lim is None else lim[0]

    def null_error(self, x: Experiment, case_index: int) -> np.ndarray | None:
        lim = self.null_limit(x, case_index)
        return None if lim is None else lim[1]

    def einf(self, x: Experiment, ci: int, n: str, unit: str) -> str:
        e = self.null_error(x, ci)
        return self.V.put(f"{x.stem}:derived:e_inf.{n}", None if e is None else float(e[LAYOUT.index(n)]), unit,
                          "+.3g")

    def obs_case_text(self, ci: int) -> list[str]:
        c = self.obs["cases"][ci]
        items = []
        for j, u in enumerate(c["unobservable_basis"]):
            rel = f" ⇒ **{u['relation']}**" if u["relation"] else ""
            items.append(f"u{j + 1}: {u['words']}{rel}")
        return items

    def part1b(self) -> None:
        d = self.doc
        d.h(2, "Part 1 (b) — drift and bias: what is estimated, what is not, and why", "part1b")
        x = self.e("lkf-mc")
        if self.obs is not None:
            c = self.obs["cases"][0]
            d.p(f"**Why.** The observability analysis (`{OBSERVABILITY_FILE}`, [section](#observability)) of the "
                f"velocity-only pair (F, H) gives rank {self.ov('cases.0.rank')} of {N_STATES}: "
                f"{N_STATES - c['rank']} combinations of misalignment, bias and drift leave no trace in the velocity "
                "of a vehicle at rest:")
            d.ul(self.obs_case_text(0))
            d.p("At rest the only excitation is gravity and Earth rate: a horizontal accelerometer bias is "
                "indistinguishable from the tilt that projects gravity onto the same axis, and an east gyro drift "
                "from the heading error that projects the horizontal Earth rate Ω cos λ onto east. Only the "
                "accelerometer bias along the vertical and the gyro drift along the directions the null vectors "
                "leave free can be estimated.")
        else:
            d.note(f"**Not available:** `{OBSERVABILITY_FILE}` is {self.obs_problem}; the unobservable "
                   "combinations are not quoted.")
        if self.unavailable("lkf-mc"):
            return
        C = x.C_ned_from_body
        # observable NED directions of bias and drift
        if self.obs is not None:
            basis = self.obs["cases"][0]["unobservable_basis"]
            lines = []
            for label, key, scale, unit in (("accelerometer bias", "bias_ned_mps2", 1.0, "m/s²"),
                                            ("gyro drift", "drift_ned_rps", 1.0, "rad/s")):
                B = np.array([u[key] for u in basis]).reshape(-1, 3) * scale
                dirs = _complement(B)
                words = [self.direction_words(v, x) for v in dirs]
                lines.append(f"{label}: observable direction(s) in NED: "
                             + ("; ".join(words) if words else "none") + f" (orthogonal complement of the null "
                             f"vectors' {key.split('_')[0]} parts, {unit})")
            d.ul(lines)
        tp = time_points(x.t)
        k_end = x.t.size - 1
        truth_body = np.concatenate([x.site["accel_bias_body_mps2"], x.site["gyro_drift_body_rps"]])
        truth_ned = np.concatenate([C @ truth_body[:3], C @ truth_body[3:]])
        d.h(3, "Bias and drift resolved in NED (mean over runs)")
        d.p("The filter estimates body-axis bias and drift; with the attitude of `base.yaml` (yaw "
            f"{_yaml(x.attrs.get('config_yaml', '')).get('attitude', {}).get('yaw_deg', '?')}°) every body axis "
            "mixes north, east and down, so the table resolves truth and error in NED with "
            "C_ned←body = (site/C_body_from_ned)ᵀ (the error starts at −truth: x̂(0) = 0). \"|error| reduced by\" "
            "= 1 − |mean error at the end| / |truth|. An unobservable component can still see its error reduced: "
            "what the filter cannot change is the error's projection on the null vectors, and a null vector that "
            "mixes several states (u2 above) leaves part of each of them observable — the table of the limits "
            "below gives the error each state keeps.")
        rows = []
        for j in range(6):
            grp = ACCEL_BIAS if j < 3 else GYRO_DRIFT
            lab = f"{grp.symbol}_{NED[j % 3]}"
            unit = grp.display_unit
            cells = [lab, self.V.put(f"lkf-mc:derived:truth_ned.{lab}", truth_ned[j], unit, "+.3g")]
            for k, _tl in tp:
                mean, sd = x.ned_err[k]
                cells.append(self.V.put(f"lkf-mc:runs:error_post_ned[{k}].{lab}.mean", mean[j], unit, "+.3g")
                             + " ± " + self.V.put(f"lkf-mc:runs:error_post_ned[{k}].{lab}.std", sd[j], unit))
            mean_end = x.ned_err[k_end][0][j]
            frac = 1.0 - abs(mean_end) / abs(truth_ned[j]) if truth_ned[j] != 0 else None
            cells.append(self.V.put(f"lkf-mc:derived:error_reduced_fraction.{lab}", frac, "%", ".0f") + " %")
            cells.append(unit)
            rows.append(cells)
        d.table(["NED", "truth"] + [f"error at {tl} (mean ± std)" for _, tl in tp] + ["|error| reduced by", "unit"],
                rows, name="lkf-mc-ned")
        # body states at fixed times
        d.h(3, "Body-axis estimates over time")
        rows = []
        for i in range(SENSOR.start, SENSOR.stop):
            n = STATE_NAMES[i]
            unit = LAYOUT.group_of(i).display_unit
            cells = [PRETTY[n], self.V.put(f"lkf-mc:site:truth.{n}", truth_body[i - SENSOR.start], unit, "+.3g")]
            for k, _ in tp:
                cells.append(self.mv(x, "error_post_mean", k, n, unit, "+.3g") + " / "
                             + self.mv(x, "sigma_post_mean", k, n, unit))
            rows.append(cells + [self.einf(x, 0, n, unit), unit])
        d.table(["state", "truth"] + [f"mean error / σ at {tl}" for _, tl in tp] + ["e∞ (limit)", "unit"], rows,
                name="lkf-mc-body", caption="e∞: the mean error the filter converges to when everything observable "
                                            "is known (defined with the limits below).")
        # steady state
        d.h(3, "Steady-state limits vs what was obtained")
        s = x.summary
        d.p("TRIAD leaves, and the stationary INS then holds, the misalignment at which the horizontal bias is "
            "balanced by tilted gravity and the east drift by the Earth-rate coupling: Ψ_ss,N = ∇_E/g, "
            "Ψ_ss,E = −∇_N/g, Ψ_ss,D = ε_E/(Ω cos λ) − tan λ·∇_E/g (∇, ε resolved in NED; "
            "`psi_steady_state_rad` of the summary). Along the unobservable combinations the estimate stays at "
            "its prior mean 0, so the mean estimation error tends to −Ψ_ss.")
        if s.get("psi_steady_state_rad") is not None:
            rows = []
            tm = x.an.moments["truth_mean"]
            for j in range(3):
                n = STATE_NAMES[PSI.start + j]
                est_end = tm[k_end, PSI.start + j] + x.an.moments["error_post_mean"][k_end, PSI.start + j]
                rows.append([PRETTY[n], self.sv(x, f"psi_steady_state_rad.{j}", "arcmin", "+.3g"),
                             self.mv(x, "truth_mean", 0, n, "arcmin", "+.3g"),
                             self.mv(x, "truth_mean", k_end, n, "arcmin", "+.3g"),
                             self.V.put(f"lkf-mc:derived:estimate_mean_end.{n}", est_end, "arcmin", "+.3g"),
                             self.sv(x, f"states.{n}.final_mean_error", "arcmin", "+.3g"),
                             self.V.put(f"lkf-mc:derived:minus_psi_ss.{NED[j]}", -s["psi_steady_state_rad"][j],
                                        "arcmin", "+.3g"), self.einf(x, 0, n, "arcmin")])
            d.table(["", "Ψ_ss (theory)", "true Ψ after TRIAD (t = 0)", "true Ψ (end)", "mean estimate ψ̂ (end)",
                     "mean error (end)", "−Ψ_ss", "e∞ (limit)"], rows,
                    caption="arcmin; means over the runs. e∞: see the limits below.", name="lkf-mc-psi-ss")
            g = float(x.site["gravity_mps2"])
            lat = float(x.site["latitude_rad"])
            om = float(np.linalg.norm(x.site["earth_rate_ned_rps"]))
            d.p(f"Inputs (from `site/`): g = {self.V.put('lkf-mc:site:gravity_mps2', g, '1', '.6g')} m/s², "
                f"λ = {self.V.put('lkf-mc:site:latitude_rad', lat, 'deg', '.4g')}°, Ω cos λ = "
                f"{self.V.put('lkf-mc:derived:omega_cos_lat', om * math.cos(lat), 'deg/h', '.4g')} °/h, "
                f"∇_NED = {', '.join(fmt(v, 'mg', '+.3g') for v in truth_ned[:3])} mg, "
                f"ε_NED = {', '.join(fmt(v, 'deg/h', '+.3g') for v in truth_ned[3:])} °/h.")
        # σ floors
        floor = self.null_floor(x, 0)
        if floor is not None:
            d.p("**The limits.** With P(0) and no process noise, once every observable combination is known "
                "exactly the covariance left is the prior's on the unobservable subspace, N (Nᵀ P(0)⁻¹ N)⁻¹ Nᵀ "
                "(N = the null basis above): the **floor σ∞** of each state. In the tilt/heading terms of the "
                "assignment it is the σ of ∇_E/g and ε_E/(Ω cos λ) that P(0) implies, combined with P(0) of ψ "
                "itself. The mean error converges to **e∞ = N (Nᵀ P(0)⁻¹ N)⁻¹ Nᵀ P(0)⁻¹ e(0)**, the projection of "
                "the mean initial error e(0) = −x̄(0) on the null space: the part of the TRIAD offset and of the "
                "sensor errors that the velocity cannot remove (for the tilts it is close to −Ψ_ss when P(0) of ψ "
                "is large against the tilt that P(0) of the bias implies).")
            rows = []
            for i in range(PSI.start, N_STATES):
                n = STATE_NAMES[i]
                unit = LAYOUT.group_of(i).display_unit
                rows.append([PRETTY[n], self.V.put(f"lkf-mc:site:P0_sigma.{n}", math.sqrt(x.site['P0'][i, i]), unit),
                             self.V.put(f"lkf-mc:derived:sigma_floor.{n}", floor[i], unit),
                             self.ov(f"cases.0.states.{i}.sigmaT", unit),
                             self.sv(x, f"states.{n}.final_sigma_post_mean", unit),
                             self.sv(x, f"states.{n}.final_std_across_runs", unit),
                             self.einf(x, 0, n, unit),
                             self.sv(x, f"states.{n}.final_mean_error", unit, "+.3g"), unit])
            d.table(["state", "σ(0)", "floor σ∞", "Riccati σ(T) (true attitude)", "filter σ (end)",
                     "MC std (end)", "e∞ (limit)", "mean error (end)", "unit"], rows, name="lkf-mc-floor",
                    caption=f"Riccati σ(T): `{OBSERVABILITY_FILE}`, T = "
                            f"{self.ov('cases.0.horizon_s', 's', 'g')} s, linearised at the true attitude. "
                            "Filter σ: the Monte Carlo LKF, linearised about the INS attitude of each run.")

    def direction_words(self, v: np.ndarray, x: Experiment) -> str:
        v = v / np.linalg.norm(v)
        k = int(np.argmax(np.abs(v)))
        if v[k] < 0:
            v = -v
        text = "(" + ", ".join(fmt(c, "1", "+.3f") for c in v) + ")"
        om = np.asarray(x.site["earth_rate_ned_rps"], float)
        om = om / np.linalg.norm(om)
        if abs(abs(v @ om) - 1.0) < 1e-6:
            text += " = along Earth's rotation axis Ω"
        elif abs(v[k] - 1.0) < 1e-6:
            text += f" = {('north', 'east', 'down')[k]}"
        return text

    # ------------------------------------------------------------------ P(0)
    def p0_effect(self) -> None:
        d = self.doc
        d.h(2, "Effect of P(0) (`lkf-mc`, `lkf-p0-small`, `lkf-p0-large`, `lkf-p0-triad`)", "p0")
        self.unavailable(*P0_EXPERIMENTS)
        xs = [self.e(s) for s in P0_EXPERIMENTS if self.e(s) is not None]
        if not xs:
            return
        rows = []
        for x in xs:
            P0 = np.asarray(x.site["P0"])
            sig = np.sqrt(np.diag(P0))
            corr = np.abs(P0 / np.outer(sig, sig) - np.eye(N_STATES)).max() if np.all(sig > 0) else 0.0
            rows.append([f"`{x.stem}`", str(x.attrs.get("p0_mode")), *(
                self.V.put(f"{x.stem}:site:P0_sigma.{n}", sig[LAYOUT.index(n)], LAYOUT.group_of(n).display_unit)
                for n in ("psi_N", "psi_D", "bias_x", "drift_x")),
                         self.V.put(f"{x.stem}:derived:P0_max_abs_correlation", corr, "1", ".2f"),
                         self.sv(x, "runs_used"), self.sv(x, "anees.final"),
                         self.sv(x, "anees.fraction_in_band", "%", ".0f") + " %",
                         ", ".join(f"{v}: {sum(r['verdict'] == v for r in x.summary['states'])}"
                                   for v in ("consistent", "pessimistic", "optimistic"))])
        d.table(["experiment", "P(0)", "σ ψ_N(0) [′]", "σ ψ_D(0) [′]", "σ ∇_x(0) [mg]", "σ ε_x(0) [°/h]",
                 "max |corr| in P(0)", "runs", "ANEES end", "ANEES in band", f"verdicts ({N_STATES} states)"], rows,
                align="llrrrrrrrrl", name="p0-overview")
        # per state, fixed times
        tp_all = {x.stem: time_points(x.t) for x in xs}
        tp = tp_all[xs[0].stem]
        rows = []
        for i in range(PSI.start, N_STATES):
            n = STATE_NAMES[i]
            unit = LAYOUT.group_of(i).display_unit
            for x in xs:
                floor = self.null_floor(x, 0)
                cells = [PRETTY[n], f"`{x.stem}`"]
                for k, _ in tp_all[x.stem]:
                    cells.append(self.mv(x, "sigma_post_mean", k, n, unit) + " / "
                                 + self.mv(x, "error_post_mean", k, n, unit, absolute=True))
                cells += [self.V.put(f"{x.stem}:derived:sigma_floor.{n}", None if floor is None else floor[i], unit),
                          self.einf(x, 0, n, unit), self.sv(x, f"states.{n}.final_mean_error", unit, "+.3g"),
                          self.sv(x, f"states.{n}.rms_ratio", "1", ".2f"), self.sv(x, f"states.{n}.verdict"),
                          unit]
                rows.append(cells)
        d.table(["state", "experiment"] + [f"σ / |mean error| at {tl}" for _, tl in tp]
                + ["floor σ∞", "e∞ (limit)", "mean error (end)", "RMS/σ (end)", "verdict", "unit"], rows,
                align="ll" + "r" * (len(tp) + 4) + "ll",
                name="p0-states",
                caption="σ: mean filter σ (posterior); |mean error|: |mean over runs of the posterior error|; "
                        "floor σ∞ and e∞: the limits of [Part 1 (b)](#part1b) with each file's P(0).")
        path = self.fig_dir / "p0_effect.png"
        _figure_p0(xs, path, self.dpi)
        self.extra_figures.append(path)
        d.figure(path, path.relative_to(self.dir).as_posix(),
                 "Effect of P(0): mean filter σ (solid) and |mean error| (dashed) of misalignment, bias and drift "
                 "for the four P(0) choices (log scale)")
        # sentences
        base = self.e("lkf-mc")
        items = []
        for x in xs:
            if x is base:
                continue
            opt = [PRETTY[r["state"]] for r in x.summary["states"] if r["verdict"] == "optimistic"]
            err = self.V.put(f"{x.stem}:derived:abs_final_mean_error.psi_D",
                             abs(x.state("psi_D")["final_mean_error"]), "arcmin")
            items.append(f"`{x.stem}`: {len(opt)} optimistic state(s)" + (f" ({', '.join(opt)})" if opt else "")
                         + f"; ψ_D σ at the end {self.sv(x, 'states.psi_D.final_sigma_post_mean', 'arcmin')}′ vs "
                           f"|mean error| {err}′.")
        d.ul(items)
        d.p("Reading the table: the observable combinations (velocity, vertical bias, the observable drift) "
            "converge to the same σ whatever P(0); along the unobservable combinations σ stays at the floor that "
            "P(0) sets and the error stays at the TRIAD offset, so a too-confident P(0) (`lkf-p0-small`) turns "
            "the common offset into an optimistic verdict and a cautious P(0) (`lkf-p0-large`) into a "
            "pessimistic one. Where the filter σ of a file is **below** its floor σ∞ the filter has gained "
            "information along a direction the measurements do not observe: the Riccati recursion of the "
            "observability analysis, linearised at the true attitude, never does; the Monte Carlo LKF is "
            "linearised about each run's INS attitude (and `p0: triad` builds P(0)'s correlations at the true "
            "attitude), and the small difference between the two lets the filter believe it sees a little of the "
            "unobservable combination ([checks](#checks)).")
        below = []
        for x in xs:
            floor = self.null_floor(x, 0)
            if floor is None:
                continue
            sig = np.array([r["final_sigma_post_mean"] or math.nan for r in x.summary["states"]])
            bad = [i for i in range(PSI.start, N_STATES) if floor[i] > 0 and sig[i] < 0.98 * floor[i]]
            for i in bad:
                n = STATE_NAMES[i]
                u = LAYOUT.group_of(i).display_unit
                below.append(f"`{x.stem}` {PRETTY[n]}: filter σ {self.sv(x, f'states.{n}.final_sigma_post_mean', u)}"
                             f" < floor {self.V.put(f'{x.stem}:derived:sigma_floor.{n}', floor[i], u)} {u}")
        if below:
            d.note("**Filter σ below the unobservable floor (more than 2 %):** " + "; ".join(below) + ".")

    # ------------------------------------------------------------------ Part 1 (c)
    def part1c(self) -> None:
        d = self.doc
        d.h(2, "Part 1 (c) — ψ_D with and without the magnetometer (`lkf-mc`, `lkf-mag`)", "part1c")
        self.unavailable("lkf-mc", "lkf-mag")
        xm = self.e("lkf-mag")
        xv = self.e("lkf-mc")
        if xm is not None and "mag_field_ned_nT" in xm.site:
            m = np.asarray(xm.site["mag_field_ned_nT"], float)
            H = math.hypot(m[0], m[1])
            F = float(np.linalg.norm(m))
            inc = math.atan2(m[2], H)
            dec = math.atan2(m[1], m[0])
            sig = float(xm.site.get("mag_sigma_nT", math.nan))
            d.p(f"Field at the site (`site/mag_field_ned_nT`, {xm.site.get('attr:mag_model', '?')} epoch "
                f"{xm.site.get('attr:mag_epoch', '?')}): N, E, D = "
                + ", ".join(self.V.put(f"lkf-mag:site:mag_field_ned_nT.{NED[j]}", m[j], "nT", ".0f") for j in range(3))
                + f" nT; horizontal intensity H = {self.V.put('lkf-mag:derived:mag_H_nT', H, 'nT', '.0f')} nT, "
                  f"total F = {self.V.put('lkf-mag:derived:mag_F_nT', F, 'nT', '.0f')} nT, **inclination "
                  f"I = {self.V.put('lkf-mag:derived:inclination', inc, '°', '+.1f')}°**, declination "
                  f"{self.V.put('lkf-mag:derived:declination', dec, '°', '+.1f')}°. Noise per axis σ = "
                  f"{self.V.put('lkf-mag:site:mag_sigma_nT', sig, 'nT', '.3g')} nT = σ_ψ·H, i.e. σ_ψ = "
                  f"{self.V.put('lkf-mag:derived:mag_heading_sigma', sig / H, '°', '.3g')}° in the horizontal "
                  "plane.")
        if xm is not None and xv is not None:
            pairs = [("velocity only", xv), ("velocity + magnetometer", xm)]
            xe, xem = self.e("ekf"), self.e("ekf-mag")
            if xe is not None and xem is not None:
                pairs += [("EKF, velocity only", xe), ("EKF, velocity + magnetometer", xem)]
            tp = time_points(xm.t)
            rows = []
            for label, x in pairs:
                tpx = time_points(x.t)
                cells = [label, f"`{x.stem}`"]
                for k, _ in tpx:
                    cells.append(self.mv(x, "sigma_post_mean", k, "psi_D", "arcmin") + " / "
                                 + self.mv(x, "error_post_std", k, "psi_D", "arcmin") + " / "
                                 + self.mv(x, "error_post_mean", k, "psi_D", "arcmin", "+.3g"))
                rows.append(cells)
            ratio = []
            for k, _tl in tp:
                kv = int(np.argmin(np.abs(xv.t - xm.t[k])))
                a = xv.an.moments["sigma_post_mean"][kv, PSI_D]
                b = xm.an.moments["sigma_post_mean"][k, PSI_D]
                ratio.append(self.V.put(f"derived:psi_D_sigma_ratio_lkf[{k}]", a / b, "1", ".2f"))
            rows.append(["σ without / σ with (LKF)", ""] + ratio)
            d.table(["ψ_D", "experiment"] + [f"σ / MC std / mean error at {tl}" for _, tl in tp], rows,
                    align="ll" + "r" * len(tp), name="psi-d-mag",
                    caption="arcmin. σ: mean filter σ (posterior); MC std: spread of the error across runs; "
                            "mean error: mean over runs.")
            path = self.fig_dir / "psi_d_magnetometer.png"
            _figure_psi_d([x for _, x in pairs], path, self.dpi)
            self.extra_figures.append(path)
            d.figure(path, path.relative_to(self.dir).as_posix(),
                     "ψ_D with and without the magnetometer: mean filter σ (solid), MC spread (dashed) and mean "
                     "error (dotted), arcmin")
            self.fig(xm, "misalignment", "lkf-mag: misalignment with the magnetometer")
        if self.obs is not None and len(self.obs["cases"]) > 1:
            c1 = self.obs["cases"][1]
            d.p(f"**What limits it.** The magnetometer residual is −ψ × m_NED: a rotation about the field direction "
                f"itself leaves the measured field unchanged. Together with the velocity the rank rises from "
                f"{self.ov('cases.0.rank')} to {self.ov('cases.1.rank')} of {N_STATES}; what stays unobservable is:")
            d.ul(self.obs_case_text(1))
            basis = c1["unobservable_basis"]
            if basis and basis[0].get("axis_ned") is not None:
                ax = np.asarray(basis[0]["axis_ned"], float)
                d.p(f"The axis of that rotation has a down component "
                    f"{self.ov('cases.1.unobservable_basis.0.axis_ned.2', '1', '+.3f')} (= sin I for a rotation "
                    "about m): ψ_D is tied to the tilt/bias and heading/drift ambiguity of the velocity-only "
                    "filter in that proportion, so the magnetometer cannot separate the part of ψ_D that comes "
                    "with a rotation about m from the tilts it pairs with. With a horizontal field (I = 0) the "
                    "axis would be horizontal and ψ_D observable; with a vertical field (|I| = 90°) the "
                    "magnetometer would give no heading information at all.")
                del ax
            fl_v = self.null_floor(xv, 0) if xv is not None else None
            fl_m = self.null_floor(xm, 1) if xm is not None else None
            rows = []
            for label, ci, fl, x in (("velocity only", 0, fl_v, xv), ("velocity + magnetometer", 1, fl_m, xm)):
                cells = [label, self.ov(f"cases.{ci}.rank"),
                         self.ov(f"cases.{ci}.states.{PSI_D}.sigmaT", "arcmin"),
                         "—" if fl is None else self.V.put(f"{x.stem}:derived:sigma_floor.psi_D", fl[PSI_D],
                                                           "arcmin"),
                         "—" if x is None else self.sv(x, "states.psi_D.final_sigma_post_mean", "arcmin"),
                         "—" if x is None else self.sv(x, "states.psi_D.final_std_across_runs", "arcmin"),
                         "—" if x is None else self.einf(x, ci, "psi_D", "arcmin"),
                         "—" if x is None else self.sv(x, "states.psi_D.final_mean_error", "arcmin", "+.3g")]
                rows.append(cells)
            if self.obs.get("multi_position"):
                mp = self.obs["multi_position"]
                rows.append([mp["label"], self.ov("multi_position.rank"),
                             self.ov(f"multi_position.states.{PSI_D}.sigmaT", "arcmin"), "0", "", "", "0", ""])
            d.table(["ψ_D", "rank", f"Riccati σ(T = {self.ov('cases.0.horizon_s', 's', 'g')} s)", "floor σ∞",
                     "filter σ (end)", "MC std (end)", "e∞ (limit)", "mean error (end)"], rows, name="psi-d-limits",
                    caption="arcmin. Riccati σ from the observability analysis (true attitude); the floor σ∞ as "
                            "in Part 1 (b) with the magnetometer's one-dimensional null space.")

    # ------------------------------------------------------------------ Part 2
    def part2(self) -> None:
        d = self.doc
        d.h(2, "Part 2 — EKF with reset vs LKF (`ekf`, `lkf-mc`)", "part2")
        if self.unavailable("ekf", "lkf-mc"):
            if self.e("ekf") is None:
                return
        xe = self.e("ekf")
        xl = self.e("lkf-mc")
        for g in LAYOUT.groups:
            self.fig(xe, g.name, f"ekf: {g.title} after reset")
        self.fig(xe, "consistency", "ekf: ANEES with 95 % χ² bands")
        if xl is not None:
            rows = []
            for i, n in enumerate(STATE_NAMES):
                u = LAYOUT.group_of(i).display_unit
                rows.append([PRETTY[n]] + [c for x in (xl, xe) for c in (
                    self.sv(x, f"states.{n}.final_mean_error", u, "+.3g"),
                    self.sv(x, f"states.{n}.final_std_across_runs", u),
                    self.sv(x, f"states.{n}.final_sigma_post_mean", u),
                    self.sv(x, f"states.{n}.rms_ratio", "1", ".2f"),
                    self.sv(x, f"states.{n}.verdict"))] + [self.einf(xe, 0, n, u), u])
            d.table(["state", "LKF mean", "LKF std", "LKF σ", "LKF RMS/σ", "LKF verdict", "EKF mean", "EKF std",
                     "EKF σ", "EKF RMS/σ", "EKF verdict", "e∞ (limit)", "unit"], rows, align="lrrrrlrrrrlrl",
                    name="ekf-vs-lkf",
                    caption="At the last record; columns as in the `align summary` table; e∞ as in "
                            "[Part 1 (b)](#part1b) (the same for both filters: the reset does not change what is "
                            "observable).")
            d.ul([f"{name}: ANEES ({N_STATES} states) final {self.sv(x, 'anees.final')} (band "
                  f"[{self.sv(x, 'anees.band95.0', spec='.2f')}, {self.sv(x, 'anees.band95.1', spec='.2f')}]), "
                  f"inside the band in {self.sv(x, 'anees.fraction_in_band', '%', '.0f')} % of the records"
                  for name, x in (("LKF", xl), ("EKF", xe))])
            path = self.fig_dir / "ekf_vs_lkf.png"
            _figure_ekf_lkf(xl, xe, path, self.dpi)
            self.extra_figures.append(path)
            d.figure(path, path.relative_to(self.dir).as_posix(),
                     "EKF vs LKF: mean filter σ (solid) and RMS error over the runs (dashed) per state")
        d.h(3, "What the reset does to each group")
        k_end = xe.t.size - 1
        items = []
        vel = "velocity: the ZUPT sets the INS velocity to zero after every update, so the stored velocity " \
              "error is −V_INS of the last step: mean V_INS at the end " + \
              ", ".join(self.mv(xe, "truth_mean", k_end, n, "m/s", "+.3g") for n in STATE_NAMES[V]) + " m/s"
        if xl is not None:
            vel += (" (EKF) against " + ", ".join(self.mv(xl, "truth_mean", xl.t.size - 1, n, "m/s", "+.3g")
                                                  for n in STATE_NAMES[V])
                    + " m/s for the open-loop INS of the LKF (N, E, D; the LKF's INS velocity grows with ∇_D·t).")
        items.append(vel)
        att = ("attitude: the INS attitude is corrected with ψ̂ every step, so the remaining true misalignment "
               "Ψ^r (EKF truth) at the end is " + ", ".join(self.mv(xe, "truth_mean", k_end, f"psi_{c}", "arcmin",
                                                                    "+.3g") for c in NED) + "′")
        if xl is not None:
            att += (" against the LKF's uncorrected Ψ " + ", ".join(
                self.mv(xl, "truth_mean", xl.t.size - 1, f"psi_{c}", "arcmin", "+.3g") for c in NED)
                + "′ (N, E, D). The reset moves the estimate into the INS; it cannot remove the unobservable "
                  "part, which stays in Ψ^r.")
        items.append(att)
        d.ul(items)
        if xe.calibration_mean is not None:
            cal = xe.calibration_mean[-1]
            truth_body = np.concatenate([xe.site["accel_bias_body_mps2"], xe.site["gyro_drift_body_rps"]])
            rows = []
            for j in range(SENSOR.stop - SENSOR.start):
                n = STATE_NAMES[SENSOR.start + j]
                u = LAYOUT.group_of(n).display_unit
                cells = [PRETTY[n], self.V.put(f"ekf:site:truth.{n}", truth_body[j], u, "+.3g"),
                         self.V.put(f"ekf:runs:calibration_mean_end.{n}", cal[j], u, "+.3g") + " ± "
                         + self.V.put(f"ekf:runs:calibration_std_end.{n}", xe.calibration_std_final[j], u),
                         self.mv(xe, "truth_mean", k_end, n, u, "+.3g"),
                         self.sv(xe, f"states.{n}.final_mean_error", u, "+.3g")]
                if xl is not None:
                    kl = xl.t.size - 1
                    est = (xl.an.moments["truth_mean"][kl, SENSOR.start + j]
                           + xl.an.moments["error_post_mean"][kl, SENSOR.start + j])
                    cells += [self.V.put(f"lkf-mc:derived:estimate_mean_end.{n}", est, u, "+.3g"),
                              self.sv(xl, f"states.{n}.final_mean_error", u, "+.3g")]
                rows.append(cells + [u])
            hdr = ["state", "truth", "EKF Σ estimates (`runs/calibration`, mean ± std)", "EKF residual (truth)",
                   "EKF error"]
            if xl is not None:
                hdr += ["LKF estimate (mean)", "LKF error"]
            d.p("Bias and drift: each update's ∇̂, ε̂ is added to the calibration and the next increments are "
                "compensated with the sums; the EKF's bias/drift states then estimate only the residual. The "
                "accumulated calibration at the end against the truth and the LKF's estimate:")
            d.table(hdr + ["unit"], rows, name="ekf-calibration")
        if xl is not None:
            items = []
            for g, sl in LAYOUT.slices:
                r_l = [xl.summary["states"][i]["rms_ratio"] for i in range(sl.start, sl.stop)]
                r_e = [xe.summary["states"][i]["rms_ratio"] for i in range(sl.start, sl.stop)]
                sd_l = [xl.summary["states"][i]["final_std_across_runs"] for i in range(sl.start, sl.stop)]
                sd_e = [xe.summary["states"][i]["final_std_across_runs"] for i in range(sl.start, sl.stop)]
                names = STATE_NAMES[sl]
                ratio = [self.V.put(f"derived:ekf_over_lkf_std.{n}", (a / b) if b else None, "1", ".2f")
                         for n, a, b in zip(names, sd_e, sd_l, strict=True)]
                rl = ", ".join(self.sv(xl, f"states.{n}.rms_ratio", "1", ".2f") for n in names)
                re_ = ", ".join(self.sv(xe, f"states.{n}.rms_ratio", "1", ".2f") for n in names)
                del r_l, r_e
                items.append(f"{LAYOUT.group(g).title}: MC spread EKF/LKF = {', '.join(ratio)}; RMS/σ LKF {rl} → "
                             f"EKF {re_}")
            d.p("Spread across runs and RMS/σ, EKF against LKF, per group:")
            d.ul(items)
        xm, xem = self.e("lkf-mag"), self.e("ekf-mag")
        if xm is not None and xem is not None:
            rows = []
            for i in range(PSI.start, N_STATES):
                n = STATE_NAMES[i]
                u = LAYOUT.group_of(i).display_unit
                rows.append([PRETTY[n]] + [c for x in (xm, xem) for c in (
                    self.sv(x, f"states.{n}.final_mean_error", u, "+.3g"),
                    self.sv(x, f"states.{n}.final_std_across_runs", u),
                    self.sv(x, f"states.{n}.final_sigma_post_mean", u),
                    self.sv(x, f"states.{n}.verdict"))] + [u])
            d.p("With the magnetometer (`lkf-mag` vs `ekf-mag`):")
            d.table(["state", "LKF mean", "LKF std", "LKF σ", "LKF verdict", "EKF mean", "EKF std", "EKF σ",
                     "EKF verdict", "unit"], rows, align="lrrrlrrrll", name="ekf-mag-vs-lkf-mag")
            self.fig(xem, "misalignment", "ekf-mag: misalignment after reset, with the magnetometer")

    # ------------------------------------------------------------------ observability
    def observability(self) -> None:
        d = self.doc
        d.h(2, "Observability analysis (`observability.json`)", "observability")
        if self.obs is None:
            d.note(f"**Not available:** `{OBSERVABILITY_FILE}` is {self.obs_problem} in `{self.dir}` (it is "
                   "written by `align observability … --json`, see the Makefile target `assignment`).")
            return
        o = self.obs
        d.p(f"Scenario `{o.get('scenario')}`; {o.get('pair')}; scaling: {o.get('scaling')}; τ = "
            f"{self.ov('tau_s', 's', 'g')} s. Rank from the largest gap of the scaled singular values below "
            f"{fmt(o['cases'][0]['rel_floor'], '1', '.0e')}·s_max.")
        cases = [(f"cases.{i}", c) for i, c in enumerate(o["cases"])]
        if o.get("multi_position"):
            cases.append(("multi_position", o["multi_position"]))
        for key, c in cases:
            att = "; ".join(f"roll {a['roll']:g}°, pitch {a['pitch']:g}°, yaw {a['yaw']:g}°"
                            for a in c["attitudes_deg"])
            d.h(3, f"{c['label']}: rank {self.ov(key + '.rank')} of {N_STATES}")
            gap = c.get("gap_ratio")
            d.p(f"Attitude(s): {att}. Gap s_r/s_r+1 = "
                + ("none (full rank)" if gap is None else self.ov(key + ".gap_ratio", "1", ".3g"))
                + "; relative singular values: "
                + ", ".join(fmt(v, "1", ".2e") for v in c["singular_values_relative"]) + ".")
            if key == "multi_position" and o.get("multi_position_default"):
                d.p("(observability.positions not given: the scenario attitude and the same attitude +90° in yaw.)")
            if c["unobservable_basis"]:
                d.p("Unobservable combinations:")
                d.ul([f"u{j + 1}: {u['words']}" + (f" ⇒ **{u['relation']}**" if u["relation"] else "")
                      for j, u in enumerate(c["unobservable_basis"])])
            rows = []
            for i, srow in enumerate(c["states"]):
                u = LAYOUT.group_of(i).display_unit
                rows.append([PRETTY[srow["name"]], self.ov(f"{key}.states.{i}.observable"),
                             self.ov(f"{key}.states.{i}.null_weight", "1", ".1g"),
                             self.ov(f"{key}.states.{i}.sigma0", u), self.ov(f"{key}.states.{i}.sigmaT", u),
                             self.ov(f"{key}.states.{i}.ratio", "1", ".3g"),
                             (PRETTY.get(srow["p0_main"], srow["p0_main"]) + " "
                              + self.ov(f"{key}.states.{i}.p0_main_share", "%", ".0f") + " %")
                             if srow["p0_main"] else "", u])
            d.table(["state", "observable", "null weight", "σ(0)", "σ(T)", "σ(T)/σ(0)", "P(0) from", "unit"],
                    rows, align="llrrrrll", name=f"observability-{key}",
                    caption=f"σ(T) after {self.ov(key + '.horizon_s', 's', 'g')} s of the filter's Riccati "
                            "recursion at the true attitude; null weight ‖Ñᵀe_i‖ (0 = individually observable); "
                            "\"P(0) from\": the other state whose P(0) contributes most to σ(T)².")
            if c.get("tom_rank") is not None:
                d.p(f"Stripped observability matrix condition max ‖F̃Ñ‖/‖F̃‖ = "
                    f"{self.ov(key + '.som_condition_null_in_null_F', '1', '.1e')}; total observability matrix "
                    f"rank {self.ov(key + '.tom_rank')}.")

    # ------------------------------------------------------------------ drawn truth
    def drawn(self) -> None:
        d = self.doc
        d.h(2, "Consistent by construction: truth drawn from the prior (`drawn-triad`)", "drawn")
        if self.unavailable("drawn-triad"):
            return
        x = self.e("drawn-triad")
        d.p(f"Bias and drift drawn per run from the filter's own prior (truth mode "
            f"`{x.attrs.get('truth_mode')}`), P(0) from the linearised TRIAD map (`{x.attrs.get('p0_mode')}`) at a "
            "finer sensor grade, with velocity-measurement noise matching R: the filter's hypothesis holds in "
            "every direction, so ANEES should lie in its band in about 95 % of the records and every verdict "
            f"should be consistent. Result: full-covariance ANEES inside its band in "
            f"{self.sv(x, 'anees.fraction_in_band', '%', '.0f')} % of the records (final "
            f"{self.sv(x, 'anees.final')}, band [{self.sv(x, 'anees.band95.0', spec='.2f')}, "
            f"{self.sv(x, 'anees.band95.1', spec='.2f')}]); "
            f"{sum(r['verdict'] == 'consistent' for r in x.summary['states'])} of {N_STATES} states consistent.")
        self.fig(x, "consistency", "drawn-triad: ANEES with 95 % χ² bands")
        self.fig(x, "misalignment", "drawn-triad: misalignment")
        self.summary_table(x, "drawn-triad-summary")
        self.anees_list(x)
        d.ul(self.group_sentences(x))

    # ------------------------------------------------------------------ checks
    def checks(self) -> None:
        """Automatic flags on the numbers above (physically expected or not)."""
        d = self.doc
        d.h(2, "Checks on the numbers", "checks")
        d.p("Flags raised automatically from the numbers above. A flag is not necessarily a defect: the text says "
            "which ones the set-up predicts.")
        items = []
        for stem, _ in EXPERIMENTS:
            x = self.e(stem)
            if x is None or self.obs is None:
                continue
            ci = 1 if x.attrs.get("magnetometer") and len(self.obs["cases"]) > 1 else 0
            floor = self.null_floor(x, ci)
            if floor is None:
                continue
            below = []
            for i in range(PSI.start, N_STATES):
                n = STATE_NAMES[i]
                sig = x.state(n)["final_sigma_post_mean"]
                if sig is not None and floor[i] > 0 and sig < (1.0 - FLOOR_TOLERANCE) * floor[i]:
                    u = LAYOUT.group_of(i).display_unit
                    s_txt = self.sv(x, f"states.{n}.final_sigma_post_mean", u)
                    pct = self.V.put(f"{stem}:derived:sigma_below_floor.{n}", 1.0 - sig / floor[i], "%", ".0f")
                    fl_txt = self.V.put(f"{stem}:derived:sigma_floor.{n}", floor[i], u)
                    below.append(f"{PRETTY[n]} −{pct} % ({s_txt} vs {fl_txt} {u})")
            if below:
                items.append(f"`{stem}`: filter σ at the end below the unobservable floor σ∞ by more than "
                             f"{100 * FLOOR_TOLERANCE:.0f} % in " + ", ".join(below) + ". " + self._floor_reason(x))
        for stem, _ in EXPERIMENTS:
            x = self.e(stem)
            if x is None or self.obs is None or x.attrs.get("truth_mode") != "fixed":
                continue
            ci = 1 if x.attrs.get("magnetometer") and len(self.obs["cases"]) > 1 else 0
            lim = self.null_limit(x, ci)
            if lim is None:
                continue
            floor, e_inf = lim
            off = []
            for i in range(PSI.start, N_STATES):
                n = STATE_NAMES[i]
                r = x.state(n)
                sig, mean, sd = r["final_sigma_post_mean"], r["final_mean_error"], r["final_std_across_runs"]
                if None in (sig, mean, sd) or floor[i] <= 0:
                    continue
                # σ of the part still observable-but-unresolved: the mean may still be that far from e∞
                sig_obs = math.sqrt(max(sig * sig - floor[i] ** 2, 0.0))
                tol = LIMIT_TOLERANCE * abs(e_inf[i]) + 3.0 * sig_obs + 3.0 * sd / math.sqrt(x.n)
                if abs(mean - e_inf[i]) > tol:
                    u = LAYOUT.group_of(i).display_unit
                    off.append(f"{PRETTY[n]} {self.sv(x, f'states.{n}.final_mean_error', u, '+.3g')} vs e∞ "
                               f"{self.einf(x, ci, n, u)} {u}")
            if off:
                items.append(f"`{stem}`: mean error at the end further from its limit e∞ than the filter's "
                             f"unresolved σ allows (3·√(σ² − σ∞²) + 3·std/√N + {100 * LIMIT_TOLERANCE:.0f} %): "
                             f"{'; '.join(off)}. Along the null space the estimate should not move at all; here it "
                             "did — it drifted along an unobservable direction (the same spurious information as "
                             "a σ below the floor).")
        for stem, _ in EXPERIMENTS:
            x = self.e(stem)
            if x is None:
                continue
            opt = [r["state"] for r in x.summary["states"] if r["verdict"] == "optimistic"]
            if opt:
                why = (" — expected: P(0) is ten times smaller than the TRIAD offset it must cover"
                       if stem == "lkf-p0-small" else "")
                items.append(f"`{stem}`: optimistic " + ", ".join(
                    f"{PRETTY[n]} (RMS/σ {self.sv(x, f'states.{n}.rms_ratio', '1', '.2f')})" for n in opt) + why)
        for a, b in (("lkf-mc", "ekf"), ("lkf-mag", "ekf-mag")):
            xa, xb = self.e(a), self.e(b)
            if xa is None or xb is None:
                continue
            big = []
            for n in STATE_NAMES:
                sa, sb = xa.state(n)["final_std_across_runs"], xb.state(n)["final_std_across_runs"]
                if sa and sb and sb > SPREAD_RATIO_FLAG * sa:
                    r = self.V.put(f"derived:spread_ratio_{b}_over_{a}.{n}", sb / sa, "1", ".2g")
                    big.append(f"{PRETTY[n]} ×{r}")
            if big:
                items.append(f"`{b}` vs `{a}`: MC spread of the error more than {SPREAD_RATIO_FLAG:g}× the LKF's in "
                             + ", ".join(big) + ". The two filters see the same data and, for errors this small, "
                             "should give nearly the same estimates. Two mechanisms can make the EKF's errors "
                             "wander from run to run along the unobservable combinations: the reset moves the "
                             "linearisation point every step (σ below the floor, above), and the ZUPT discards the "
                             "part of the measured velocity the filter attributed to other states while P is left "
                             "unchanged (docs/algorithms.md, §5).")
        x = self.e("drawn-triad")
        if x is not None and (x.summary["anees"]["fraction_in_band"] or 0.0) < 0.8:
            items.append(f"`drawn-triad`: ANEES inside its band in only "
                         f"{self.sv(x, 'anees.fraction_in_band', '%', '.0f')} % of the records (expected ≈ 95 %).")
        d.ul(items or ["no flags"])

    @staticmethod
    def _floor_reason(x: Experiment) -> str:
        kind = str(x.attrs.get("filter_kind"))
        text = ("Not expected for an exactly unobservable direction (the Riccati recursion at the true attitude "
                "stays on the floor): the filter's Φ_k is linearised about "
                + ("the run's open-loop INS attitude, whose slow change over the run makes"
                   if kind == "lkf" else "the INS attitude corrected at every reset, whose changes make")
                + " the model look slightly observable along the null direction (a linearisation point that moves "
                  "acts like a change of position), and with R this small "
                  "(σ_v = " + fmt(_yaml(x.attrs.get("config_yaml", "")).get("filter", {}).get("velocity_sigma_mps"),
                                  "m/s") + " m/s) that is enough to shrink P there")
        if x.attrs.get("p0_mode") == "triad":
            text += "; a `p0: triad` P(0) also carries the TRIAD correlations of the true attitude, not of the INS one"
        return text + "."

    # ------------------------------------------------------------------ scenarios
    def scenarios(self) -> None:
        d = self.doc
        d.h(2, "Scenario files", "scenarios")
        src = None
        if self.configs is not None:
            if self.configs.is_dir():
                src = self.configs
                d.p(f"Sources: `{self.configs}` (`--configs`). For each experiment: the source file, the "
                    "validated scenario stored in the results file (`config_yaml`, every default filled in), and "
                    "the keys in which the two differ (overrides given at run time, e.g. by "
                    "`make assignment-quick`).")
            else:
                self.warnings.append(f"{self.configs}: --configs is not a directory; scenario sources left out")
                d.note(f"`{self.configs}` is not a directory; only the stored scenarios are shown.")
        else:
            d.p("No `--configs` directory given: only the scenarios stored in the results files are shown.")
        shown_bases: set[Path] = set()
        rows = []
        for stem, _ in EXPERIMENTS:
            x = self.exps[stem]
            stored = str(x.attrs.get("config_yaml", "")) if x.ok else ""
            diff_text = ""
            if src is not None:
                p = src / f"{stem}.yaml"
                if p.exists():
                    text = p.read_text()
                    d.details(f"{stem}: source {p.name}", text, "yaml")
                    base = _yaml(text).get("base") if isinstance(_yaml(text), dict) else None
                    if isinstance(base, str) and (src / base).exists() and (src / base) not in shown_bases:
                        shown_bases.add(src / base)
                        d.details(f"{base} (base of the experiments)", (src / base).read_text(), "yaml")
                    if x.ok:
                        diff_text = self.diffs.get(stem, "")
                else:
                    diff_text = f"no {p.name} in {src}"
            if x.ok:
                d.details(f"{stem}: scenario stored in {stem}.h5 (config_yaml)", stored, "yaml")
                rows.append([f"`{stem}`", str(x.attrs.get("seed")), diff_text or ("same" if src else "")])
            else:
                rows.append([f"`{stem}`", "", x.problem])
        if src is not None:
            d.table(["experiment", "seed", "stored scenario vs source file"], rows, align="lll", name="scenarios")
        else:
            d.table(["experiment", "seed", ""], rows, align="lll", name="scenarios")

    def _diff(self, path: Path, stored_yaml: str) -> str:
        from .config import ConfigError, load_scenario

        try:
            ref = _yaml(load_scenario(path).to_yaml())
        except ConfigError as err:
            return f"source does not load: {err}"
        got = _yaml(stored_yaml)
        a, b = _flatten(ref), _flatten(got)
        diffs = [f"`{k}` = {b.get(k)!r} (file: {a.get(k)!r})" for k in sorted(set(a) | set(b))
                 if a.get(k) != b.get(k) and k not in ("format_version",)]
        return "; ".join(diffs) if diffs else "same"

    # ------------------------------------------------------------------ values
    def values_section(self) -> None:
        d = self.doc
        d.h(2, "Values", "values")
        d.p("Every number shown above, with its SI value (`repr`) and its source. `<experiment>:summary:<path>` = "
            "the path in `align summary --json <experiment>.h5`; `observability:<path>` = the path in "
            f"`{OBSERVABILITY_FILE}`; `moments:` = the across-run moments of `insalign.statistics.read_moments` "
            "(`stats/…[record]`); `runs:`/`site:`/`attrs:` = read from the file; `derived:` = computed here "
            "from those.")
        rows = [[f"`{k}`", "null" if v is None else repr(v), u] for k, (v, u) in self.V.items.items()]
        d.table(["key", "value (SI)", "shown in"], rows, align="lrl", name="values")


# ============================================================================ small helpers

def _yaml(text: str):
    import yaml

    try:
        v = yaml.safe_load(text) if text else {}
    except yaml.YAMLError:
        return {}
    return v if v is not None else {}


def _flatten(d, pre: str = "") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{pre}{k}."))
    else:
        out[pre[:-1]] = d
    return out


def _complement(B: np.ndarray, tol: float = 1e-9) -> list[np.ndarray]:
    """Orthonormal basis of the vectors orthogonal to every row of B (3-space)."""
    if B.size == 0:
        return [np.eye(3)[i] for i in range(3)]
    scale = np.abs(B).max()
    if scale == 0:
        return [np.eye(3)[i] for i in range(3)]
    _, s, vt = np.linalg.svd(B / scale)
    r = int(np.sum(s > tol))
    return [vt[i] for i in range(r, 3)]


# ============================================================================ comparison figures

def _save(fig, path: Path, dpi: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")


def _figure_p0(xs: list[Experiment], path: Path, dpi: int) -> None:
    from . import plots

    states = range(PSI.start, N_STATES)            # misalignment, bias, drift: one row of 3 per group
    fig = plots._new_figure(7.8)
    axes = fig.subplots(len(states) // 3, 3, sharex=True, gridspec_kw={"left": 0.09, "right": 0.985, "top": 0.93,
                                                        "bottom": 0.14, "hspace": 0.32, "wspace": 0.32})
    colors = ["black", "tab:blue", "tab:red", "tab:green"]
    handles = []
    for j, i in enumerate(states):
        ax = axes[j // 3, j % 3]
        unit = LAYOUT.group_of(i).display_unit
        k = UNIT_FACTOR[unit]
        for x, c in zip(xs, colors, strict=False):
            t, lab = plots._time_axis(x.t)
            m = x.an.moments
            h1, = ax.plot(t[1:], m["sigma_post_mean"][1:, i] * k, color=c, lw=1.0)
            ax.plot(t[1:], np.abs(m["error_post_mean"][1:, i]) * k, color=c, lw=0.8, ls="--")
            if j == 0:
                handles.append((h1, x.stem))
        ax.set_yscale("log")
        plots._plain_log_axis(ax)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=7)
        ax.set_title(f"{LAYOUT.tex_labels[i]} [{unit}]", fontsize=8)
        if j >= len(states) - 3:
            ax.set_xlabel(lab, fontsize=8)
    fig.legend([h for h, _ in handles] + [axes[0, 0].lines[1]], [f"σ, {s}" for _, s in handles]
               + ["dashed: |mean error| (same colour)"], loc="lower center", ncol=3, fontsize=7, frameon=False)
    fig.suptitle("effect of P(0): filter σ (solid) and |mean error| (dashed)", fontsize=10)
    _save(fig, path, dpi)


def _figure_psi_d(xs: list[Experiment], path: Path, dpi: int) -> None:
    from . import plots

    fig = plots._new_figure(4.6)
    ax = fig.subplots(1, 1, gridspec_kw={"left": 0.1, "right": 0.98, "top": 0.9, "bottom": 0.27})
    colors = ["black", "tab:blue", "tab:orange", "tab:green"]
    k = UNIT_FACTOR["arcmin"]
    for x, c in zip(xs, colors, strict=False):
        t, lab = plots._time_axis(x.t)
        m = x.an.moments
        ax.plot(t[1:], m["sigma_post_mean"][1:, PSI_D] * k, color=c, lw=1.1, label=f"σ, {x.stem}")
        ax.plot(t[1:], m["error_post_std"][1:, PSI_D] * k, color=c, lw=0.8, ls="--")
        ax.plot(t[1:], np.abs(m["error_post_mean"][1:, PSI_D]) * k, color=c, lw=0.8, ls=":")
    ax.set_yscale("log")
    plots._plain_log_axis(ax)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.tick_params(labelsize=8)
    ax.set_xlabel(lab, fontsize=9)
    ax.set_ylabel(f"{LAYOUT.tex_labels[PSI_D]} [arcmin]", fontsize=9)
    fig.legend(loc="lower center", ncol=2, fontsize=7, frameon=False,
               title="solid σ, dashed MC std, dotted |mean error|", title_fontsize=7)
    fig.suptitle(r"$\psi_D$ with and without the magnetometer", fontsize=10)
    _save(fig, path, dpi)


def _figure_ekf_lkf(xl: Experiment, xe: Experiment, path: Path, dpi: int) -> None:
    from . import plots

    fig = plots._new_figure(8.6)
    axes = fig.subplots(len(LAYOUT.groups), 3, sharex=True, gridspec_kw={"left": 0.1, "right": 0.985, "top": 0.94,
                                                        "bottom": 0.1, "hspace": 0.38, "wspace": 0.32})
    for i in range(N_STATES):
        ax = axes[i // 3, i % 3]
        unit = LAYOUT.group_of(i).display_unit
        k = UNIT_FACTOR[unit]
        for x, c in ((xl, "black"), (xe, "tab:red")):
            t, lab = plots._time_axis(x.t)
            m = x.an.moments
            N = x.n
            rms = np.sqrt(m["error_post_mean"][:, i] ** 2 + m["error_post_std"][:, i] ** 2 * (N - 1) / max(1, N))
            ax.plot(t[1:], m["sigma_post_mean"][1:, i] * k, color=c, lw=1.0, label=f"σ, {x.stem}")
            ax.plot(t[1:], rms[1:] * k, color=c, lw=0.8, ls="--", label=f"RMS error, {x.stem}")
        ax.set_yscale("log")
        plots._plain_log_axis(ax)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=7)
        ax.set_title(f"{LAYOUT.tex_labels[i]} [{unit}]", fontsize=8)
        if i >= N_STATES - 3:
            ax.set_xlabel(lab, fontsize=8)
    h, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, labels, loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.suptitle("EKF with reset vs LKF: filter σ (solid) and RMS error over the runs (dashed)", fontsize=10)
    _save(fig, path, dpi)


# ============================================================================ entry point

def build_report(results_dir: str | Path, configs_dir: str | Path | None = None, dpi: int = 110) -> ReportResult:
    """Write ``report.md``, ``report.html`` and ``figures/`` in ``results_dir``.

    Raises :class:`ReportError` when the directory holds no results at all. Missing or
    unreadable experiment files are noted in their sections and in ``warnings``.
    """
    b = _Builder(Path(results_dir), None if configs_dir is None else Path(configs_dir), dpi)
    b.load()
    b.build()
    md = b.dir / "report.md"
    ht = b.dir / "report.html"
    for target, text in ((md, b.doc.to_markdown()),
                         (ht, b.doc.to_html("insalign assignment report"))):
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, target)
    figs = [p for x in b.exps.values() if x.ok for p in x.figures.values()] + b.extra_figures
    values = {k: v for k, (v, _u) in b.V.items.items()}
    return ReportResult(md, ht, figs, b.warnings, b.missing, values)
