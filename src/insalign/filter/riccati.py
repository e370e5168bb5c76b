"""The covariance recursion alone, compiled: n steps of one piece-wise constant system.

:func:`insalign.engine.covariance.riccati` runs the filter's Riccati recursion with the plain
forms :func:`insalign.filter.kalman.predict` / :func:`insalign.filter.kalman.update` (about
140 µs a step in Python). A design search (``align design``) runs it for tens of scenarios over
tens of thousands of steps each, so this module holds the same two formulas as one compiled
loop over the steps of a piece (dense matrices, any n and m)::

    P⁻ = Φ P Φᵀ + Q_d
    S = H P⁻ Hᵀ + R,   K = P⁻ Hᵀ S⁻¹,   A P⁻ = P⁻ − K (H P⁻)
    P⁺ = A P⁻ − (A P⁻ Hᵀ) Kᵀ + K R Kᵀ,   P⁺ ← ½ (P⁺ + P⁺ᵀ)        (Joseph form)

in the order :func:`kalman.update` evaluates them, the exact zeros of Φ and H skipped. The
results equal the plain recursion's to rounding (sums in another order);
``tests/test_design.py`` holds them together. :func:`riccati_steps_numpy` is the plain twin.
"""

from __future__ import annotations

import math

import numpy as np

from insalign.core.jit import kernel
from insalign.filter import kalman


@kernel
def _nonzeros(A, cnt, cols, vals):
    """Row-wise sparsity of A (r, c): ``cols[i, :cnt[i]]`` and ``vals[i, :cnt[i]]`` its non-zeros."""
    for i in range(A.shape[0]):
        cnt[i] = 0
        for k in range(A.shape[1]):
            if A[i, k] != 0.0:
                cols[i, cnt[i]] = k
                vals[i, cnt[i]] = A[i, k]
                cnt[i] += 1


@kernel
def _inverse_spd(S, Sinv, work):
    """Sinv = S⁻¹ of a symmetric positive-definite m×m S: closed form for m = 3 (as
    :func:`kalman._inverse_spd`), Gauss–Jordan without pivoting otherwise (work (m, 2m))."""
    m = S.shape[0]
    if m == 3:
        a, b, c = S[0, 0], S[0, 1], S[0, 2]
        d, e, f = S[1, 1], S[1, 2], S[2, 2]
        A, Bc, C = d * f - e * e, c * e - b * f, b * e - c * d
        det = a * A + b * Bc + c * C
        Sinv[0, 0] = A / det
        Sinv[0, 1] = Sinv[1, 0] = Bc / det
        Sinv[0, 2] = Sinv[2, 0] = C / det
        Sinv[1, 1] = (a * f - c * c) / det
        Sinv[1, 2] = Sinv[2, 1] = (b * c - a * e) / det
        Sinv[2, 2] = (a * d - b * b) / det
        return
    for i in range(m):
        for j in range(m):
            work[i, j] = S[i, j]
            work[i, m + j] = 1.0 if i == j else 0.0
    for i in range(m):
        piv = work[i, i]
        for j in range(2 * m):
            work[i, j] /= piv
        for r in range(m):
            if r != i:
                g = work[r, i]
                for j in range(2 * m):
                    work[r, j] -= g * work[i, j]
    for i in range(m):
        for j in range(m):
            Sinv[i, j] = work[i, m + j]


