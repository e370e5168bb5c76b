"""Profile-χ² upper bounds of the noise terms of an Allan-variance fit (:mod:`insalign.analysis.allan`):
the 95 % upper bound of an unresolved term's squared amplitude, with every other term re-fitted
(non-negative) and the Gauss–Markov correlation time free over a grid.

**Why a profile.** The fit's linearised σ of a term, and the Allan deviation's envelope of a bump,
are taken at the fitted τ_c. When the record holds few correlation times, or the bump is near the
white or random-walk floor, the χ² surface in (σ_GM², τ_c) is banana-shaped: a larger σ_GM fits
nearly as well at another τ_c, with less white noise or random walk beside it. Taken at a τ_c
fitted low, the smaller of those two bounds covered the truth on 21–28 of 33 navigation-preset
logs (issue 36).

**The profile.** For a trial value v of the term's squared amplitude, the weighted χ²
``Q(v) = min Σ w_i (Â_i − v b_i(τ_c) − Σ_l c_l b_il(τ_c))²`` over the other amplitudes c_l ≥ 0 and
τ_c on a grid. At each grid τ_c and each subset S of the other terms the least-squares c_S is
linear in v, and Q a parabola in v on the interval where c_S ≥ 0; the non-negative least squares
of a trial v is the least of those feasible parabolas (its solution is the least-squares one of its
own active set, and every feasible subset solution is a feasible point). So the profile is exact
on the grid, vectorised, and needs no search in v.

**The metric.** The Â are correlated (:mod:`insalign.analysis.allan_covariance`) and the weights
are 1/Var Â_i only: the weighted χ² overstates what the points know. Near the optimum its profile
is ``(v − v̂)²/(H⁻¹)_kk`` (H = XᵀWX), while the estimator's variance is the sandwich
``S_kk = (H⁻¹ XᵀWCWX H⁻¹)_kk``: each parabola is scaled by ``κ = (H⁻¹)_kk/S_kk`` of its own columns
and τ_c (the adjusted profile of misspecified likelihoods, Chandler & Bate 2007, Biometrika 94:167),
so that the bound is the sandwich one, ``v̂ + 1.645 √S_kk``, where the surface is a paraboloid, and
follows the banana where it is not. The bound is the largest v with
``κ (Q(v) − Q_min) ≤ 2.706`` (the one-sided 95 % point of χ²(1)), Q_min the least χ² of the same
model with v ≥ 0.
"""

from __future__ import annotations

import itertools

import numpy as np

#: the one-sided 95 % point of χ²(1) (1.6449²)
DELTA_95 = 2.705543454095404


def profile_bounds(y: np.ndarray, w: np.ndarray, C: np.ndarray, bases: np.ndarray, terms: np.ndarray,
                   bound: list[int], delta: float = DELTA_95) -> np.ndarray:
    """Profile-χ² upper bounds of the squared amplitudes ``bound`` (module docstring).

    Parameters
    ----------
    y : numpy.ndarray
        (n,) measured Allan variances (rate unit²).
    w : numpy.ndarray
        (n,) weights of the fit, 1/rate unit⁴.
    C : numpy.ndarray
        (n, n) modelled covariance of the ``y`` (rate unit⁴).
    bases : numpy.ndarray
        (J, n, p) Allan variance of each term at unit squared amplitude, one slice per τ_c of the
        grid (only the Gauss–Markov column changes).
    terms : numpy.ndarray
        (p,) bool: the terms of the model (the bounded term is added to them).
    bound : list of int
        Indices of the terms to bound.
    delta : float
        The calibrated Δχ² of the bound (2.706: one-sided 95 %).

    Returns
    -------
    numpy.ndarray
        (len bound,) upper bounds of the squared amplitudes (∞ when the data do not bound it).
    """
    sw = np.sqrt(w)
    yw = y * sw
    Cw = C * np.outer(sw, sw)
    Bw = bases * sw[None, :, None]
    out = np.empty(len(bound))
    for i, k in enumerate(bound):
        others = [j for j in np.flatnonzero(terms) if j != k]
        b = Bw[:, :, k]                                                   # (J, n)
        pieces = [_pieces(yw, b, Bw[:, :, list(S)], Cw)
                  for r in range(len(others) + 1) for S in itertools.combinations(others, r)]
        qv, vstar, q2, lo, hi, kappa = (np.concatenate([p[j] for p in pieces]) for j in range(6))
        # Q(v) = qv + q2 (v − v*)² on [lo, hi]; its least value there (the vertex clipped)
        ok = lo <= hi
        v_least = np.clip(vstar, lo, np.where(ok, hi, lo))
        q_least = np.where(ok, qv + q2 * (v_least - vstar) ** 2, np.inf)
        q_min = float(np.min(q_least))
        # the largest v of each piece with κ (Q − Q_min) ≤ Δ: the upper root of its parabola, inside
        # its interval (a parabola with no curvature: the data do not see the term at that τ_c)
        room = q_min + delta / kappa - qv
        with np.errstate(divide="ignore", invalid="ignore"):
            half = np.where(q2 > 0, np.sqrt(np.maximum(room, 0.0) / q2), np.inf)
        upper, lower = vstar + half, vstar - half
        reach = ok & (room >= 0) & (upper >= lo) & (lower <= hi)
        out[i] = max(0.0, float(np.max(np.where(reach, np.minimum(upper, hi), -np.inf), initial=0.0)))
    return out


