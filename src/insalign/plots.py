"""Figures of a results file (``align plot``): one per state group and one consistency figure.

Rendered with the Agg canvas (no display, no pyplot state). What each figure shows, and the
choices behind it, are in ``docs/plots-and-statistics.md``. All numbers come from
:mod:`insalign.statistics`, the same code as ``align summary``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from . import statistics as st
from .states import LAYOUT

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
          "band": "tab:green", "runs": "0.55", "theory": "tab:red"}


class PlotError(ValueError):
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


def figure_names(name: str) -> list[str]:
    """File stems written by :func:`plot_results`, in order."""
    return [f"{safe_name(name)}_{g.name}" for g in LAYOUT.groups] + [f"{safe_name(name)}_consistency"]


def _time_axis(t: np.ndarray) -> tuple[np.ndarray, str]:
    return (t / 60.0, "time [min]") if t[-1] > MINUTES_ABOVE_S else (t, "time [s]")


def _new_figure(height_in: float):
    """A figure on an Agg canvas; fixed margins (a constrained layout would double the drawing time)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH_IN, height_in))
    FigureCanvasAgg(fig)
    return fig


def _style(ax) -> None:
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.tick_params(labelsize=8)
    ax.axhline(0.0, color="0.3", lw=0.5)


def _read_runs(f, rows: np.ndarray, k: int) -> np.ndarray | None:
    """Posterior errors of the first ``k`` finished runs, (k, K, n), or None."""
    if k <= 0:
        return None
    sel = [int(r) for r in rows[:k]]
    try:
        return np.asarray(f["runs/error_post"][sel, :, :])
    except OSError:
        raise st._fail(f, "cannot read runs/error_post (file truncated or corrupt)") from None


def plot_results(path: str | Path, out_dir: str | Path | None = None, formats="png,pdf", runs_shown: int = 0,
                 yscale: str = "linear", dpi: int = 150) -> tuple[list[Path], st.Analysis]:
    """Write the figures of a results file; returns the paths written and the analysis used.

    Raises :class:`insalign.store.ResultsError` for a file that is not a readable results file and
    :class:`PlotError` for bad options.
    """
    from .store import open_results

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
        recorded = f.attrs.get("mode") == "recorded"
        if recorded:                           # align process: estimates ± 3σ and innovations, no errors
            rec = _read_recorded(f)
            an = None
        elif f.attrs.get("mode") == "covariance":
            env = {"name": str(f.attrs["name"]), "kind": str(f.attrs["filter_kind"]),
                   "mag": bool(f.attrs["magnetometer"]), "time_s": f["time_s"][...],
                   "prior": f["stats/sigma_prior_mean"][...], "post": f["stats/sigma_post_mean"][...]}
            an = None
        else:
            an = st.analyse(f)
            runs = _read_runs(f, an.rows, runs_shown)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise PlotError(f"{out}: cannot create the output directory ({err.strerror or err})") from None
    if recorded:
        makers = [lambda g=g, sl=sl: _estimate_figure(rec, g, sl) for g, sl in LAYOUT.slices]
        makers.append(lambda: _innovation_figure(rec))
        stem = safe_name(rec["name"])
        stems = [f"{stem}_{g.name}" for g in LAYOUT.groups] + [f"{stem}_innovations"]
    elif an is None:                           # covariance-only file: σ envelopes, no errors
        makers = [lambda g=g, sl=sl: _envelope_figure(env, g, sl, yscale) for g, sl in LAYOUT.slices]
        stems = figure_names(env["name"])[: len(makers)]
    else:
        makers = [lambda g=g, sl=sl: _group_figure(an, g, sl, runs, yscale) for g, sl in LAYOUT.slices]
        makers.append(lambda: _consistency_figure(an))
        stems = figure_names(an.attrs["name"])
    written = []
    for stem, make in zip(stems, makers, strict=True):
        fig = make()                          # one figure at a time: memory stays that of one figure
        for ext in fmts:
            target = out / f"{stem}.{ext}"
            meta = {"CreationDate": None} if ext == "pdf" else ({"Date": None} if ext == "svg" else None)
            try:
                fig.savefig(target, dpi=dpi, format=ext, metadata=meta)
            except OSError as err:
                raise PlotError(f"{target}: cannot write ({err.strerror or err})") from None
            written.append(target)
    return written, an


