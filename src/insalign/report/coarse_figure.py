"""The report's base-motion figure: TRIAD against the inertial-frame alignment by window length
(:func:`insalign.analysis.coarse_windows.compare_coarse`)."""

from __future__ import annotations

import numpy as np

from insalign.analysis.coarse_windows import CoarseComparison
from insalign.core.units import DEG
from insalign.report.plots import SERIES, new_figure


def coarse_window_figure(c: CoarseComparison, title: str):
    """RMS heading and tilt error at the window's end against the window, both methods (log axes)."""
    fig = new_figure(4.2)
    axes = fig.subplots(1, 2, gridspec_kw={"left": 0.1, "right": 0.98, "top": 0.84, "bottom": 0.3, "wspace": 0.3})
    w = np.asarray(c.windows_s)
    for ax, what, tr, inert in ((axes[0], "heading |ψ_D|", c.triad_heading_rad, c.inertial_heading_rad),
                                (axes[1], "tilt |ψ_N, ψ_E|", c.triad_tilt_rad, c.inertial_tilt_rad)):
        ax.loglog(w, tr / DEG, "o-", color=SERIES[2], lw=1.1, label="TRIAD (window means)")
        ax.loglog(w, inert / DEG, "s-", color=SERIES[1], lw=1.1, label="inertial frame (integrated increments)")
        ax.set_xlabel("window [s]", fontsize=9)
        ax.set_ylabel(f"RMS {what} [deg]", fontsize=9)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=8)
    fig.suptitle(f"{title}: coarse-alignment error at the window's end, RMS over {c.runs} runs", fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    return fig
