"""The text of ``align summary`` / ``align process`` for a recording (rich tables)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from insalign.core.text import print_table


def print_recorded_summary(s: dict, console=None) -> None:
    """`align summary` / `align process` of a recording: attitude, sensor errors, innovations."""
    con = console or Console()
    truth = "error_arcmin" in s["attitude"]["roll"]
    trust = s.get("attitude_trust", "consistent")
    note = {"consistent": "", "R from the record": " — σ from R estimated from the record's innovations",
            "inconsistent": " — NOT CONSISTENT: the innovations do not fit the model, σ are optimistic"}[trust]
    t = Table(title=f"{s['name']} (recorded: {s['input']}): {s['filter_kind'].upper()} at t = {s['time_s']:g} s{note}")
    for col in ("attitude", "estimate", "σ", "σ") + (("error", "|error|/σ") if truth else ()):
        t.add_column(col, justify="left" if col == "attitude" else "right")
    for k, a in s["attitude"].items():
        extra = ((f"{a['error_arcmin']:+.3g}′", f"{abs(a['error_arcmin']) / a['sigma_arcmin']:.2f}") if truth else ())
        t.add_row(k, f"{a['value_deg']:.4f}°", f"{a['sigma_deg']:.4f}°", f"{a['sigma_arcmin']:.3g}′", *extra)
    print_table(t, con)
    t = Table(title="states (sensor errors: the total estimate)")
    for col in ("state", "estimate", "σ", "unit") + (("error", "|error|/σ") if truth else ()):
        t.add_column(col, justify="left" if col == "state" else "right")
    for r in s["states"]:
        k = r["factor"]
        extra = ()
        if truth and "error_si" in r:
            extra = (f"{r['error_si'] * k:+.4g}", f"{abs(r['error_si']) / r['sigma_si']:.2f}")
        t.add_row(r["label"], f"{r['estimate_si'] * k:+.4g}", f"{r['sigma_si'] * k:.4g}", r["unit"], *extra)
    print_table(t, con)
    inn = s["innovations"]
    con.print(f"normalised innovations: mean (ν/σ)² = {inn['mean_nis']:.4g} over {inn['records']} records × "
              f"{len(inn['rms'])} components, {inn['level']:.0%} band [{inn['band'][0]:.4g}, {inn['band'][1]:.4g}]: "
              f"{inn['verdict']}; RMS ν/σ per component " + ", ".join(f"{v:.3g}" for v in inn["rms"]))
    for m in s["moved"]:
        con.print(f"moved: t = {m['t0_s']:.6g} … {m['t1_s']:.6g} s (χ²/dof {m['chi2_per_dof']:.3g} > "
                  f"{m['bound_per_dof']:.3g})")