def _envelope_figure(env: dict, group: str, sl: slice, yscale: str):
    """±3σ prior and posterior of a covariance-only file (``align covariance``)."""
    t, t_label = _time_axis(env["time_s"])
    prior, post = env["prior"][:, sl], env["post"][:, sl]
    unit, k = st.display_unit(group, float(np.nanmax(prior)))
    fig = _new_figure(7.0)
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"left": 0.125, "right": 0.975, "top": 0.9,
                                                        "bottom": 0.14, "hspace": 0.09})
    for j, ax in enumerate(axes):
        i = sl.start + j
        hp = ax.plot(t, 3 * prior[:, j] * k, t, -3 * prior[:, j] * k, color=COLORS["prior"], lw=2.6, alpha=0.5)
        hq = ax.plot(t, 3 * post[:, j] * k, t, -3 * post[:, j] * k, color=COLORS["post"], lw=0.9)
        if yscale == "symlog":
            ax.set_yscale("symlog", linthresh=float(np.nanmin(post[:, j][post[:, j] > 0]) * k) if np.any(post[:, j] > 0)
                          else 1.0)
        _style(ax)
        ax.set_ylabel(f"{LAYOUT.tex_labels[i]} [{unit}]", fontsize=9)
    axes[-1].set_xlabel(t_label, fontsize=9)
    axes[-1].set_xlim(t[0], t[-1])
    fig.suptitle(f"{LAYOUT.group(group).title} — filter ±3σ (covariance only, linearised at the true attitude)\n"
                 f"{env['name']}: {env['kind'].upper()}, magnetometer {'on' if env['mag'] else 'off'}",
                 fontsize=10, y=0.985)
    fig.legend([hp[0], hq[0]], [r"$\pm 3\sigma$ propagated (prior)", r"$\pm 3\sigma$ updated (posterior)"],
               loc="lower center", ncol=2, fontsize=7, frameon=False)
    return fig


