"""What ``align design`` shows: the ranked table and the figure (σ against time, time to target
against latitude). The numbers come from :mod:`insalign.engine.design`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from insalign.core import units
from insalign.engine.design import HEADING_LIMIT_DEG, Design
from insalign.report.plots import log_axis, new_figure, save

#: line style per procedure (colour: per IMU); two-position: one dash pattern per switch time
STYLES = {"static": "-", "magnetometer": ":"}
TWO_POSITION_STYLES = ("--", "-.", (0, (6, 2, 1, 2, 1, 2)), (0, (10, 3)), (0, (1, 1)))


def styles(design: Design) -> dict[str, object]:
    """Line style per procedure label."""
    out, k = {}, 0
    for v in design.space.variants:
        if v.procedure == "two-position":
            out[v.label] = TWO_POSITION_STYLES[k % len(TWO_POSITION_STYLES)]
            k += 1
        else:
            out[v.label] = STYLES[v.procedure]
    return out


def time_text(seconds: float | None) -> str:
    """``42.3 s``, ``12.5 min``, ``never``."""
    if seconds is None:
        return "never"
    return f"{seconds:.3g} s" if seconds < 120 else f"{seconds / 60:.3g} min"


def print_design(design: Design) -> None:
    """The cases ranked by time to target, with σ at the end of the budget and why not (the
    full sentences and the notes below the table)."""
    import sys

    from rich.console import Console
    from rich.table import Table

    s = design.space
    targets = ", ".join(f"{t.quantity} σ ≤ {t.shown}" for t in s.targets)
    table = Table(title=f"align design: {targets} within T = {s.max_time_s:g} s ({design.scenario_name}; times after "
                        f"the {design.triad_window_s:g} s TRIAD window)")
    for col, just in (("#", "right"), ("IMU", "left"), ("lat", "right"), ("procedure", "left"),
                      ("time to target", "right"), ("step", "right"), ("heading σ(T)", "right"),
                      ("tilt σ(T)", "right"), ("why not", "left")):
        table.add_column(col, justify=just, no_wrap=col != "why not")
    notes: dict[str, int] = {}
    for c in design.ranked():
        end = c.sigma_end
        why = c.short
        note = c.extra.get("note")
        if note:
            why = f"{why} [{notes.setdefault(note, len(notes) + 1)}]".strip()
        if c.p0_meets:                       # a time measured from a hand-typed P(0) would mean nothing
            why = f"{why} [{notes.setdefault(c.p0_text(), len(notes) + 1)}]".strip()
        table.add_row(str(c.rank), c.imu, f"{c.latitude_deg:g}°", c.label or c.procedure,
                      "P(0) meets it" if c.met_by_p0 else time_text(c.time_s),
                      "—" if c.step is None or c.met_by_p0 else str(c.step),
                      f"{end['heading_deg']:.3g}°" if end else "—", f"{end['tilt_arcmin']:.3g}′" if end else "—", why)
    table.caption = ("heading σ = σ(ψ_D), tilt σ = √((σ_N² + σ_E²)/2): posterior, linearised at the true attitude; "
                     "time to target: from then on every target holds to T")
    console = Console() if sys.stdout.isatty() else Console(width=150)
    console.print(table)
    for text, i in notes.items():
        console.print(f"[{i}] {text}")


def _shown_latitude(design: Design) -> float:
    """The scenario's own latitude if it is searched, else the first one."""
    lats = design.space.latitudes_deg
    return design.scenario_latitude_deg if design.scenario_latitude_deg in lats else lats[0]


