"""Figures of a results file (``align plot``) and the comparison figures of the report.

Long because: one function per figure kind (state groups, ANEES, NEES histograms, profiles,
recorded logs, the report's comparisons) sharing one panel grid; each is short.

Rendered with the Agg canvas (no display, no pyplot state). What each figure shows, and the
choices behind it, are in ``docs/plots-and-statistics.md``. All numbers come from
:mod:`insalign.analysis` (results, consistency), the same code as ``align summary``. Every legend entry has a style
of its own (colour, line style, fill) and no text overlaps another panel (tested with
matplotlib's tight bounding boxes).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from insalign.analysis.consistency import chi2_band, display_unit, honest_groups
from insalign.analysis.innovations import innovation_test
from insalign.analysis.results import Analysis, analyse, file_error, file_layout
from insalign.core.errors import BadInputError
from insalign.core.files import atomic_write, check_distinct, check_stdout_distinct, check_target, write_together
from insalign.core.moved import MOVED_ALPHA, MOVED_WINDOW_S, moved_spans, normalised_innovations
from insalign.core.rotations import euler_from_C_ned_from_body
from insalign.core.states import LAYOUT
from insalign.core.text import plural
from insalign.io.store import aiding_names, open_results
from insalign.scenario.config import scenario_from_dict
from insalign.scenario.plan import make_plan

FORMATS = ("png", "pdf", "svg")
YSCALES = ("linear", "symlog")
#: Figure width in inches: a full text width of an A4 page (≈ 16 cm) at 100 %.
WIDTH_IN = 6.5
#: Above this duration the time axis is in minutes.
MINUTES_ABOVE_S = 1200.0

#: The theory line of each misalignment component (velocity-only filters).
PSI_SS_TEX = (r"$-\Psi_{ss,N} = -\nabla_E/g$", r"$-\Psi_{ss,E} = +\nabla_N/g$",
              r"$-\Psi_{ss,D} = -\varepsilon_E/(\Omega\cos\lambda) + \tan\lambda\,\nabla_E/g$")

COLORS = {"mean": "black", "prior_mean": "tab:purple", "post": "tab:blue", "prior": "tab:orange",
          "band": "tab:green", "runs": "0.55", "theory": "tab:red", "truth": "tab:brown", "one_draw": "0.35"}
#: Line styles of the curves that share a colour family; one style per legend entry.
STYLES = {"prior": (0, (4.0, 2.5)), "prior_mean": ":", "theory": "-.", "truth": (0, (7.0, 2.0, 1.5, 2.0))}
#: Colours of the experiments compared in one figure (report).
SERIES = ("black", "tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown")


class PlotError(BadInputError):
    """Bad plot options (one-line message)."""


def parse_formats(text: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    items = text.split(",") if isinstance(text, str) else list(text)
    fmts = tuple(dict.fromkeys(s.strip().lower().lstrip(".") for s in items if s.strip()))
    bad = [s for s in fmts if s not in FORMATS]
    if not fmts or bad:
        raise PlotError(f"--format {','.join(items) if not isinstance(text, str) else text}: "
                        f"expected a comma-separated list of {', '.join(FORMATS)}")
    return fmts


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "results"


def figure_kinds(layout=LAYOUT) -> list[str]:
    """The figures :func:`plot_results` can draw: one per state group, then ``consistency``."""
    return [g.name for g in layout.groups] + ["consistency"]


def figure_names(name: str, layout=LAYOUT) -> list[str]:
    """File stems written by :func:`plot_results`, in order."""
    return [f"{safe_name(name)}_{k}" for k in figure_kinds(layout)]


def time_axis(t: np.ndarray) -> tuple[np.ndarray, str]:
    """Time in s, or in min for runs longer than :data:`MINUTES_ABOVE_S`: (values, axis label)."""
    return (t / 60.0, "time [min]") if t[-1] > MINUTES_ABOVE_S else (t, "time [s]")


def new_figure(height_in: float):
    """A figure on an Agg canvas; fixed margins (a constrained layout would double the drawing time)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_IN, height_in))
    FigureCanvasAgg(fig)
    return fig


def save(fig, path: Path, dpi: int, fmt: str = "png") -> Path:
    """Write a figure (reproducible bytes: no creation date in PDF/SVG)."""
    meta = {"CreationDate": None} if fmt == "pdf" else ({"Date": None} if fmt == "svg" else None)
    try:
        with atomic_write(path) as tmp:          # never a half-drawn figure under its name
            fig.savefig(tmp, dpi=dpi, format=fmt, metadata=meta)
    except OSError as err:
        raise PlotError(f"{path}: cannot write ({err.strerror or err})") from None
    return path


def _style(ax) -> None:
    from matplotlib.ticker import ScalarFormatter

    ax.grid(True, lw=0.4, alpha=0.5)
    ax.tick_params(labelsize=8)
    ax.axhline(0.0, color="0.3", lw=0.5)
    if ax.get_yscale() == "linear":          # the units are chosen so that no axis multiplier is needed
        f = ScalarFormatter(useOffset=False)
        f.set_powerlimits((-4, 5))
        ax.yaxis.set_major_formatter(f)