def _group_figure(an: st.Analysis, group: str, sl: slice, runs: np.ndarray | None, yscale: str):
    m = an.moments
    N = an.n_runs
    t, t_label = _time_axis(an.time_s)
    sig_post, sig_prior = m["sigma_post_mean"][:, sl], m["sigma_prior_mean"][:, sl]
    mean_post, mean_prior = m["error_post_mean"][:, sl], m["error_prior_mean"][:, sl]
    big = float(np.nanmax([np.nanmax(np.abs(mean_post)), np.nanmax(sig_post), np.nanmax(sig_prior)]))
    unit, k = st.display_unit(group, big)
    theory = an.psi_ss if group == "misalignment" else None

    fig = _new_figure(7.6)
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"left": 0.125, "right": 0.975, "top": 0.905,
                                                        "bottom": 0.185, "hspace": 0.09})
    handles = {}
    for j, ax in enumerate(axes):
        i = sl.start + j
        if runs is not None:
            lines = ax.plot(t, runs[:, :, i].T * k, color=COLORS["runs"], lw=0.4, alpha=0.45)
            handles[f"{runs.shape[0]} individual runs (posterior error)"] = lines[0]
        band = 3.0 * sig_post[:, j] * k / math.sqrt(N)
        handles[r"$\pm 3\sigma/\sqrt{N}$ (band for the mean)"] = ax.fill_between(
            t, -band, band, color=COLORS["band"], alpha=0.25, lw=0)
        # prior under the posterior, wide and translucent: both stay visible where they coincide
        h = ax.plot(t, 3 * sig_prior[:, j] * k, t, -3 * sig_prior[:, j] * k, color=COLORS["prior"], lw=2.6,
                    alpha=0.5, solid_capstyle="butt")
        handles[r"$\pm 3\sigma$ propagated (prior)"] = h[0]
        h = ax.plot(t, 3 * sig_post[:, j] * k, t, -3 * sig_post[:, j] * k, color=COLORS["post"], lw=0.9)
        handles[r"$\pm 3\sigma$ updated (posterior)"] = h[0]
        handles["mean error, prior"] = ax.plot(t, mean_prior[:, j] * k, color=COLORS["prior_mean"], lw=0.7,
                                               ls=":")[0]
        handles[f"mean error over {N} runs, posterior"] = ax.plot(t, mean_post[:, j] * k, color=COLORS["mean"],
                                                                  lw=1.2)[0]
        if theory is not None:
            y = -theory[j] * k
            handles[r"theory $-\Psi_{ss}$ (mean error if $\hat{x}$ stays 0 on the unobservable direction)"] = \
                ax.axhline(y, color=COLORS["theory"], lw=1.0, ls="-.")
            ax.annotate(PSI_SS_TEX[j] + f" = {y:+.3g} {unit}", xy=(0.99, y), xycoords=("axes fraction", "data"),
                        ha="right", va="bottom", fontsize=7, color=COLORS["theory"],
                        bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 0.5})
            truth = -m["truth_mean"][:, i] * k
            handles[r"$-\bar\Psi$ (true misalignment, negated)"] = ax.plot(t, truth, color=COLORS["theory"],
                                                                          lw=0.6, ls=":")[0]
        if yscale == "symlog":
            pos = band[band > 0]
            lt = 10.0 ** math.floor(math.log10(float(pos.min()))) if pos.size else 1.0
            ax.set_yscale("symlog", linthresh=lt, linscale=1.0)
        else:
            _clip_transient(ax, t, [3 * sig_prior[:, j] * k, 3 * sig_post[:, j] * k, mean_post[:, j] * k,
                                    *(() if runs is None else runs[:, :, i] * k),
                                    *(() if theory is None else [np.full_like(t, theory[j] * k)])], unit)
        _style(ax)
        ax.set_ylabel(f"{LAYOUT.tex_labels[i]} [{unit}]", fontsize=9)
    axes[-1].set_xlabel(t_label, fontsize=9)
    axes[-1].set_xlim(t[0], t[-1])
    title = f"{LAYOUT.group(group).title} — estimation error $\\hat{{x}}-x$\n{an.describe()}"
    if an.partial:
        title += " (finished runs only)"
    fig.suptitle(title, fontsize=10, y=0.985)
    order = [lab for lab in handles]
    fig.legend([handles[lab] for lab in order], order, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=2,
               fontsize=7, frameon=False)
    if group == "misalignment" and theory is None:
        axes[0].set_title("magnetometer on: no velocity-only steady-state line", fontsize=7, loc="right")
    return fig


#: Linear y-limits ignore the first part of the record when the initial transient would
#: otherwise squeeze the steady part into a sliver (``--yscale symlog`` shows everything).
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
        ax.annotate(f"initial transient off scale (up to {full:.3g} {unit}); --yscale symlog shows it",
                    xy=(0.99, 0.02), xycoords="axes fraction", ha="right", va="bottom", fontsize=6.5,
                    color="0.35", bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1.0})
    lim = 1.12 * lim if lim > 0 else 1.0
    ax.set_ylim(-lim, lim)


def _plain_log_axis(ax) -> None:
    from matplotlib.ticker import FuncFormatter, LogLocator

    fmt = FuncFormatter(lambda v, _: f"{v:g}")
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 3.0, 5.0)))
    ax.yaxis.set_major_formatter(fmt)
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))