def design_figure(design: Design, path: Path, dpi: int = 110) -> Path:
    """σ(heading) and σ(tilt) against time at one latitude (one colour per IMU, one line style per
    procedure, the targets dashed red, each time to target marked), and time to target against
    latitude. PNG, PDF or SVG by the suffix."""
    s = design.space
    lat = _shown_latitude(design)
    fig = new_figure(9.0)
    ax_h = fig.add_axes((0.10, 0.58, 0.38, 0.36))
    ax_t = fig.add_axes((0.60, 0.58, 0.38, 0.36))
    ax_l = fig.add_axes((0.10, 0.08, 0.60, 0.38))
    colours = {imu.label: f"C{i % 10}" for i, imu in enumerate(s.imus)}
    ls = styles(design)
    heading_t = next((t for t in s.targets if t.quantity == "heading"), None)
    tilt_t = next((t for t in s.targets if t.quantity == "tilt"), None)
    curves_h, curves_t = [], []
    for c in design.cases:
        if c.latitude_deg != lat or c.t_plot is None:
            continue
        t = np.maximum(c.t_plot, design.step_dt_s)                  # step 0 (P(0)) at the first step on a log axis
        h, tl = c.heading_plot / units.DEG, c.tilt_plot / units.ARCMIN
        kw = {"color": colours[c.imu], "ls": ls[c.label], "lw": 1.2}
        ax_h.plot(t, h, label=f"{c.imu}, {c.label}", **kw)
        ax_t.plot(t, tl, **kw)
        curves_h.append(h)
        curves_t.append(tl)
        for ax, tg in ((ax_h, heading_t), (ax_t, tilt_t)):      # where each target is met for good
            hit = c.per_target.get(tg.name) if tg is not None else None
            if hit is not None and tg.name not in c.p0_meets:
                yv = tg.si / (units.DEG if tg.quantity == "heading" else units.ARCMIN)
                ax.plot([max(hit["time_s"], design.step_dt_s)], [yv], "o", ms=5, mfc="none", color=colours[c.imu])
    for ax, tg, curves, unit, name in ((ax_h, heading_t, curves_h, "°", "heading"),
                                       (ax_t, tilt_t, curves_t, "′", "tilt")):
        ax.set_xscale("log")
        values = np.concatenate(curves) if curves else None
        if tg is not None:
            v = tg.si / (units.DEG if name == "heading" else units.ARCMIN)
            ax.axhline(v, color="red", ls="--", lw=1.0)
            values = np.r_[values, v] if values is not None else np.array([v])
        if name == "heading" and values is not None:               # beyond the small-angle model: a grey band
            values = np.minimum(values, 2 * HEADING_LIMIT_DEG)
        log_axis(ax, values)
        if name == "heading" and values is not None and values.max() > HEADING_LIMIT_DEG:
            top = ax.get_ylim()[1]
            ax.axhspan(HEADING_LIMIT_DEG, top, color="0.88", zorder=0)
            ax.text(ax.get_xlim()[0], HEADING_LIMIT_DEG, f" no gyrocompassing (> {HEADING_LIMIT_DEG:g}°)",
                    fontsize=6, va="bottom")
        ax.set_xlabel("time after the TRIAD window [s]", fontsize=8)
        ax.set_ylabel(f"{name} σ [{unit}]", fontsize=8)
        ax.set_title(f"{name} σ at latitude {lat:g}°" + (f" (target {tg.shown})" if tg else ""), fontsize=9)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=7)
    # time to target against latitude; "never" at the top of the axis
    top = s.max_time_s * 2.0
    span = max(s.latitudes_deg) - min(s.latitudes_deg) or 10.0
    for i, imu in enumerate(s.imus):
        dx = (i - (len(s.imus) - 1) / 2) * 0.012 * span              # the "never" marks of the IMUs side by side
        for proc in (v.label for v in s.variants):
            rows = sorted((c for c in design.cases if c.imu == imu.label and c.label == proc),
                          key=lambda c: c.latitude_deg)
            x = [c.latitude_deg for c in rows]
            y = [max(c.time_s, design.step_dt_s) if c.met and not c.met_by_p0 else np.nan for c in rows]
            kw = {"color": colours[imu.label], "ls": ls[proc]}
            ax_l.plot(x, y, marker="o", ms=4, label=f"{imu.label}, {proc}", **kw)
            nx = [c.latitude_deg for c in rows if not c.met]
            if nx:
                ax_l.plot(np.add(nx, dx), [top] * len(nx), marker="v", ls="none", ms=5, color=colours[imu.label])
    ax_l.set_yscale("log")
    ax_l.axhline(s.max_time_s, color="0.4", lw=0.8)
    ax_l.text(ax_l.get_xlim()[0], top, " never (▼)", fontsize=7, va="bottom")
    ax_l.set_xlabel("latitude [°]", fontsize=8)
    ax_l.set_ylabel("time to target [s]", fontsize=8)
    ax_l.set_title(f"time to every target (budget {s.max_time_s:g} s, grey line; ○ above: each target met)",
                   fontsize=9)
    ax_l.grid(True, which="both", lw=0.3, alpha=0.5)
    ax_l.tick_params(labelsize=7)
    ax_l.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fmt = path.suffix.lstrip(".").lower() or "png"
    return save(fig, path, dpi, fmt)