def read_runs(f, rows: np.ndarray, k: int) -> np.ndarray | None:
    """Posterior errors of the first ``k`` finished runs, (k, K, n), or None."""
    if k <= 0:
        return None
    sel = [int(r) for r in rows[:k]]
    try:
        return np.asarray(f["runs/error_post"][sel, :, :])
    except OSError:
        raise file_error(f, "cannot read runs/error_post (file truncated or corrupt)") from None


def plot_results(path: str | Path, out_dir: str | Path | None = None, formats="png,pdf", runs_shown: int = 0,
                 yscale: str = "linear", dpi: int = 150, kinds: list[str] | None = None, force: bool = False
                 ) -> tuple[list[Path], Analysis]:
    """Write the figures of a results file; returns the paths written and the analysis used.

    ``kinds`` selects figures of :func:`figure_kinds` (default: all). An existing figure is replaced only
    with ``force`` (checked for every figure before any is drawn: :func:`check_figures`). Raises
    :class:`insalign.io.store.ResultsError` for a file that is not a readable results file and
    :class:`PlotError` for bad options.
    """

    fmts = parse_formats(formats)
    if yscale not in YSCALES:
        raise PlotError(f"--yscale {yscale}: expected one of {', '.join(YSCALES)}")
    if runs_shown < 0:
        raise PlotError(f"--runs {runs_shown}: expected a number of runs ≥ 0")
    if dpi < 20 or dpi > 1200:
        raise PlotError(f"--dpi {dpi}: expected 20…1200")
    path = Path(path)
    out = Path(out_dir) if out_dir is not None else path.parent
    with open_results(path) as f:
        layout = file_layout(f)
        recorded = f.attrs.get("mode") == "recorded"
        if recorded:                           # align process: estimates ± 3σ and innovations, no errors
            rec = _read_recorded(f)
            an = None
        elif f.attrs.get("mode") == "covariance":
            env = {"name": str(f.attrs["name"]), "kind": str(f.attrs["filter_kind"]),
                   "mag": "magnetometer" in aiding_names(f), "time_s": f["time_s"][...],
                   "prior": f["stats/sigma_prior_mean"][...], "post": f["stats/sigma_post_mean"][...]}
            an = None
        else:
            an = analyse(f)
            # one run is already the mean: no separate individual line
            runs = read_runs(f, an.rows, runs_shown if an.n_runs > 1 else 0)
    if recorded:
        makers = {g: (lambda g=g, sl=sl: _estimate_figure(rec, g, sl)) for g, sl in layout.slices}
        makers["innovations"] = lambda: _innovation_figure(rec)
        name = rec["name"]
    elif an is None:                           # covariance-only file: σ envelopes, no errors
        makers = {g: (lambda g=g, sl=sl: _envelope_figure(env, g, sl, yscale, layout)) for g, sl in layout.slices}
        name = env["name"]
    else:
        makers = {g: (lambda g=g, sl=sl: group_figure(an, g, sl, runs, yscale)) for g, sl in layout.slices}
        makers["consistency"] = lambda: consistency_figure(an)
        name = an.attrs["name"]
    wanted = list(makers) if kinds is None else [k for k in kinds if k in makers]
    targets = {kind: [out / f"{safe_name(name)}_{kind}.{ext}" for ext in fmts] for kind in wanted}
    check_figures(path, [p for paths in targets.values() for p in paths], force)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise PlotError(f"{out}: cannot create the output directory ({err.strerror or err})") from None
    written = []
    with write_together():                    # every figure or none (an error or interrupt keeps none)
        for kind in wanted:
            fig = makers[kind]()              # one figure at a time: memory stays that of one figure
            for ext, target in zip(fmts, targets[kind], strict=True):
                written.append(save(fig, target, dpi, ext))
    return written, an


def check_figures(results: Path, targets: list[Path], force: bool) -> None:
    """Refuse, before anything is drawn, figure paths that would replace the results file, the
    standard output, a non-regular file, or an existing figure without ``force``
    (:class:`insalign.core.files.TargetError`, one line)."""
    outputs = [("a figure", t) for t in targets]
    check_distinct([("the results file", Path(results))], outputs)
    check_stdout_distinct(outputs)
    for t in targets:
        check_target(t, force, "a figure goes to a regular file", directory="expected a file name for the figure")