@kernel
def riccati_steps(P, Phi, Qd, H, R, n, first, sig):
    """Advance P (N, N) in place by ``n`` steps of (Φ, Q_d full (N, N), H (m, N), R (m,));
    after step j write ``√P⁺_ii`` of the states ``first … first + sig.shape[1] − 1`` to
    ``sig[j]`` (sig (≥ n, c): a slice of the whole history). Φ and H are sparse (the error
    model's blocks): only their non-zeros are multiplied (the exact zeros skipped change no sum
    but the order of its terms)."""
    N = P.shape[0]
    m = H.shape[0]
    c_out = sig.shape[1]
    fc, fcols, fvals = np.empty(N, np.int64), np.empty((N, N), np.int64), np.empty((N, N))
    hc, hcols, hvals = np.empty(m, np.int64), np.empty((m, N), np.int64), np.empty((m, N))
    _nonzeros(Phi, fc, fcols, fvals)
    _nonzeros(H, hc, hcols, hvals)
    A = np.empty((N, N))
    AT = np.empty((N, N))
    Pm = np.empty((N, N))
    PHT = np.empty((N, m))
    S = np.empty((m, m))
    Sinv = np.empty((m, m))
    work = np.empty((m, 2 * m))
    K = np.empty((N, m))
    AP = np.empty((N, N))
    APHT = np.empty((N, m))
    HP = np.empty((m, N))
    KT = np.empty((m, N))
    T = np.empty((N, N))
    for j in range(n):
        for i in range(N):                                   # A = Φ P
            for c in range(N):
                A[i, c] = 0.0
            for t in range(fc[i]):
                k, v = fcols[i, t], fvals[i, t]
                for c in range(N):
                    A[i, c] += v * P[k, c]
        for r in range(N):                                   # Aᵀ = P Φᵀ (P symmetric)
            for c in range(N):
                AT[c, r] = A[r, c]
        for i in range(N):                                   # P⁻ = Φ Aᵀ + Q_d, row by row
            for c in range(N):
                Pm[i, c] = 0.0
            for t in range(fc[i]):
                k, v = fcols[i, t], fvals[i, t]
                for c in range(N):
                    Pm[i, c] += v * AT[k, c]
            for c in range(N):
                Pm[i, c] += Qd[i, c]
        for r in range(N):                                   # P⁻ Hᵀ
            for a in range(m):
                s = 0.0
                for t in range(hc[a]):
                    s += Pm[r, hcols[a, t]] * hvals[a, t]
                PHT[r, a] = s
        for a in range(m):                                   # S = H P⁻ Hᵀ + R
            for b in range(m):
                s = 0.0
                for t in range(hc[a]):
                    s += hvals[a, t] * PHT[hcols[a, t], b]
                S[a, b] = s + (R[a] if a == b else 0.0)
        _inverse_spd(S, Sinv, work)
        for r in range(N):                                   # K = P⁻ Hᵀ S⁻¹
            for a in range(m):
                s = 0.0
                for b in range(m):
                    s += PHT[r, b] * Sinv[b, a]
                K[r, a] = s
        for a in range(m):                                   # H P⁻ = (P⁻ Hᵀ)ᵀ, Kᵀ
            for c in range(N):
                HP[a, c] = PHT[c, a]
                KT[a, c] = K[c, a]
        for r in range(N):                                   # A P⁻ = P⁻ − K (H P⁻), row by row
            for c in range(N):
                AP[r, c] = Pm[r, c]
            for a in range(m):
                g = K[r, a]
                for c in range(N):
                    AP[r, c] -= g * HP[a, c]
        for r in range(N):                                   # A P⁻ Hᵀ
            for a in range(m):
                s = 0.0
                for t in range(hc[a]):
                    s += AP[r, hcols[a, t]] * hvals[a, t]
                APHT[r, a] = s
        for r in range(N):                                   # P⁺ = A P⁻ − (A P⁻ Hᵀ) Kᵀ + K R Kᵀ
            for c in range(N):
                T[r, c] = AP[r, c]
            for a in range(m):
                g1, g2 = APHT[r, a], K[r, a] * R[a]
                for c in range(N):
                    T[r, c] -= g1 * KT[a, c]
                for c in range(N):
                    T[r, c] += g2 * KT[a, c]
        for r in range(N):                                   # P ← ½ (P⁺ + P⁺ᵀ)
            for c in range(r, N):
                v = 0.5 * (T[r, c] + T[c, r])
                P[r, c] = v
                P[c, r] = v
        for i in range(c_out):
            sig[j, i] = math.sqrt(P[first + i, first + i])


def riccati_steps_numpy(P, Phi, Qd, H, R, n, first, sig):
    """Plain twin of :func:`riccati_steps`: :func:`kalman.predict` and :func:`kalman.update`."""
    x = np.zeros((1, P.shape[0]))
    nu = np.zeros((1, H.shape[0]))
    Pb = P[None]
    c = sig.shape[1]
    for j in range(int(n)):
        x, Pb = kalman.predict(x, Pb, Phi[None], Qd)
        x, Pb, _ = kalman.update(x, Pb, nu, H, R)
        sig[j] = np.sqrt(np.diag(Pb[0]))[first:first + c]
    P[:, :] = Pb[0]