def _consistency_figure(an: st.Analysis):
    from matplotlib.gridspec import GridSpec

    post = an.post
    N = an.n_runs
    t, t_label = _time_axis(an.time_s)
    j0 = post.first_record
    fig = _new_figure(8.0)
    gs = GridSpec(3, 2, figure=fig, height_ratios=[1.2, 1, 1], left=0.1, right=0.975, top=0.9, bottom=0.2,
                  hspace=0.62, wspace=0.26)
    full = post.anees_full
    top = f"all {LAYOUT.n} states" + (", full-P NEES" if full is not None else "")
    panels = [(fig.add_subplot(gs[0, :]), top, post.anees if full is None else full, LAYOUT.n)]
    for n, (g, sl) in enumerate(LAYOUT.slices):
        panels.append((fig.add_subplot(gs[1 + n // 2, n % 2]), LAYOUT.group(g).title, post.anees_group(sl),
                       sl.stop - sl.start))
    if full is not None:                      # the diagonal version for comparison
        v = post.anees[j0:]
        diag_line, = panels[0][0].plot(t[j0:], np.where(v > 0, v, np.nan), color="0.45", lw=0.8, ls=":")
    for ax, label, values, n_states in panels:
        lo, hi = st.chi2_band(n_states, N)
        band = ax.axhspan(lo, hi, color=COLORS["band"], alpha=0.25, lw=0)
        exp = ax.axhline(n_states, color=COLORS["band"], lw=0.8, ls="--")
        v = values[j0:]
        line, = ax.plot(t[j0:], np.where(v > 0, v, np.nan), color=COLORS["mean"], lw=0.9)
        ax.set_yscale("log")
        _plain_log_axis(ax)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=7)
        ax.set_xlim(t[j0], t[-1])
        frac = post.fraction_in_band(values, n_states)
        ax.set_title(f"{label} (n = {n_states}): {100 * frac:.0f} % of records in band", fontsize=8)
        ax.set_xlabel(t_label, fontsize=8)
        ax.set_ylabel("ANEES", fontsize=8)
    handles = [line, band, exp]
    labels = [f"ANEES of the posterior error over {N} runs" + (" (diagonal NEES)" if full is None else ""),
              r"95 % $\chi^2$ band: $N\cdot$ANEES $\sim \chi^2(N n)$", "expected value n"]
    if full is not None:
        handles.append(diag_line)
        labels.append(f"{LAYOUT.n} states, diagonal NEES (for comparison)")
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=7, frameon=False)
    if full is None:
        caption = ("NEES from the stored σ = √diag P only: Σ (e/σ)² over the states of the panel. It equals the\n"
                   "true NEES eᵀP⁻¹e only when P is diagonal; the filter's correlations (tilt–bias, heading–drift)\n"
                   "are ignored. Record 0 (the initial condition P(0)) is not shown.")
    else:
        caption = ("Top: full NEES eᵀP⁻¹e stored per run (runs/nees_post); dotted: the diagonal Σ (e/σ)². Group\n"
                   "panels: diagonal NEES from σ = √diag P, equal to the true NEES only when P is diagonal (the\n"
                   "correlations tilt–bias, heading–drift are ignored). Record 0 (P(0)) is not shown.")
    fig.text(0.1, 0.135, caption, fontsize=7, va="top", ha="left")
    title = f"consistency — ANEES with 95 % χ² bands\n{an.describe()}"
    if an.partial:
        title += " (finished runs only)"
    fig.suptitle(title, fontsize=10, y=0.985)
    return fig


# --- recorded data (align process, mode = "recorded") ------------------------------------------

def _read_recorded(f) -> dict:
    """The single run of a ``mode = "recorded"`` file (SI), and the innovation tests of
    :mod:`insalign.recorded`."""
    from . import recorded as rc

    r = f["runs"]
    out = {"name": str(f.attrs["name"]), "kind": str(f.attrs["filter_kind"]),
           "input": str(f.attrs.get("input_path", "")), "time_s": f["time_s"][...]}
    for k in ("estimate_post", "sigma_post", "attitude_post", "attitude_sigma_post", "innovation", "innovation_sigma",
              "error_post"):
        out[k] = r[k][0] if k in r else None
    out["true_attitude"] = (np.radians([f.attrs["true_roll_deg"], f.attrs["true_pitch_deg"], f.attrs["true_yaw_deg"]])
                            if "true_roll_deg" in f.attrs else None)
    out["moved"] = rc.moved_spans(out["time_s"], out["innovation"], out["innovation_sigma"])
    out["test"] = rc.innovation_test(out["innovation"], out["innovation_sigma"])
    return out