def _envelope_figure(env: dict, group: str, sl: slice, yscale: str, layout):
    """±3σ prior and posterior of a covariance-only file (``align covariance``)."""
    t, t_label = time_axis(env["time_s"])
    prior, post = env["prior"][:, sl], env["post"][:, sl]
    unit, k = display_unit(group, float(np.nanmax(prior)), layout)
    rows = sl.stop - sl.start
    fig = new_figure(_panels_height(7.0, rows))
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False, gridspec_kw={"left": 0.125, "right": 0.975, "top": 0.9,
                                                                          "bottom": 0.14, "hspace": 0.14})[:, 0]
    for j, ax in enumerate(axes):
        i = sl.start + j
        hq = ax.plot(t, 3 * post[:, j] * k, t, -3 * post[:, j] * k, color=COLORS["post"], lw=1.0)
        hp = ax.plot(t, 3 * prior[:, j] * k, t, -3 * prior[:, j] * k, color=COLORS["prior"], lw=1.3,
                     ls=STYLES["prior"])
        if yscale == "symlog":
            ax.set_yscale("symlog", linthresh=float(np.nanmin(post[:, j][post[:, j] > 0]) * k) if np.any(post[:, j] > 0)
                          else 1.0)
        _style(ax)
        ax.set_ylabel(f"{layout.tex_labels[i]} [{unit}]", fontsize=9)
    axes[-1].set_xlabel(t_label, fontsize=9)
    axes[-1].set_xlim(t[0], t[-1])
    fig.suptitle(f"{layout.group(group).title} — filter ±3σ (covariance only, linearised at the true attitude)\n"
                 f"{env['name']}: {env['kind'].upper()}, magnetometer {'on' if env['mag'] else 'off'}",
                 fontsize=10, y=0.985)
    fig.legend([hp[0], hq[0]], [r"$\pm 3\sigma$ propagated (prior)", r"$\pm 3\sigma$ updated (posterior)"],
               loc="lower center", ncol=2, fontsize=7, frameon=False)
    return fig


def group_figure(an: Analysis, group: str, sl: slice, runs: np.ndarray | None, yscale: str = "linear"):
    """Three panels (the group's components) of the errors against the filter's ±3σ."""
    layout = an.layout
    m = an.moments
    N = an.n_runs
    t, t_label = time_axis(an.time_s)
    sig_post, sig_prior = m["sigma_post_mean"][:, sl], m["sigma_prior_mean"][:, sl]
    mean_post, mean_prior = m["error_post_mean"][:, sl], m["error_prior_mean"][:, sl]
    k0 = int(np.searchsorted(t, t[0] + TRANSIENT_FRACTION * (t[-1] - t[0]))) if yscale == "linear" else 0
    k0 = min(k0, t.size - 1)                   # the unit suits what the panel shows (transient clipped)
    big = float(np.nanmax([np.nanmax(np.abs(mean_post[k0:])), np.nanmax(sig_post[k0:]), np.nanmax(sig_prior[k0:])]))
    unit, k = display_unit(group, big, layout)
    theory = an.psi_ss if group == "misalignment" else None
    single = N == 1

    profile = profile_angles_deg(an)
    if profile is None:
        fig = new_figure(_panels_height(7.6, sl.stop - sl.start))
        axes = fig.subplots(sl.stop - sl.start, 1, sharex=True, squeeze=False, gridspec_kw={
            "left": 0.125, "right": 0.975, "top": 0.905, "bottom": 0.2, "hspace": 0.14})[:, 0]
    else:                                      # a turntable profile: the true attitude above the errors
        rows = sl.stop - sl.start
        fig = new_figure(_panels_height(9.2, rows))
        top, *axes = fig.subplots(rows + 1, 1, sharex=True, gridspec_kw={
            "left": 0.125, "right": 0.975, "top": 0.92, "bottom": 0.17, "hspace": 0.14,
            "height_ratios": [0.8] + [1] * rows})
        for j, (lab, col, ls) in enumerate(zip(("roll", "pitch", "yaw"), ("tab:cyan", "tab:olive", "tab:pink"),
                                               ("-", "--", ":"), strict=True)):
            top.plot(t, profile[:, j], color=col, ls=ls, lw=1.1, label=lab)
        top.set_ylabel("true attitude [deg]", fontsize=9)
        top.legend(loc="best", fontsize=7, ncol=3, frameon=True, framealpha=0.85)
        _style(top)
    handles = {}
    for j, ax in enumerate(axes):
        i = sl.start + j
        if runs is not None:
            lines = ax.plot(t, runs[:, :, i].T * k, color=COLORS["runs"], lw=0.4, alpha=0.45, zorder=1)
            handles[f"{plural(runs.shape[0], 'individual run')} (posterior error)"] = lines[0]
        band = 3.0 * sig_post[:, j] * k / math.sqrt(N)
        if not single:                         # for one run the band of the mean is ±3σ itself
            handles[r"$\pm 3\sigma/\sqrt{N}$ (band for the mean)"] = ax.fill_between(
                t, -band, band, facecolor=COLORS["band"], alpha=0.3, lw=0, zorder=2)
            ax.plot(t, band, t, -band, color=COLORS["band"], lw=0.7, zorder=2)   # edges: visible over the runs
        # posterior solid under the dashed prior: where the two coincide both colours alternate
        h = ax.plot(t, 3 * sig_post[:, j] * k, t, -3 * sig_post[:, j] * k, color=COLORS["post"], lw=1.0, zorder=3)
        handles[r"$\pm 3\sigma$ updated (posterior)"] = h[0]
        h = ax.plot(t, 3 * sig_prior[:, j] * k, t, -3 * sig_prior[:, j] * k, color=COLORS["prior"], lw=1.3,
                    ls=STYLES["prior"], zorder=4)
        handles[r"$\pm 3\sigma$ propagated (prior)"] = h[0]
        handles["prior error of the run" if single else "mean error, prior"] = ax.plot(
            t, mean_prior[:, j] * k, color=COLORS["prior_mean"], lw=0.8, ls=STYLES["prior_mean"], zorder=5)[0]
        handles["posterior error of the run" if single else f"mean error over {N} runs, posterior"] = ax.plot(
            t, mean_post[:, j] * k, color=COLORS["mean"], lw=1.2, zorder=6)[0]
        if theory is not None:
            y = -theory[j] * k
            h = ax.axhline(y, color=COLORS["theory"], lw=1.0, ls=STYLES["theory"], zorder=7)
            handles[r"theory $-\Psi_{ss}$ (the error if $\hat{x}$ stays 0 on the unobservable direction)"] = h
            # the formula in a small legend of its own, placed by matplotlib where the curves are not
            leg = ax.legend([h], [PSI_SS_TEX[j] + f" = {y:+.3g} {unit}"], loc="best", fontsize=7, frameon=True,
                            framealpha=0.85, handlelength=1.8, borderaxespad=0.3)
            leg.get_frame().set_linewidth(0.0)
            truth = -m["truth_mean"][:, i] * k
            handles[r"$-\bar\Psi$ (true misalignment, negated)"] = ax.plot(
                t, truth, color=COLORS["truth"], lw=0.9, ls=STYLES["truth"], zorder=6)[0]
        if yscale == "symlog":
            pos = band[band > 0]
            lt = 10.0 ** math.floor(math.log10(float(pos.min()))) if pos.size else 1.0
            ax.set_yscale("symlog", linthresh=lt, linscale=1.0)
        else:
            _clip_transient(ax, t, [3 * sig_prior[:, j] * k, 3 * sig_post[:, j] * k, mean_post[:, j] * k,
                                    *(() if runs is None else runs[:, :, i] * k),
                                    *(() if theory is None else [np.full_like(t, theory[j] * k)])], unit)
        _style(ax)
        ax.set_ylabel(f"{layout.tex_labels[i]} [{unit}]", fontsize=9)
    axes[-1].set_xlabel(t_label, fontsize=9)
    axes[-1].set_xlim(t[0], t[-1])
    title = f"{layout.group(group).title} — estimation error $\\hat{{x}}-x$\n{an.describe()}"
    if an.partial:
        title += " (finished runs only)"
    fig.suptitle(title, fontsize=10, y=0.985)
    fig.legend(list(handles.values()), list(handles), loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=2,
               fontsize=7, frameon=False)
    if group == "misalignment" and theory is None:
        aiding = an.attrs.get("aiding", ())
        what = ("magnetometer on" if an.attrs["magnetometer"] or len(aiding) < 2
                else " + ".join(a.replace("_", " ") for a in aiding))
        axes[0].set_title(f"{what}: no velocity-only steady-state line", fontsize=7, loc="right")
    return fig


