"""Where the innovations of a recorded log say the vehicle moved (``align process`` warns).

Under the filter's model the normalised innovations ``ν/√S`` of a log at rest are white and
standard normal: a window whose sum of ``(ν/σ)²`` exceeds its χ² bound is motion (or data that
leave the model). The pipeline (:mod:`insalign.engine.process`) runs it before it writes the
file; :mod:`insalign.analysis.innovations` and the plots read the same numbers back.
"""

from __future__ import annotations

import numpy as np

#: Sliding window of the "vehicle moved" test, s, and its false-alarm probability per log.
MOVED_WINDOW_S = 10.0
MOVED_ALPHA = 1e-3


def normalised_innovations(innovation: np.ndarray, innovation_sigma: np.ndarray) -> np.ndarray:
    """ν/√S (K, m) per record and component; NaN at record 0 (no update)."""
    return np.asarray(innovation, float) / np.asarray(innovation_sigma, float)


def moved_spans(time_s: np.ndarray, innovation: np.ndarray, innovation_sigma: np.ndarray,
                window_s: float = MOVED_WINDOW_S, alpha: float = MOVED_ALPHA) -> list[tuple]:
    """Where the vehicle seems to have moved: sliding windows of ``window_s`` whose sum of
    ``(ν/σ)²`` exceeds its χ²(W m) bound at ``alpha`` shared (Bonferroni) over the log's
    disjoint windows. Returns merged spans ``(t0, t1, largest window χ²/dof, bound/dof)``, s."""
    z2 = normalised_innovations(innovation, innovation_sigma)[1:] ** 2
    t = np.asarray(time_s)[1:]
    if len(t) < 2:
        return []
    dt = float(t[1] - t[0])
    W = max(1, int(round(window_s / dt)))
    if len(t) < W:
        W = len(t)
    m = z2.shape[1]
    q = np.nan_to_num(z2, nan=0.0).sum(axis=1)
    c = np.concatenate([[0.0], np.cumsum(q)])
    win = c[W:] - c[:-W]                                   # window ending at record i + W − 1
    n_windows = max(1, len(t) // W)
    from scipy.stats import chi2  # here, not at the top: scipy.stats adds ≈ 0.5 s to every command's start

    bound = float(chi2.ppf(1.0 - alpha / n_windows, W * m))
    hits = np.flatnonzero(win > bound)
    spans = []
    for i in hits:
        t0, t1 = float(t[i] - dt), float(t[i + W - 1])
        if spans and t0 <= spans[-1][1]:
            spans[-1] = (spans[-1][0], t1, max(spans[-1][2], float(win[i] / (W * m))), spans[-1][3])
        else:
            spans.append((t0, t1, float(win[i] / (W * m)), bound / (W * m)))
    return spans


def moved_message(path, t0: float, t1: float, ratio: float, bound: float) -> str:
    """The warning of one span; ``t0``, ``t1`` in the log's own time stamps, s."""
    return (f"{path}: the vehicle moved (or the data leave the model) between t = {t0:.6g} s and {t1:.6g} s "
            f"(log time): normalised innovation χ²/dof = {ratio:.3g} over {MOVED_WINDOW_S:g} s, "
            f"bound {bound:.3g} ({1 - MOVED_ALPHA:.1%}); the alignment assumes the vehicle at rest")


def innovation_scale(time_s: np.ndarray, innovation: np.ndarray, innovation_sigma: np.ndarray,
                     window_s: float = MOVED_WINDOW_S) -> tuple[float, float]:
    """How far R is from what the whole record shows: the *median* over its disjoint windows of
    ``window_s`` of the mean ``(ν/σ)²``, and the upper end of one window's 99 % band under the
    model (χ²(W m)/(W m)). The median: a rocking base lifts every window, a brief push only a few
    (that one is motion to report, :func:`moved_spans`, not noise to put in R)."""
    z = normalised_innovations(innovation, innovation_sigma)[1:]
    ok = np.all(np.isfinite(z), axis=1)
    z = z[ok]
    if not z.size:
        return 1.0, 1.0
    t = np.asarray(time_s)[1:][ok]
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    W = int(min(len(z), max(1, round(window_s / dt))))
    k = len(z) // W
    means = (z[:k * W] ** 2).reshape(k, W, -1).mean(axis=(1, 2))
    dof = W * z.shape[1]
    from scipy.stats import chi2

    return float(np.median(means)), float(chi2.ppf(0.995, dof) / dof)


def correlation_factor(innovation: np.ndarray, innovation_sigma: np.ndarray, max_lag: int = 250) -> float:
    """``1 + 2 Σ ρ_k`` of the normalised innovations (lags 1… until ρ first drops below 0, at most
    ``max_lag``; mean over components): how much more a white-noise R must be to carry a
    correlated disturbance's low-frequency power (the long-run variance over the variance)."""
    z = normalised_innovations(innovation, innovation_sigma)[1:]
    z = z[np.all(np.isfinite(z), axis=1)]
    if len(z) < 4:
        return 1.0
    z = z - z.mean(axis=0)
    var = (z * z).mean(axis=0)
    out = []
    for c in range(z.shape[1]):
        if var[c] <= 0:
            continue
        total = 0.0
        for k in range(1, min(max_lag, len(z) - 1)):
            rho = float(np.mean(z[k:, c] * z[:-k, c]) / var[c])
            if rho <= 0:
                break
            total += rho
        out.append(1.0 + 2.0 * total)
    return float(np.mean(out)) if out else 1.0