def _estimate_figure(rec: dict, group: str, sl: slice):
    """Estimate ± 3σ of one group (misalignment: roll, pitch, heading about their final values)."""
    t, t_label = _time_axis(rec["time_s"])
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
        labels = LAYOUT.tex_labels[sl]
        truth = None
        if rec["error_post"] is not None and group != "velocity":
            truth = est[-1] - rec["error_post"][-1, sl]
    unit, k = st.display_unit(group, float(np.nanmax(np.abs(est) + 3 * sig)))
    fig = _new_figure(7.0)
    axes = fig.subplots(3, 1, sharex=True, gridspec_kw={"left": 0.14, "right": 0.975, "top": 0.9,
                                                        "bottom": 0.14, "hspace": 0.09})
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
    fig.suptitle(f"{LAYOUT.group(group).title} — {what} ± 3σ (recorded data)\n{rec['name']}: {rec['kind'].upper()}, "
                 f"{rec['input']}", fontsize=10, y=0.985)
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=7, frameon=False)
    return fig


def _innovation_figure(rec: dict):
    """Normalised innovations ν/√S per component, and their sliding-window χ² with its bound."""
    from . import recorded as rc

    t, t_label = _time_axis(rec["time_s"])
    z = rc.normalised_innovations(rec["innovation"], rec["innovation_sigma"])
    fig = _new_figure(6.5)
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"left": 0.12, "right": 0.975, "top": 0.88,
                                                                "bottom": 0.12, "hspace": 0.12})
    for c in range(z.shape[1]):
        top.plot(t, z[:, c], ".", ms=1.5, label=f"component {c}")
    for y in (-3, 3):
        top.axhline(y, color=COLORS["theory"], lw=0.8, ls="--")
    _style(top)
    top.set_ylabel(r"$\nu/\sqrt{S}$", fontsize=9)
    test = rec["test"]
    top.set_title(f"mean (ν/σ)² = {test['mean_nis']:.3g}, {test['level']:.0%} band [{test['band'][0]:.3g}, "
                  f"{test['band'][1]:.3g}]: {test['verdict'].split(' (')[0]}", fontsize=8)
    dt = float(rec["time_s"][1] - rec["time_s"][0]) if len(rec["time_s"]) > 1 else 1.0
    W = max(1, int(round(rc.MOVED_WINDOW_S / dt)))
    q = np.nan_to_num(z[1:] ** 2).sum(axis=1)
    if len(q) >= W:
        c = np.concatenate([[0.0], np.cumsum(q)])
        m = z.shape[1]
        bottom.plot(t[1:][W - 1:], (c[W:] - c[:-W]) / (W * m), color=COLORS["mean"], lw=0.9)
        from scipy.stats import chi2

        bound = chi2.ppf(1 - rc.MOVED_ALPHA / max(1, len(q) // W), W * m) / (W * m)
        bottom.axhline(bound, color=COLORS["theory"], lw=0.9, ls="--")
    per = 60.0 if rec["time_s"][-1] > MINUTES_ABOVE_S else 1.0          # the time axis' unit (_time_axis)
    for t0, t1, *_ in rec["moved"]:
        bottom.axvspan(t0 / per, t1 / per, color=COLORS["theory"], alpha=0.2, lw=0)
    bottom.axhline(1.0, color=COLORS["band"], lw=0.8)
    bottom.set_yscale("log")
    _plain_log_axis(bottom)
    bottom.grid(True, which="both", lw=0.3, alpha=0.5)
    bottom.set_ylabel(f"χ²/dof over {rc.MOVED_WINDOW_S:g} s", fontsize=9)
    bottom.set_xlabel(t_label, fontsize=9)
    bottom.set_xlim(t[0], t[-1])
    fig.suptitle(f"innovations (recorded data): ν/√S and the sliding-window χ² test (dashed: its bound; "
                 f"shaded: moved)\n{rec['name']}: {rec['kind'].upper()}, {rec['input']}", fontsize=9, y=0.985)
    return fig