def profile_angles_deg(an: Analysis) -> np.ndarray | None:
    """True roll, pitch, yaw (deg, yaw unwrapped) at the records of a turntable-profile file
    (``motion.kind: positions``), from its stored scenario; None for a static one."""
    if (an.config.get("motion") or {}).get("kind") != "positions":
        return None
    prof = make_plan(scenario_from_dict(an.config)).motion       # the plan owns the profile
    eul = np.degrees(euler_from_C_ned_from_body(prof.attitude(np.asarray(an.time_s, float))))
    eul[:, 2] = np.degrees(np.unwrap(np.radians(eul[:, 2])))
    return eul


#: Linear y-limits ignore the first part of the record when the initial transient would
#: otherwise squeeze the steady part into a sliver (``align plot --yscale symlog`` shows it all).
TRANSIENT_FRACTION = 0.03
TRANSIENT_RATIO = 2.5


def _clip_transient(ax, t: np.ndarray, curves: list[np.ndarray], unit: str) -> None:
    """Set symmetric linear y-limits; clip an initial transient much larger than the rest."""
    arr = np.abs(np.vstack([np.broadcast_to(c, t.shape) for c in curves]))
    full = float(np.nanmax(arr)) if np.isfinite(arr).any() else 1.0
    k0 = int(np.searchsorted(t, t[0] + TRANSIENT_FRACTION * (t[-1] - t[0])))
    late = float(np.nanmax(arr[:, k0:])) if k0 < t.size and np.isfinite(arr[:, k0:]).any() else full
    lim = full
    if late > 0 and full > TRANSIENT_RATIO * late:
        lim = late
        ax.annotate(f"initial transient off scale (up to {full:.4g} {unit})", xy=(0.99, 0.03),
                    xycoords="axes fraction", ha="right", va="bottom", fontsize=6.5, color="0.35",
                    bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1.0}, zorder=10)
    lim = 1.12 * lim if lim > 0 else 1.0
    ax.set_ylim(-lim, lim)


