"""The covariance model of overlapping Allan-variance estimates (:mod:`insalign.analysis.allan`):
their correlations across τ and their long-record variances under a noise model, from the model's
phase spectrum (the derivation is in :mod:`insalign.analysis.allan`'s docstring)."""

from __future__ import annotations

import math

import numpy as np

#: cells of the spectral integral of the correlations
CELLS = 1200


def phase_spectrum(f: np.ndarray, dt: float, c: np.ndarray, tau_c: float) -> np.ndarray:
    """One-sample phase spectrum S_x(f) (f in cycles per sample) of the model c (squared
    amplitudes), the terms as the simulator samples them: the increments' spectrum S_Δ (white
    N²T; the AR(1) Gauss–Markov T²σ²(1 − φ²)/(1 − 2φ cos 2πf + φ²), φ = e^{−T/τ_c}; the sampled
    random walk K²T³/(4 sin² πf)) over 4 sin² πf, and quantisation Q² as white phase."""
    n2, s2, k2, q2, _r2 = np.maximum(c, 0.0)
    s4 = 4.0 * np.sin(np.pi * f) ** 2
    sd = dt * n2 + k2 * dt**3 / s4
    if math.isfinite(tau_c) and s2 > 0:
        phi = math.exp(-dt / tau_c)
        sd = sd + dt * dt * s2 * (1 - phi * phi) / (1 - 2 * phi * np.cos(2 * np.pi * f) + phi * phi)
    return sd / s4 + q2


#: a cell resolves the oscillation of sin⁴(π f m) when m × its width is below this
RESOLVED = 0.05


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(πx)/(πx) (numpy's sinc is 5× slower: it guards every element)."""
    px = np.pi * x
    px = np.where(px == 0, 1e-300, px)
    return np.sin(px) / px


def _mean_sin4(f: np.ndarray, m: np.ndarray, width: np.ndarray) -> np.ndarray:
    """sin⁴(π f m) averaged over the cells of centre f and width ``width``."""
    return (3 / 8 - 0.5 * np.cos(2 * np.pi * f * m) * _sinc(m * width)
            + 0.125 * np.cos(4 * np.pi * f * m) * _sinc(2 * m * width))


def _sin4_products(fc: np.ndarray, width: np.ndarray, ma: float, mb: np.ndarray) -> np.ndarray:
    """(len mb, cells) sin⁴(π f ma) sin⁴(π f mb) averaged over each cell, ma ≤ every mb.

    A factor whose oscillation the cell resolves is taken as it is; an unresolved one by its
    average over the cell (sin⁴u = 3/8 − ½ cos 2u + ⅛ cos 4u, each cosine times its sinc); two
    unresolved factors by the average of their product (the cosines of sums and differences)."""
    mb = mb[:, None]
    res_a, res_b = ma * width < RESOLVED, mb * width < RESOLVED
    exact_a = np.sin(np.pi * fc * ma) ** 4
    out = np.where(res_b, exact_a * np.sin(np.pi * fc * mb) ** 4, exact_a * _mean_sin4(fc, mb, width))
    j = int(np.argmax(~res_a)) if (~res_a).any() else len(fc)
    if j < len(fc):                               # both unresolved: cells j… (widths grow with f)
        f, w = fc[j:], width[j:]
        coef = (3 / 8, -1 / 2, 1 / 8)
        pair = np.full((len(mb), len(f)), coef[0] ** 2)
        for q in (1, 2):
            pair += coef[0] * coef[q] * np.cos(2 * np.pi * f * q * mb) * _sinc(q * mb * w)
        for p in (1, 2):
            pair += coef[0] * coef[p] * np.cos(2 * np.pi * f * p * ma) * _sinc(p * ma * w)
            for q in (1, 2):
                for sign in (1.0, -1.0):
                    L = p * ma + sign * q * mb
                    pair += 0.5 * coef[p] * coef[q] * np.cos(2 * np.pi * f * L) * _sinc(L * w)
        out[:, j:] = np.where(res_b[:, j:], out[:, j:], pair)
    return out


def correlation(m: np.ndarray, dt: float, c: np.ndarray, tau_c: float, n: int | None = None,
                diagonal: bool = False):
    """Correlation of the overlapping Allan-variance estimates under a model (module docstring:
    ∫ |H_m|² |H_m'|² S_x² df, long-record).

    Parameters
    ----------
    m : numpy.ndarray
        Averaging factors, samples (increasing).
    dt : float
        Sample period T, s.
    c : numpy.ndarray
        (5,) squared amplitudes N², σ_GM², K², Q², R² (SI; the ramp does not enter).
    tau_c : float
        Gauss–Markov correlation time, s (∞: none).
    n : int, optional
        Samples of the log: also return the long-record variances
        ``256 ∫_0^½ sin⁸(πfm) S_x² df / (τ⁴ (n+1−2m))`` (rate unit⁴).
    diagonal : bool
        Those variances only (no correlations).

    Returns
    -------
    numpy.ndarray or tuple
        ρ (len m, len m); (ρ, variances) with ``n``; the variances alone with ``diagonal``.
    """
    m = np.asarray(m, float)
    edges = np.geomspace(1e-3 / m.max(), 0.5, CELLS + 1)
    fc, width = 0.5 * (edges[1:] + edges[:-1]), np.diff(edges)
    sx = phase_spectrum(fc, dt, c, tau_c)
    top = sx.max()
    w = (sx / top) ** 2 * width                   # normalised: ρ is a ratio
    integral = np.zeros((len(m), len(m)))
    for a in range(len(m)):
        mb = m[a:a + 1] if diagonal else m[a:]
        integral[a, a:a + len(mb)] = _sin4_products(fc, width, m[a], mb) @ w
    var = None if n is None else 256.0 * np.diag(integral) * top**2 / ((m * dt) ** 4 * (n + 1 - 2 * m))
    if diagonal:
        return var
    integral = np.triu(integral) + np.triu(integral, 1).T
    d = np.sqrt(np.maximum(np.diag(integral), 1e-300))
    rho = np.clip(integral / np.outer(d, d), -1.0, 1.0)
    np.fill_diagonal(rho, 1.0)
    return rho if n is None else (rho, var)
