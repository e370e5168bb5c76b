"""The text of the analysis: what ``align summary`` and ``align run`` print and the first
paragraph of each experiment in the report.

Made from the plain-data summary of :func:`insalign.analysis.summary.summarize` (SI) in the
engineer units of :func:`insalign.analysis.consistency.display_unit`: the intro paragraph
(``summary_intro.j2``, rendered by :mod:`insalign.report.render`), the rich table of the
per-state statistics, the ANEES and subspace lines, the short table after ``align run``
(:func:`print_final_summary`) and the σ / correlation table of a covariance
(:func:`print_covariance`, ``align run --explain-p0``).
"""

from __future__ import annotations

import numpy as np
from rich import box
from rich.console import Console
from rich.table import Table

from insalign.analysis.consistency import display_unit
from insalign.analysis.results import file_layout
from insalign.analysis.summary import final_rows, summary_layout
from insalign.core.states import LAYOUT, StateLayout
from insalign.core.text import plural, print_table
from insalign.io.store import aiding_names, open_results
from insalign.report.render import Tree, render


def summary_context(summary: dict, key_prefix: str = "", layout: StateLayout | None = None) -> dict:
    """The data of the ``summary_intro.j2`` paragraph: the summary as a traced tree, the
    misalignment unit its numbers are shown in and the state labels."""
    layout = summary_layout(summary) if layout is None else layout
    psi = summary.get("psi_offset")
    big = max((abs(v) for v in (psi["minus_psi_ss"] + [x for x in psi["final_mean_error"] if x is not None])),
              default=0.0) if psi else 0.0
    return {"s": Tree(summary, key_prefix), "psi_unit": display_unit("misalignment", big)[0],
            "labels": dict(zip(layout.names, layout.labels, strict=True))}


def intro_text(summary: dict) -> str:
    """The first paragraph of ``align summary``: the experiment type and the verdicts that apply."""
    return render("summary_intro.j2", None, **summary_context(summary)).strip()