def log_axis(ax, values=None) -> None:
    """A log y-axis labelled in plain numbers with at least two labelled ticks inside the limits.

    Ticks at 1-2-5 × 10^k; when the data span less than that gives two of, at 1…9 × 10^k; when
    even that leaves fewer than two, at the limits themselves (rounded to two digits).
    """
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, NullLocator

    ax.set_yscale("log")
    if values is not None:
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v) & (v > 0)]
        if v.size:
            lo, hi = float(v.min()), float(v.max())
            pad = (hi / lo) ** 0.05 if hi > lo else 1.2
            ax.set_ylim(lo / pad, hi * pad)
    lo, hi = ax.get_ylim()
    ticks: list[float] = []
    for subs in ((1.0, 2.0, 5.0), tuple(float(s) for s in range(1, 10))):
        ticks = [s * 10.0 ** e for e in range(math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1)
                 for s in subs if lo <= s * 10.0 ** e <= hi]
        if len(ticks) >= 2:
            break
    if len(ticks) < 2:                          # a narrow span: round numbers just inside the limits
        for digits in (2, 3, 4):
            step = 10.0 ** (math.floor(math.log10(hi)) - digits + 1)
            a, b = math.ceil(lo / step) * step, math.floor(hi / step) * step
            if b > a:
                ticks = sorted({float(f"{a:.{digits}g}"), float(f"{b:.{digits}g}"), *ticks})
                break
    if len(ticks) > 8:                          # a wide span: every other one
        ticks = ticks[::math.ceil(len(ticks) / 8)]
    ax.yaxis.set_major_locator(FixedLocator(ticks))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda x, _: _tick_text(x)))
    ax.yaxis.set_minor_locator(NullLocator())
    ax.yaxis.set_minor_formatter(NullFormatter())


def _tick_text(x: float) -> str:
    """``0.005``, ``20``, ``5e−5``: plain numbers where they are short."""
    s = f"{x:.3g}"
    if "e" in s:
        m, e = s.split("e")
        s = f"{m}e{int(e)}"
    return s.replace("-", "−")


def consistency_figure(an: Analysis):
    """ANEES over time: all states (full P when stored) on top, one panel per group below."""
    layout = an.layout
    post = an.post
    N = an.n_runs
    t, t_label = time_axis(an.time_s)
    j0 = post.first_record
    n_groups = len(layout.groups)
    rows = math.ceil(n_groups / 2)
    hidden = post.anees_hidden
    wide = 1 if hidden is None else 2         # all states, and the states P describes honestly
    # the layout in inches, top to bottom: title, the wide panels, the group rows, caption, legend
    title_in, top_in, row_in, gap_in, foot_in = 0.8, 1.35, 1.2, 0.62, 1.95
    H = title_in + wide * top_in + (wide - 1) * gap_in + rows * (gap_in + row_in) + foot_in
    fig = new_figure(H)
    left, right, mid = 0.1, 0.975, 0.1

    def rect(y_top_in: float, height_in: float, col: int | None) -> list[float]:
        y = 1.0 - (y_top_in + height_in) / H
        if col is None:
            return [left, y, right - left, height_in / H]
        w = (right - left - mid) / 2
        return [left + col * (w + mid), y, w, height_in / H]

    full = post.anees_full
    top = f"all {layout.n} states" + (", full-P NEES" if full is not None else "")
    panels = [(fig.add_axes(rect(title_in, top_in, None)), top, post.anees if full is None else full, layout.n)]
    y0 = title_in + top_in
    if hidden is not None:
        honest = honest_groups(layout)
        n_h = sum(g.size for g in honest)
        panels.append((fig.add_axes(rect(y0 + gap_in, top_in, None)),
                       f"{', '.join(g.symbol for g in honest)} (all but velocity), full-P NEES", hidden, n_h))
        y0 += gap_in + top_in
    for n, (g, sl) in enumerate(layout.slices):
        y = y0 + gap_in + (n // 2) * (row_in + gap_in)
        panels.append((fig.add_axes(rect(y, row_in, n % 2)), layout.group(g).title, post.anees_group(sl),
                       sl.stop - sl.start))
    fixed = an.truth == "fixed" and N > 1
    diag_line = one = None
    if full is not None:                      # the diagonal version for comparison
        v = post.anees[j0:]
        diag_line, = panels[0][0].plot(t[j0:], np.where(v > 0, v, np.nan), color="0.45", lw=0.8, ls=":")
    for ax, label, values, n_states in panels:
        lo, hi = chi2_band(n_states, N)
        band = ax.axhspan(lo, hi, color=COLORS["band"], alpha=0.25, lw=0)
        exp = ax.axhline(n_states, color=COLORS["band"], lw=0.8, ls="--")
        shown = [lo, hi]
        if fixed:                             # the band of one draw of the truth, the one that applies
            lo1, hi1 = chi2_band(n_states, 1)
            one = ax.axhline(lo1, color=COLORS["one_draw"], lw=0.8, ls="-.")
            ax.axhline(hi1, color=COLORS["one_draw"], lw=0.8, ls="-.")
            shown += [lo1, hi1]
        v = values[j0:]
        line, = ax.plot(t[j0:], np.where(v > 0, v, np.nan), color=COLORS["mean"], lw=0.9)
        log_axis(ax, np.concatenate([v, shown]) if full is None or ax is not panels[0][0]
                 else np.concatenate([v, post.anees[j0:], shown]))
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=7)
        ax.set_xlim(t[j0], t[-1])
        below, inside, above = post.band_shares(values, n_states)
        where = [f"{100 * inside:.0f} % in band"] + [f"{100 * x:.0f} % {w}" for x, w in ((below, "below"),
                                                                                       (above, "above")) if x > 0]
        ax.set_title(f"{label}, n = {n_states}: " + ", ".join(where), fontsize=7.5)
        ax.set_xlabel(t_label, fontsize=8)
        ax.set_ylabel("ANEES", fontsize=8)
    handles = [line, band, exp]
    labels = [f"ANEES of the posterior error over {N} runs" + (" (diagonal NEES)" if full is None else ""),
              r"95 % $\chi^2$ band of $N$ draws: $N\cdot$ANEES $\sim \chi^2(N n)$", "expected value n"]
    if one is not None:
        handles.append(one)
        labels.append(r"95 % band of one draw, $\chi^2(n)$ (fixed truth)")
    if diag_line is not None:
        handles.append(diag_line)
        labels.append(f"{layout.n} states, diagonal NEES (for comparison)")
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=7, frameon=False)
    if full is None:
        caption = ("NEES from the stored σ = √diag P only: Σ (e/σ)² over the states of the panel. It equals the\n"
                   "true NEES eᵀP⁻¹e only when P is diagonal; the filter's correlations (tilt–bias, heading–drift)\n"
                   "are ignored. Record 0 (the initial condition P(0)) is not shown.")
    else:
        caption = ("Top: full NEES eᵀP⁻¹e stored per run (runs/nees_post); dotted: the diagonal Σ (e/σ)²"
                   + (";\nsecond: the same over every state but velocity (runs/nees_hidden_post). "
                      if hidden is not None else ". ")
                   + "Group panels: diagonal NEES\nfrom σ = √diag P, equal to the true NEES only when P is diagonal "
                   "(the correlations tilt–bias,\nheading–drift are ignored). Record 0 (P(0)) is not shown.")
    if fixed:
        caption += ("\nFixed truth: the runs share one bias and drift, so the N-draw band does not apply; the\n"
                    "band of one draw does (align summary gives the verdict that applies).")
    fig.text(left, (foot_in - 0.42) / H, caption, fontsize=7, va="top", ha="left")
    title = f"consistency — ANEES with 95 % χ² bands\n{an.describe()}"
    if an.partial:
        title += " (finished runs only)"
    fig.suptitle(title, fontsize=10, y=1.0 - 0.06 / H)
    return fig