def _pieces(yw: np.ndarray, b: np.ndarray, X: np.ndarray, Cw: np.ndarray):
    """The parabolas ``Q(v) = qv + q2 (v − v*)²`` of the least squares with the columns X (J, n, s)
    beside v·b (J, n), their intervals [lo, hi] of v ≥ 0 where every coefficient is ≥ 0, and
    κ = (H⁻¹)_vv / S_vv of the columns [X, b] (all weighted)."""
    J, n = b.shape
    s = X.shape[2]
    if s:
        Xs = X / np.where((nx := np.linalg.norm(X, axis=1)) > 0, nx, 1.0)[:, None, :]
        P = np.linalg.pinv(Xs, rcond=1e-12)                               # (J, s, n)
        c0 = P @ yw                                                       # (J, s): c = c0 − v c1 (scaled)
        c1 = np.einsum("jsn,jn->js", P, b)
        r0 = yw - np.einsum("jns,js->jn", Xs, c0)
        rb = b - np.einsum("jns,js->jn", Xs, c1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = c0 / c1
        hi = np.min(np.where(c1 > 0, ratio, np.inf), axis=1)
        lo = np.maximum(np.max(np.where(c1 < 0, ratio, -np.inf), axis=1), 0.0)
        hi = np.where(np.any((c1 == 0) & (c0 < 0), axis=1), -1.0, hi)
    else:
        r0, rb = np.broadcast_to(yw, b.shape), b
        lo, hi = np.zeros(J), np.full(J, np.inf)
    q2 = np.sum(rb * rb, axis=1)
    # a column the others span (to rounding) has no curvature of its own
    q2 = np.where(q2 > 1e-20 * np.sum(b * b, axis=1), q2, 0.0)
    vstar = np.where(q2 > 0, np.sum(r0 * rb, axis=1) / np.where(q2 > 0, q2, 1.0), 0.0)
    res = r0 - vstar[:, None] * rb
    qv = np.sum(res * res, axis=1)
    # κ of the columns [X, b]: the naive variance of v over the sandwich one
    F = np.concatenate([X, b[:, :, None]], axis=2)
    Pf = np.linalg.pinv(F / np.where((nf := np.linalg.norm(F, axis=1)) > 0, nf, 1.0)[:, None, :], rcond=1e-12)
    naive = np.sum(Pf[:, -1, :] ** 2, axis=1)
    sandwich = np.einsum("jn,nm,jm->j", Pf[:, -1, :], Cw, Pf[:, -1, :])
    kappa = np.where(sandwich > 0, naive / np.where(sandwich > 0, sandwich, 1.0), 1.0)
    return qv, vstar, q2, lo, hi, kappa