def summary_table(summary: dict, layout: StateLayout | None = None):
    """A rich Table of a summary (:func:`insalign.analysis.summary.summarize`) in engineer units, by group."""
    s = summary
    layout = summary_layout(summary) if layout is None else layout
    rlo, rhi = s["rule"]["rms_ratio_band99"]
    caption = (f"mean, std (across runs), σ (filter, posterior) at the last record. RMS/σ: RMS over runs of e/σ, "
               f"99 % band [{rlo:.2f}, {rhi:.2f}]. μ≈0: |mean| ≤ 3σ/√N. in ±3σ: all runs and records, expected "
               f"{100 * s['rule']['inside_3sigma_expected']:.2f} %, optimistic below "
               f"{100 * s['rule']['inside_3sigma_min']:.1f} %. NEES ok: share of records whose per-state ANEES "
               f"lies in its 95 % χ² band (√diag P only).")
    if not s["experiment"]["per_state_verdicts_apply"]:
        caption += " Fixed truth: the bands assume independent draws of the truth (see above)."
    t = Table(caption=caption, caption_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    cols = ("state", "mean", "std", "σ", "std/σ", "RMS/σ", "μ≈0", "in ±3σ", "NEES ok", "verdict")
    for c in cols:
        t.add_column(c, justify="left" if c in ("state", "verdict") else "right", no_wrap=True)
    states = s["states"]
    for gname, sl in layout.slices:
        block = states[sl]
        big = max((abs(v) for r in block for v in (r["final_mean_error"], r["final_std_across_runs"],
                                                    r["final_sigma_post_mean"]) if v is not None), default=0.0)
        label, k = display_unit(gname, big, layout)
        t.add_row(f"[bold]{layout.group(gname).title}[/] ({label})", end_section=False)
        for j, r in enumerate(block):
            style = {"optimistic": "red", "pessimistic": "yellow"}.get(r["verdict"], "green")
            t.add_row("  " + r["state"], _fmt(r["final_mean_error"], k, "+.3g"), _fmt(r["final_std_across_runs"], k),
                      _fmt(r["final_sigma_post_mean"], k), _fmt(r["spread_ratio"], 1, ".2f"),
                      _fmt(r["rms_ratio"], 1, ".2f"), "yes" if r["mean_within_3sigma_sqrtN"] else "no",
                      _fmt(r["inside_3sigma_fraction"], 100, ".2f") + " %",
                      _fmt(r["nees_fraction_in_band"], 100, ".0f") + " %", f"[{style}]{r['verdict']}[/]",
                      end_section=j == len(block) - 1)
    return t


def _fmt(v, k, spec=".3g") -> str:
    return "—" if v is None else format(v * k, spec)


def _band_text(d: dict) -> str:
    lo, hi = d["band95"]
    return f"95 % band [{lo:.3g}, {hi:.3g}]"


def anees_lines(summary: dict, layout: StateLayout | None = None) -> list[str]:
    """One line per ANEES (all states, the honest groups, then per group): final value, band, time share inside."""
    layout = summary_layout(summary) if layout is None else layout
    out = []
    n = summary["anees"]["n_states"]
    both = [("full P", summary["anees"])] if summary["anees"]["method"].startswith("full") else []
    for label, a in [*both, ("diagonal", summary["anees_diagonal"])]:
        out.append(f"ANEES ({n} states, {label}): final {a['final']:.3g}, mean {a['mean']:.3g}, "
                   f"95 % band [{a['band95'][0]:.2f}, {a['band95'][1]:.2f}], "
                   f"inside {100 * a['fraction_in_band']:.0f} % of records")
    nv = summary.get("anees_without_velocity")
    if nv is not None:
        line = (f"ANEES without velocity ({summary['experiment']['honest_symbols']}, {nv['dimension']} states, "
                f"full P): final {nv['anees']:.3g}" + (f", mean {nv['mean']:.3g}" if nv.get("mean") is not None else "")
                + f", 95 % band [{nv['band95_independent_runs'][0]:.2f}, {nv['band95_independent_runs'][1]:.2f}] for "
                f"{plural(summary['runs_used'], 'independent draw')}"
                + (f" (inside {100 * nv['fraction_in_band_independent_runs']:.0f} % of records)"
                   if nv.get("fraction_in_band_independent_runs") is not None else ""))
        if nv["draws"] != summary["runs_used"]:
            line += (f", [{nv['band95'][0]:.2f}, {nv['band95'][1]:.2f}] for one, fixed truth"
                     + (f" (inside {100 * nv['fraction_in_band']:.0f} %)" if nv.get("fraction_in_band") is not None
                        else ""))
        out.append(line + f" → {nv['verdict']}")
    for g, d in summary["groups"].items():
        out.append(f"  {layout.group(g).title:<20} (n = {d['n_states']}): final {d['final']:.3g}, "
                   f"mean {d['mean']:.3g}, band [{d['band95'][0]:.2f}, {d['band95'][1]:.2f}]: "
                   f"inside {100 * d['fraction_in_band']:.0f} %, below {100 * d['fraction_below_band']:.0f} %, "
                   f"above {100 * d['fraction_above_band']:.0f} % of records")
    return out


def subspace_lines(summary: dict) -> list[str]:
    sub = summary.get("subspaces")
    if not sub or "error" in sub:
        return []
    out = []
    for label in ("observable", "observable_without_velocity", "unobservable"):
        if label not in sub:
            continue
        d = sub[label]
        what = {"observable": "observable subspace",
                "observable_without_velocity": f"observable subspace of {summary['experiment']['honest_symbols']}",
                "unobservable": f"unobservable subspace ({'; '.join(sub['unobservable_words'])})"}[label]
        band = f"{_band_text(d)} for {plural(d['draws'], 'draw')} of the truth"
        out.append(f"{what}: ANEES {d['anees']:.3g} (n = {d['dimension']}), {band} → {d['verdict']}")
    return out


def print_summary(summary: dict, console=None, layout: StateLayout | None = None) -> None:
    """The first paragraph (experiment type, verdicts that apply), the table, the ANEES lines."""
    layout = summary_layout(summary) if layout is None else layout
    if console is None:
        console = Console()
        if not console.is_terminal:            # piped: do not squeeze the table into 80 columns
            console = Console(width=120)
    # the prose lines are not cut at a width: the terminal wraps them, a pipe gets whole lines
    console.print(intro_text(summary), markup=False, highlight=False, soft_wrap=True)
    print_table(summary_table(summary, layout), console)
    for line in anees_lines(summary, layout) + subspace_lines(summary):
        console.print(line, markup=False, highlight=False, soft_wrap=True)
    if summary["partial"]:
        console.print(f"note: {summary['runs_used']} of {summary['runs_planned']} planned runs finished; "
                      "statistics use the finished runs only", highlight=False)


def print_final_summary(path) -> None:
    """Short table: final mean error, MC spread and filter σ per state, in engineer units."""
    with open_results(path) as f:
        layout = file_layout(f)
        rows = final_rows(f)
        t_end = float(f["time_s"][-1])
        n_runs = int(f["stats"].attrs["n_runs"])
        title = (f"{f.attrs['name']}: {f.attrs['filter_kind'].upper()}, {plural(n_runs, 'run')}, "
                 f"magnetometer {'on' if 'magnetometer' in aiding_names(f) else 'off'} — posterior at t = {t_end:g} s")
    table = Table(title=title)
    for col in ("state", "mean error", "MC std", "filter σ", "unit"):
        table.add_column(col, justify="right" if col != "state" else "left")
    for name, sl in layout.slices:
        block = rows[sl]
        label, k = display_unit(name, max(max(abs(r["sigma"]), abs(r["std"])) for r in block), layout)
        for r in block:
            table.add_row(r["state"], f"{r['mean'] * k:+.4g}", f"{r['std'] * k:.4g}", f"{r['sigma'] * k:.4g}", label)
    print_table(table)


def print_covariance(P, title: str = "covariance", layout: StateLayout = LAYOUT) -> None:
    """σ per state and the correlation matrix of a covariance (n×n), in the units of every other
    table (each group's magnitude-chosen :func:`display_unit`: arcmin for a misalignment of 0.1°)."""
    P = np.asarray(P, dtype=float)
    sig = np.sqrt(np.diag(P))
    corr = P / np.outer(np.where(sig > 0, sig, 1), np.where(sig > 0, sig, 1))
    table = Table(title=title)
    table.add_column("state")
    table.add_column("σ", justify="right")
    for n in layout.names:
        table.add_column(n, justify="right")
    for i, n in enumerate(layout.names):
        g = layout.group_of(i)
        label, k = display_unit(g.name, float(sig[layout.slice(g)].max()), layout)
        cells = [f"{corr[i, j]:+.2f}" if i != j and abs(corr[i, j]) >= 0.005 else ("1" if i == j else "")
                 for j in range(layout.n)]
        table.add_row(n, f"{sig[i] * k:.3g} {label}", *cells)
    print_table(table, Console(width=170))