# ============================================================================ comparison figures (report)

def _panels_height(height_in: float, rows: int) -> float:
    """A figure's height for ``rows`` stacked state panels, given its height for three (a group's
    usual count: a scalar group gets one panel, the six gyro misalignments six)."""
    return height_in + 1.8 * (rows - 3)


def _state_grid(fig, layout, groups, top: float, bottom: float):
    rows = len(groups)
    cols = max(layout.group(g.name if hasattr(g, "name") else g).size for g in groups)
    return fig.subplots(rows, cols, sharex=True, squeeze=False, gridspec_kw={
        "left": 0.1, "right": 0.985, "top": top, "bottom": bottom, "hspace": 0.5, "wspace": 0.36})


def p0_figure(items: list[tuple[str, Analysis]]):
    """Filter σ (solid) and |mean error| (dashed) of every group but velocity, one colour per experiment."""
    layout = items[0][1].layout
    return _sigma_and_error_figure(
        items, honest_groups(layout), lambda x, i: np.abs(x.moments["error_post_mean"][:, i]),
        "dashed: |mean error| (same colour)", "effect of P(0): filter σ (solid) and |mean error| (dashed)",
        2.05, 1.05)


def state_figure(items: list[tuple[str, Analysis]], state: str, title: str):
    """One state across experiments: mean filter σ (solid), MC std (dashed), |mean error| (dotted)."""
    from matplotlib.lines import Line2D

    layout = items[0][1].layout
    i = layout.index(state)
    g = layout.group_of(i)
    big = max(float(np.nanmax(x.moments["sigma_post_mean"][1:, i])) for _, x in items)
    unit, k = display_unit(g.name, big, layout)
    fig = new_figure(4.8)
    ax = fig.subplots(1, 1, gridspec_kw={"left": 0.11, "right": 0.98, "top": 0.9, "bottom": 0.3})
    vals, handles = [], []
    for (name, x), color in zip(items, SERIES, strict=False):
        t, lab = time_axis(x.time_s)
        m = x.moments
        curves = (m["sigma_post_mean"][1:, i], m["error_post_std"][1:, i], np.abs(m["error_post_mean"][1:, i]))
        for y, ls, lw in zip(curves, ("-", "--", ":"), (1.1, 0.8, 0.9), strict=True):
            y = y * k
            h, = ax.plot(t[1:], np.where(y > 0, y, np.nan), color=color, lw=lw, ls=ls)
            vals.append(y)
            if ls == "-":
                handles.append((h, f"σ, {name}"))
    log_axis(ax, np.concatenate(vals))
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.tick_params(labelsize=8)
    ax.set_xlabel(lab, fontsize=9)
    ax.set_ylabel(f"{layout.tex_labels[i]} [{unit}]", fontsize=9)
    keys = [Line2D([], [], color="0.4", lw=0.8, ls="--"), Line2D([], [], color="0.4", lw=0.9, ls=":")]
    fig.legend([h for h, _ in handles] + keys, [s for _, s in handles] + ["dashed: MC std (same colour)",
                                                                          "dotted: |mean error| (same colour)"],
               loc="lower center", ncol=2, fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=10)
    return fig


