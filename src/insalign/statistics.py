"""Statistics of Monte Carlo errors across runs (shared by the store, summaries and plots)."""

from __future__ import annotations

import numpy as np


def across_run_moments(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (ddof = 1; 0 for one run) over the leading run axis."""
    n = block.shape[0]
    if n == 0:
        nan = np.full(block.shape[1:], np.nan)
        return nan, nan
    mean = block.mean(axis=0)
    std = block.std(axis=0, ddof=1) if n > 1 else np.zeros(block.shape[1:])
    return mean, std


GROUPS = (("velocity", slice(0, 3)), ("misalignment", slice(3, 6)),
          ("accel_bias", slice(6, 9)), ("gyro_drift", slice(9, 12)))


def final_rows(f) -> list[dict]:
    """Per state at the last record: mean error, its spread across runs, mean posterior σ (SI)."""
    from insalign import STATE_NAMES

    g = f["stats"]
    mean, std, sig = g["error_post_mean"][-1], g["error_post_std"][-1], g["sigma_post_mean"][-1]
    return [{"state": STATE_NAMES[i], "mean": float(mean[i]), "std": float(std[i]),
             "sigma": float(sig[i])} for i in range(12)]


def print_final_summary(path) -> None:
    """Short table: final mean error, MC spread and filter σ per state, in engineer units."""
    from rich.console import Console
    from rich.table import Table

    from . import units
    from .store import open_results

    with open_results(path) as f:
        rows = final_rows(f)
        t_end = float(f["time_s"][-1])
        title = (f"{f.attrs['name']}: {f.attrs['filter_kind'].upper()}, {f['stats'].attrs['n_runs']} runs, "
                 f"magnetometer {'on' if f.attrs['magnetometer'] else 'off'} — posterior at t = {t_end:g} s")
    table = Table(title=title)
    for col in ("state", "mean error", "MC std", "filter σ", "unit"):
        table.add_column(col, justify="right" if col != "state" else "left")
    for name, sl in GROUPS:
        block = rows[sl]
        if name == "misalignment":
            label, k = units.misalignment_unit(max(max(abs(r["sigma"]), abs(r["std"])) for r in block))
        else:
            label, k = units.DISPLAY[name]
        for r in block:
            table.add_row(r["state"], f"{r['mean'] * k:+.4g}", f"{r['std'] * k:.4g}", f"{r['sigma'] * k:.4g}", label)
    Console().print(table)