def filters_figure(items: list[tuple[str, Analysis]], title: str):
    """Every state: mean filter σ (solid) and RMS error over the runs (dashed), one colour per experiment."""
    layout = items[0][1].layout
    return _sigma_and_error_figure(items, layout.groups, _rms_error, "dashed: RMS error (same colour)", title,
                                   1.95, 1.0)


def _rms_error(x: Analysis, i: int) -> np.ndarray:
    """RMS over the runs of state i's posterior error: √(mean² + std² (N − 1)/N)."""
    m, N = x.moments, x.n_runs
    return np.sqrt(m["error_post_mean"][:, i] ** 2 + m["error_post_std"][:, i] ** 2 * (N - 1) / max(1, N))


def _sigma_and_error_figure(items, groups, error_of, dashed_label: str, title: str, row_in: float,
                            bottom_in: float):
    """One panel per state of ``groups``: each experiment's mean filter σ (solid) and
    ``error_of(analysis, i)`` (dashed) in its colour, log axes."""
    from matplotlib.lines import Line2D

    layout = items[0][1].layout
    fig = new_figure(1.2 + row_in * len(groups))
    axes = _state_grid(fig, layout, groups, 1.0 - 0.55 / fig.get_figheight(), bottom_in / fig.get_figheight())
    handles = []
    for r, g in enumerate(groups):
        sl = layout.slice(g)
        for c in range(axes.shape[1]):
            if c >= sl.stop - sl.start:            # a group with fewer states than the widest one
                axes[r, c].set_visible(False)
                continue
            ax, i = axes[r, c], sl.start + c
            big = max(float(np.nanmax(x.moments["sigma_post_mean"][1:, i])) for _, x in items)
            unit, k = display_unit(g.name, big, layout)
            vals = []
            for (name, x), color in zip(items, SERIES, strict=False):
                t, lab = time_axis(x.time_s)
                s_, e_ = x.moments["sigma_post_mean"][1:, i] * k, error_of(x, i)[1:] * k
                h, = ax.plot(t[1:], s_, color=color, lw=1.0)
                ax.plot(t[1:], np.where(e_ > 0, e_, np.nan), color=color, lw=0.8, ls="--")
                vals += [s_, e_]
                if r == 0 and c == 0:
                    handles.append((h, f"σ, {name}"))
            log_axis(ax, np.concatenate(vals))
            ax.grid(True, which="both", lw=0.3, alpha=0.5)
            ax.tick_params(labelsize=7)
            ax.set_title(f"{layout.tex_labels[i]} [{unit}]", fontsize=8)
            if r == len(groups) - 1:
                ax.set_xlabel(lab, fontsize=8)
    dashed = Line2D([], [], color="0.4", lw=0.8, ls="--")
    fig.legend([h for h, _ in handles] + [dashed], [s for _, s in handles] + [dashed_label],
               loc="lower center", ncol=3, fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=10)
    return fig


# --- recorded data (align process, mode = "recorded") ------------------------------------------

def _read_recorded(f) -> dict:
    """The single run of a ``mode = "recorded"`` file (SI), and the innovation tests of
    :mod:`insalign.analysis.innovations` and :mod:`insalign.core.moved`."""
    r = f["runs"]
    out = {"name": str(f.attrs["name"]), "kind": str(f.attrs["filter_kind"]),
           "input": str(f.attrs.get("input_path", "")), "time_s": f["time_s"][...], "layout": file_layout(f)}
    for k in ("estimate_post", "sigma_post", "attitude_post", "attitude_sigma_post", "innovation", "innovation_sigma",
              "error_post"):
        out[k] = r[k][0] if k in r else None
    out["attitude_trust"] = str(f.attrs.get("attitude_trust", "consistent"))
    out["true_attitude"] = (np.radians([f.attrs["true_roll_deg"], f.attrs["true_pitch_deg"], f.attrs["true_yaw_deg"]])
                            if "true_roll_deg" in f.attrs else None)
    out["moved"] = moved_spans(out["time_s"], out["innovation"], out["innovation_sigma"])
    out["test"] = innovation_test(out["innovation"], out["innovation_sigma"])
    return out


def _estimate_figure(rec: dict, group: str, sl: slice):
    """Estimate ± 3σ of one group (misalignment: roll, pitch, heading about their final values)."""
    t, t_label = time_axis(rec["time_s"])
    att = group == "misalignment"
    if att:
        est = rec["attitude_post"].copy()
        est[:, 2] = np.unwrap(est[:, 2])
        est -= est[-1]
        sig = rec["attitude_sigma_post"]
        labels = ("roll", "pitch", "heading")
        truth = None if rec["true_attitude"] is None else (
            (rec["true_attitude"] - rec["attitude_post"][-1] + np.pi) % (2 * np.pi) - np.pi)
    else:
        est, sig = rec["estimate_post"][:, sl], rec["sigma_post"][:, sl]
        labels = rec["layout"].tex_labels[sl]
        truth = None
        if rec["error_post"] is not None and group != "velocity":
            truth = est[-1] - rec["error_post"][-1, sl]
    unit, k = display_unit(group, float(np.nanmax(np.abs(est) + 3 * sig)), rec["layout"])
    rows = sl.stop - sl.start
    fig = new_figure(_panels_height(7.0, rows))
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False, gridspec_kw={"left": 0.14, "right": 0.975, "top": 0.9,
                                                                          "bottom": 0.14, "hspace": 0.09})[:, 0]
    for j, ax in enumerate(axes):
        band = ax.fill_between(t, (est[:, j] - 3 * sig[:, j]) * k, (est[:, j] + 3 * sig[:, j]) * k,
                               color=COLORS["post"], alpha=0.2, lw=0)
        line, = ax.plot(t, est[:, j] * k, color=COLORS["mean"], lw=1.0)
        handles, names = [line, band], ["estimate (posterior)", r"estimate $\pm 3\sigma$"]
        if truth is not None:
            handles.append(ax.axhline(truth[j] * k, color=COLORS["theory"], lw=0.9, ls="--"))
            names.append("true value (from the file)")
        _style(ax)
        name = labels[j] + (" − final" if att else "")
        ax.set_ylabel(f"{name} [{unit}]", fontsize=9)
    axes[-1].set_xlabel(t_label, fontsize=9)
    axes[-1].set_xlim(t[0], t[-1])
    what = "attitude estimate about its final value" if att else "estimate"
    title = rec["layout"].group(group).title
    trust = {"consistent": "", "R from the record": " — σ from R estimated from the record",
             "inconsistent": " — NOT CONSISTENT: σ optimistic"}.get(rec.get("attitude_trust", "consistent"), "")
    fig.suptitle(f"{title} — {what} ± 3σ (recorded data){trust}\n{rec['name']}: {rec['kind'].upper()}, "
                 f"{rec['input']}", fontsize=10, y=0.985)
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=7, frameon=False)
    return fig


def _innovation_figure(rec: dict):
    """Normalised innovations ν/√S per component, and their sliding-window χ² with its bound."""
    t, t_label = time_axis(rec["time_s"])
    z = normalised_innovations(rec["innovation"], rec["innovation_sigma"])
    fig = new_figure(6.5)
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"left": 0.12, "right": 0.975, "top": 0.88,
                                                                "bottom": 0.12, "hspace": 0.12})
    names = [f"velocity {a}" for a in "NED"] if z.shape[1] == 3 else [f"component {c}" for c in range(z.shape[1])]
    for c in range(z.shape[1]):
        top.plot(t, z[:, c], ".", ms=1.5, label=names[c])
    for y in (-3, 3):
        top.axhline(y, color=COLORS["theory"], lw=0.8, ls="--", label="±3" if y > 0 else None)
    _style(top)
    top.legend(fontsize=7, markerscale=4, ncol=z.shape[1] + 1, loc="lower right", framealpha=0.85)
    top.set_ylabel(r"$\nu/\sqrt{S}$", fontsize=9)
    test = rec["test"]
    top.set_title(f"mean (ν/σ)² = {test['mean_nis']:.3g}, {test['level']:.0%} band [{test['band'][0]:.3g}, "
                  f"{test['band'][1]:.3g}]: {test['verdict'].split(' (')[0]}", fontsize=8)
    dt = float(rec["time_s"][1] - rec["time_s"][0]) if len(rec["time_s"]) > 1 else 1.0
    W = max(1, int(round(MOVED_WINDOW_S / dt)))
    q = np.nan_to_num(z[1:] ** 2).sum(axis=1)
    if len(q) >= W:
        c = np.concatenate([[0.0], np.cumsum(q)])
        m = z.shape[1]
        bottom.plot(t[1:][W - 1:], (c[W:] - c[:-W]) / (W * m), color=COLORS["mean"], lw=0.9,
                    label=f"χ²/dof, {MOVED_WINDOW_S:g} s window")
        from scipy.stats import chi2

        bound = chi2.ppf(1 - MOVED_ALPHA / max(1, len(q) // W), W * m) / (W * m)
        bottom.axhline(bound, color=COLORS["theory"], lw=0.9, ls="--", label="bound (moved above it)")
    per = 60.0 if rec["time_s"][-1] > MINUTES_ABOVE_S else 1.0          # the time axis' unit (_time_axis)
    for t0, t1, *_ in rec["moved"]:
        bottom.axvspan(t0 / per, t1 / per, color=COLORS["theory"], alpha=0.2, lw=0)
    bottom.axhline(1.0, color=COLORS["band"], lw=0.8, label="1: innovations as S predicts")
    bottom.legend(fontsize=7, ncol=3, loc="upper right", frameon=False)
    bottom.set_yscale("log")
    log_axis(bottom)
    bottom.grid(True, which="both", lw=0.3, alpha=0.5)
    bottom.set_ylabel(f"χ²/dof over {MOVED_WINDOW_S:g} s", fontsize=9)
    bottom.set_xlabel(t_label, fontsize=9)
    bottom.set_xlim(t[0], t[-1])
    fig.suptitle(f"innovations (recorded data): ν/√S and the sliding-window χ² test (dashed: its bound; "
                 f"shaded: moved)\n{rec['name']}: {rec['kind'].upper()}, {rec['input']}", fontsize=9, y=0.985)
    return fig
