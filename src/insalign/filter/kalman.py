"""Batched discrete Kalman filter: every array has a leading run axis B.

Shapes: state ``x`` (B, n); covariance ``P`` (B, n, n); measurement matrix ``H`` (m, n)
shared by the batch; measurement-noise variances ``R`` (m,) (diagonal).
The covariance update is the Joseph form ``P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ``, computed
with the structure of H (no n×n products with dense I − K H).

:func:`predict` / :func:`update` are the plain reference forms. The engine uses their compiled
per-lane forms :func:`predict_lanes`, :func:`update_direct_lanes` (velocity) and
``update_joseph_lanes``, which keep ``PX = [P ; xᵀ]`` as one (n + 1, n, W) array per
block of W runs and exploit ``Φ = [[Φ_A, M], [0, I]]`` and
``H = [H_c 0]``; ``tests/test_kernels.py`` holds them equal to the plain forms.

Predict with ``G = [Φ_A  M]`` the top block row of Φ::

    Y = [P ; xᵀ] Gᵀ                 = [P Gᵀ ; (G x)ᵀ]
    P⁻_nav,nav = G Y_P,  P⁻_sensor,nav = Y_sensor,  P⁻_sensor,sensor = P_sensor,sensor,  P⁻ += Q_d

Update (Joseph form, any gain K; K = P Hᵀ S⁻¹): with ``S = H P Hᵀ + R`` and ``Wᵀ = H P − S Kᵀ``::

    (I − K H) P (I − K H)ᵀ + K R Kᵀ = P − (P Hᵀ) Kᵀ − K Wᵀ,      x⁺ = x⁻ + K ν

then ``P⁺ ← ½ (P⁺ + P⁺ᵀ)``.

Every numpy product here is a stacked ``np.matmul``, which multiplies each run's matrices on
their own, so a run's numbers never depend on the batch.
"""

from __future__ import annotations

import numpy as np
from numba import literally

from insalign.core.jit import kernel
from insalign.core.states import DRIFT, N_NAV


def predict(x: np.ndarray, P: np.ndarray, Phi: np.ndarray, Qd_diag: np.ndarray):
    """Time update ``x⁻ = Φ x``, ``P⁻ = Φ P Φᵀ + Q_d``: ``Qd_diag`` the diagonal (n,) of Q_d, or
    the full Q_d (n, n). Returns new arrays."""
    x = np.matmul(Phi, x[..., None])[..., 0]
    P = np.matmul(np.matmul(Phi, P), np.swapaxes(Phi, -1, -2))
    n = P.shape[-1]
    if np.ndim(Qd_diag) == 2:
        P += Qd_diag
        return x, P
    P.reshape(P.shape[:-2] + (n * n,))[..., :: n + 1] += Qd_diag
    return x, P


def _inverse_spd(S: np.ndarray) -> np.ndarray:
    """Inverse of a batch of symmetric positive-definite m×m matrices (closed form for m = 3)."""
    if S.shape[-1] != 3:
        return np.linalg.inv(S)
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 0, 2]
    d, e, f = S[..., 1, 1], S[..., 1, 2], S[..., 2, 2]
    A, Bc, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * Bc + c * C
    inv = np.empty_like(S)
    inv[..., 0, 0] = A
    inv[..., 0, 1] = inv[..., 1, 0] = Bc
    inv[..., 0, 2] = inv[..., 2, 0] = C
    inv[..., 1, 1] = a * f - c * c
    inv[..., 1, 2] = inv[..., 2, 1] = b * c - a * e
    inv[..., 2, 2] = a * d - b * b
    inv /= det[..., None, None]
    return inv


def update(x: np.ndarray, P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R_diag: np.ndarray):
    """Measurement update with innovation ``ν = z − H x⁻``; Joseph-form covariance.

    ``H`` with the identity in its first m columns and zeros elsewhere (a direct measurement of
    the first m states, e.g. the INS velocity) takes a fast path that only slices P; ``H`` may
    also be (B, m, n), each run's own rows (a measurement linearised at each run's attitude).

    Returns
    -------
    x_post, P_post : ndarray
    S : ndarray, shape (B, m, m)
        Innovation covariance ``H P⁻ Hᵀ + R``.
    """
    m, n = H.shape[-2:]
    direct = H.ndim == 2 and is_direct(H)                    # H (B, m, n): each run's own rows
    HT = np.swapaxes(H, -1, -2)
    if direct:
        PHT = P[..., :, :m]                                  # (B, n, m)
        S = PHT[..., :m, :].copy()
    else:
        PHT = np.matmul(P, HT)
        S = np.matmul(H, PHT)
    S.reshape(S.shape[:-2] + (m * m,))[..., :: m + 1] += R_diag
    K = np.matmul(PHT, _inverse_spd(S))                      # (B, n, m)
    x = x + np.matmul(K, innovation[..., None])[..., 0]
    # Joseph form with A = I − K H:  A P Aᵀ = (P − K (H P)) − ((P − K H P) Hᵀ) Kᵀ
    HP = P[..., :m, :] if direct else np.matmul(H, P)        # (B, m, n)
    AP = P - np.matmul(K, HP)
    APHT = AP[..., :, :m] if direct else np.matmul(AP, HT)
    P = AP - np.matmul(APHT, np.swapaxes(K, -1, -2)) + np.matmul(K * R_diag, np.swapaxes(K, -1, -2))
    P += np.swapaxes(P, -1, -2)
    P *= 0.5
    return x, P, S


def is_direct(H: np.ndarray) -> bool:
    """H = [I_m 0]: a direct measurement of the first m states (P Hᵀ is then a slice of P)."""
    m = H.shape[0]
    return bool(np.array_equal(H[:, :m], np.eye(m)) and not np.any(H[:, m:]))


def sigmas(P: np.ndarray) -> np.ndarray:
    """Standard deviations ``√diag P``, shape (B, n)."""
    return np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))


def normalised_error_squared(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """NEES ``eᵀ P⁻¹ e`` per run, (B,), with the full covariance (Bar-Shalom et al. §5.4).

    Symmetric Gaussian elimination of ``[P | e]`` without pivoting, elementwise over the runs
    (fixed order): ``eᵀ P⁻¹ e = Σ_j ẽ_j² / d_j`` with the pivots d_j of ``P = L D Lᵀ`` and
    ``ẽ = L⁻¹ e``. A run whose P is not numerically positive definite (a pivot ≤ 0) falls back
    to ``np.linalg.solve`` for that run alone.
    """
    e = np.asarray(e, float)
    P = np.asarray(P, float)
    Nr, n = e.shape
    A = np.empty((n, n + 1, Nr))
    A[:, :n] = P.transpose(1, 2, 0)
    A[:, n] = e.T
    out = np.zeros(Nr)
    ok = np.ones(Nr, dtype=bool)
    t = np.empty((n, n + 1, Nr))
    with np.errstate(divide="ignore", invalid="ignore"):
        for j in range(n):
            d = A[j, j]
            ok &= d > 0
            row = A[j, j + 1 :]                                  # (n − j, N), includes e
            out += row[-1] * row[-1] / d
            if j + 1 < n:
                col = A[j + 1 : n, j] / d                        # (n − j − 1, N)
                tt = t[: n - j - 1, : n - j]
                np.multiply(col[:, None], row[None], out=tt)
                A[j + 1 : n, j + 1 :] -= tt
    if not ok.all():
        for b in np.flatnonzero(~ok):
            out[b] = e[b] @ np.linalg.solve(P[b], e[b])
    return out


@kernel
def _nees_rows(e, P, first, out, part, ok):
    """:func:`normalised_error_squared` row by row, eliminating the states ``first … n − 1`` before
    ``0 … first − 1``: after the first n − first pivots the running sum is the NEES of those
    states alone with their marginal P (Gaussian elimination of a leading block is the Schur
    complement), stored in ``part``; ``out`` gets the full NEES. ok[i] False where a pivot is not
    positive (the caller solves those rows)."""
    n = e.shape[1]
    A = np.empty((n, n + 1))
    perm = np.empty(n, dtype=np.int64)
    for r in range(n):
        perm[r] = (first + r) % n
    k = n - first
    for i in range(e.shape[0]):
        for r in range(n):
            for c in range(n):
                A[r, c] = P[i, perm[r], perm[c]]
            A[r, n] = e[i, perm[r]]
        acc = 0.0
        good = True
        for j in range(n):
            d = A[j, j]
            good = good and d > 0
            acc += A[j, n] * A[j, n] / d
            if j == k - 1:
                part[i] = acc
            for r in range(j + 1, n):
                col = A[r, j] / d
                for c in range(j + 1, n + 1):
                    A[r, c] -= col * A[j, c]
        out[i] = acc
        ok[i] = good


def nees(e: np.ndarray, P: np.ndarray, first: int = 0):
    """:func:`normalised_error_squared` compiled (what the engine records); (…, n), (…, n, n) → (…).

    ``first > 0``: also the NEES of the states ``first …`` alone (their marginal P), from the same
    elimination — returns ``(full, part)``."""
    shp = e.shape[:-1]
    n = e.shape[-1]
    e2 = np.ascontiguousarray(e.reshape(-1, n), dtype=float)
    P2 = np.ascontiguousarray(P.reshape(-1, n, n), dtype=float)
    out = np.empty(e2.shape[0])
    part = np.empty(e2.shape[0])
    ok = np.empty(e2.shape[0], dtype=np.bool_)
    with np.errstate(divide="ignore", invalid="ignore"):
        _nees_rows(e2, P2, int(first), out, part, ok)
    for i in np.flatnonzero(~ok):
        out[i] = e2[i] @ np.linalg.solve(P2[i], e2[i])
        h = slice(first, n)
        part[i] = e2[i, h] @ np.linalg.solve(P2[i, h, h], e2[i, h])
    if first:
        return out.reshape(shp), part.reshape(shp)
    return out.reshape(shp)


# --- compiled per-lane forms: PX = [P ; xᵀ] (N + 1, N, W) per block of W runs --------------------
# N, the filter's state count, is an argument numba compiles ``literally`` (one specialisation per
# layout: 12, 15, 18, 21): every loop over the states has a constant length, which LLVM unrolls
# and vectorises (the measured gain is in docs/performance.md).

@kernel
def predict_lanes(PX, PhiA, M, qd, Y, W, N):
    """:func:`predict` for W runs: ``P ← Φ P Φᵀ + Q_d``, ``x ← Φ x`` with ``Φ = [[Φ_A, M], [0, I]]``.

    PX (N + 1, N, W) = [P ; xᵀ] in place; PhiA (6, 6) and M (6, N − 6, W) from
    :func:`insalign.physics.error_model.transition_rows_lanes`; qd (N, W) each run's diagonal of Q_d;
    Y (N + 1, 6, W) work. Specialised for the INS error model: the ψ rows of Φ_A and of M vanish in the velocity
    and accelerometer-bias columns (A block upper triangular); those exact zeros are skipped,
    which leaves every sum unchanged. The columns after the drift (second-order terms, scale
    factors) are a second pass over every row (none for N = 12).
    """
    literally(N)
    for r in range(N + 1):
        for c in range(3):
            f0, f1, f2, f3, f4, f5 = PhiA[c, 0], PhiA[c, 1], PhiA[c, 2], PhiA[c, 3], PhiA[c, 4], PhiA[c, 5]
            for w in range(W):
                s = PX[r, 0, w] * f0
                s += PX[r, 1, w] * f1
                s += PX[r, 2, w] * f2
                s += PX[r, 3, w] * f3
                s += PX[r, 4, w] * f4
                s += PX[r, 5, w] * f5
                for k in range(DRIFT.stop - N_NAV):
                    s += PX[r, N_NAV + k, w] * M[c, k, w]
                Y[r, c, w] = s
            for k in range(DRIFT.stop, N):
                for w in range(W):
                    Y[r, c, w] += PX[r, k, w] * M[c, k - N_NAV, w]
        for c in range(3, 6):
            f3, f4, f5 = PhiA[c, 3], PhiA[c, 4], PhiA[c, 5]
            for w in range(W):
                s = PX[r, 3, w] * f3
                s += PX[r, 4, w] * f4
                s += PX[r, 5, w] * f5
                s += PX[r, 9, w] * M[c, 3, w]
                s += PX[r, 10, w] * M[c, 4, w]
                s += PX[r, 11, w] * M[c, 5, w]
                Y[r, c, w] = s
            for k in range(DRIFT.stop, N):                # gyro scale factors; zero for c
                for w in range(W):
                    Y[r, c, w] += PX[r, k, w] * M[c, k - N_NAV, w]
    # top-left block G Y_{0:12}: upper triangle, mirrored
    for a in range(3):
        g0, g1, g2, g3, g4, g5 = PhiA[a, 0], PhiA[a, 1], PhiA[a, 2], PhiA[a, 3], PhiA[a, 4], PhiA[a, 5]
        for c in range(a, 6):
            for w in range(W):
                s = g0 * Y[0, c, w]
                s += g1 * Y[1, c, w]
                s += g2 * Y[2, c, w]
                s += g3 * Y[3, c, w]
                s += g4 * Y[4, c, w]
                s += g5 * Y[5, c, w]
                for rr in range(DRIFT.stop - N_NAV):
                    s += M[a, rr, w] * Y[N_NAV + rr, c, w]
                PX[a, c, w] = s
            for rr in range(DRIFT.stop - N_NAV, N - N_NAV):
                for w in range(W):
                    PX[a, c, w] += M[a, rr, w] * Y[N_NAV + rr, c, w]
            for w in range(W):
                PX[c, a, w] = PX[a, c, w]
    for a in range(3, 6):
        g3, g4, g5 = PhiA[a, 3], PhiA[a, 4], PhiA[a, 5]
        for c in range(a, 6):
            for w in range(W):
                s = g3 * Y[3, c, w]
                s += g4 * Y[4, c, w]
                s += g5 * Y[5, c, w]
                s += M[a, 3, w] * Y[9, c, w]
                s += M[a, 4, w] * Y[10, c, w]
                s += M[a, 5, w] * Y[11, c, w]
                PX[a, c, w] = s
            for rr in range(DRIFT.stop - N_NAV, N - N_NAV):
                for w in range(W):
                    PX[a, c, w] += M[a, rr, w] * Y[N_NAV + rr, c, w]
            for w in range(W):
                PX[c, a, w] = PX[a, c, w]
    for r in range(N_NAV, N + 1):
        for c in range(N_NAV):
            for w in range(W):
                PX[r, c, w] = Y[r, c, w]
    for r in range(N_NAV, N):
        for c in range(N_NAV):
            for w in range(W):
                PX[c, r, w] = Y[r, c, w]
    for i in range(N):
        for w in range(W):
            PX[i, i, w] += qd[i, w]


@kernel
def add_off_diagonal_lanes(PX, Q_off, W):
    """``P += Q_off`` for a full Q_d whose diagonal :func:`predict_lanes` already added: Q_off (n, n, W)
    is each run's Q_d with a zero diagonal (so each element of P gets Q_d's entry once). Its zeros are
    the model's structure, the same in every run: an element zero in lane 0 is skipped."""
    n = PX.shape[1]
    for r in range(n):
        for c in range(n):
            if Q_off[r, c, 0] != 0.0:
                for w in range(W):
                    PX[r, c, w] += Q_off[r, c, w]


@kernel
def inverse_spd_lanes(S, m, Sinv, work, W):
    if m == 3:
        for w in range(W):
            a, b, c = S[0, 0, w], S[0, 1, w], S[0, 2, w]
            d, e, f = S[1, 1, w], S[1, 2, w], S[2, 2, w]
            A, Bc, C = d * f - e * e, c * e - b * f, b * e - c * d
            det = a * A + b * Bc
            det = det + c * C
            Sinv[0, 0, w] = A / det
            Sinv[0, 1, w] = Bc / det
            Sinv[1, 0, w] = Bc / det
            Sinv[0, 2, w] = C / det
            Sinv[2, 0, w] = C / det
            Sinv[1, 1, w] = (a * f - c * c) / det
            Sinv[1, 2, w] = (b * c - a * e) / det
            Sinv[2, 1, w] = (b * c - a * e) / det
            Sinv[2, 2, w] = (a * d - b * b) / det
        return
    # Gauss-Jordan on [S | I] (SPD: no pivoting needed)
    for i in range(m):
        for j in range(m):
            for w in range(W):
                work[i, j, w] = S[i, j, w]
                work[i, m + j, w] = 1.0 if i == j else 0.0
    for i in range(m):
        for j in range(2 * m):
            if j != i:
                for w in range(W):
                    work[i, j, w] = work[i, j, w] / work[i, i, w]
        for w in range(W):
            work[i, i, w] = 1.0
        for rr in range(m):
            if rr != i:
                for j in range(2 * m):
                    if j != i:
                        for w in range(W):
                            work[rr, j, w] = work[rr, j, w] - work[rr, i, w] * work[i, j, w]
                for w in range(W):
                    work[rr, i, w] = 0.0
    for i in range(m):
        for j in range(m):
            for w in range(W):
                Sinv[i, j, w] = work[i, m + j, w]


@kernel
def update_direct_lanes(PX, z, R, S, Sinv, K, WT, T, nu, W, N):
    """:func:`update` for W runs and H = [I₃ 0] (the INS-velocity measurement):
    P Hᵀ and H P are slices of PX; every reduction has a constant length (vectorised)."""
    literally(N)
    r0, r1, r2 = R[0], R[1], R[2]
    for a in range(3):
        for b in range(3):
            ra = r0 if a == 0 else (r1 if a == 1 else r2)
            if a != b:
                ra = 0.0
            for w in range(W):
                S[a, b, w] = PX[a, b, w] + ra
        for w in range(W):
            nu[a, w] = z[a, w] - PX[N, a, w]
    inverse_spd_lanes(S, S.shape[0], Sinv, Sinv, W)
    for r in range(N):
        for a in range(3):
            for w in range(W):
                s = PX[r, 0, w] * Sinv[0, a, w]
                s += PX[r, 1, w] * Sinv[1, a, w]
                s += PX[r, 2, w] * Sinv[2, a, w]
                K[r, a, w] = s
    for k in range(N):
        for a in range(3):
            for w in range(W):
                s = S[a, 0, w] * K[k, 0, w]
                s += S[a, 1, w] * K[k, 1, w]
                s += S[a, 2, w] * K[k, 2, w]
                WT[a, k, w] = PX[k, a, w] - s
    for r in range(N):
        for k in range(N):
            for w in range(W):
                s = PX[r, 0, w] * K[k, 0, w]
                s += PX[r, 1, w] * K[k, 1, w]
                s += PX[r, 2, w] * K[k, 2, w]
                s += K[r, 0, w] * WT[0, k, w]
                s += K[r, 1, w] * WT[1, k, w]
                s += K[r, 2, w] * WT[2, k, w]
                T[r, k, w] = PX[r, k, w] - s
    for k in range(N):
        for w in range(W):
            s = -nu[0, w] * K[k, 0, w]
            s += -nu[1, w] * K[k, 1, w]
            s += -nu[2, w] * K[k, 2, w]
            PX[N, k, w] -= s
    symmetrise_lanes(PX, T, W, N)


@kernel
def symmetrise_lanes(PX, T, W, N):
    literally(N)
    for r in range(N):
        for k in range(r, N):
            for w in range(W):
                s = (T[r, k, w] + T[k, r, w]) * 0.5
                PX[r, k, w] = s
                PX[k, r, w] = s


@kernel
def update_joseph_lanes(PX, z, Hc, R, S, Sinv, PHT, K, WT, T, work, nu, W, N, m):
    """:func:`update` for W runs and a general ``H = [H_c 0]`` with m rows (any measurement set):
    m, like N, is compiled ``literally`` (one specialisation per size), so every reduction over
    the measurement axis has a constant length, unrolled inside the lane loop and vectorised over
    the lanes (measured in docs/performance.md).

    ``[P ; xᵀ] −= [[P Hᵀ, K], [−νᵀ, 0]] [Kᵀ ; Wᵀ]`` with ``Wᵀ = H P − S Kᵀ`` (module docstring),
    then ``P ← ½ (P + Pᵀ)``. Work arrays: S, Sinv (m, m, W), PHT (N + 1, m, W), K (N, m, W),
    WT (m, N, W), T (N, N, W), work (m, 2m, W), nu (m, W).
    """
    literally(N)
    literally(m)
    c_cols = Hc.shape[1]
    for r in range(N + 1):                    # [P Hᵀ ; (H x)ᵀ]
        for a in range(m):
            for w in range(W):
                PHT[r, a, w] = 0.0
            for k in range(c_cols):
                h = Hc[a, k]
                if h != 0.0:
                    for w in range(W):
                        PHT[r, a, w] += PX[r, k, w] * h
    for a in range(m):
        for b in range(m):
            for w in range(W):
                S[a, b, w] = 0.0
            for k in range(c_cols):
                h = Hc[a, k]
                if h != 0.0:
                    for w in range(W):
                        S[a, b, w] += h * PHT[k, b, w]
            if a == b:
                for w in range(W):
                    S[a, b, w] += R[a]
        for w in range(W):
            nu[a, w] = z[a, w] - PHT[N, a, w]
    joseph_tail_lanes(PX, S, Sinv, PHT, K, WT, T, work, nu, W, N, m)


@kernel
def joseph_tail_lanes(PX, S, Sinv, PHT, K, WT, T, work, nu, W, N, m):
    """The common end of :func:`update_joseph_lanes` and :func:`update_joseph_rows_lanes` once
    ``[P Hᵀ ; (H x)ᵀ]`` (PHT), S and ν are in place: K = P Hᵀ S⁻¹, the Joseph form, x̂ += K ν."""
    literally(N)
    literally(m)
    inverse_spd_lanes(S, m, Sinv, work, W)
    for r in range(N):
        for a in range(m):
            for w in range(W):
                s = PHT[r, 0, w] * Sinv[0, a, w]
                for b in range(1, m):
                    s += PHT[r, b, w] * Sinv[b, a, w]
                K[r, a, w] = s
    for k in range(N):                        # Wᵀ = H P − S Kᵀ  (H P = (P Hᵀ)ᵀ)
        for a in range(m):
            for w in range(W):
                s = S[a, 0, w] * K[k, 0, w]
                for b in range(1, m):
                    s += S[a, b, w] * K[k, b, w]
                WT[a, k, w] = PHT[k, a, w] - s
    for r in range(N):
        for k in range(N):
            for w in range(W):
                s = PHT[r, 0, w] * K[k, 0, w]
                for a in range(1, m):
                    s += PHT[r, a, w] * K[k, a, w]
                for a in range(m):
                    s += K[r, a, w] * WT[a, k, w]
                T[r, k, w] = PX[r, k, w] - s
    for k in range(N):
        for w in range(W):
            s = -nu[0, w] * K[k, 0, w]
            for a in range(1, m):
                s += -nu[a, w] * K[k, a, w]
            PX[N, k, w] -= s
    symmetrise_lanes(PX, T, W, N)


@kernel
def update_joseph_rows_lanes(PX, z, Hl, R, S, Sinv, PHT, K, WT, T, work, nu, W, N, m):
    """:func:`update_joseph_lanes` with each lane's own rows ``H = [H_c 0]``, Hl (m, c, W) (a
    measurement linearised at each run's INS attitude, :func:`insalign.physics.measurements.aiding_rows_lanes`);
    a zero row with z = 0 (no measurement at this step) leaves P and x̂ as they were."""
    literally(N)
    literally(m)
    c_cols = Hl.shape[1]
    for r in range(N + 1):                    # [P Hᵀ ; (H x)ᵀ]
        for a in range(m):
            for w in range(W):
                PHT[r, a, w] = 0.0
            for k in range(c_cols):
                for w in range(W):
                    PHT[r, a, w] += PX[r, k, w] * Hl[a, k, w]
    for a in range(m):
        for b in range(m):
            for w in range(W):
                S[a, b, w] = 0.0
            for k in range(c_cols):
                for w in range(W):
                    S[a, b, w] += Hl[a, k, w] * PHT[k, b, w]
            if a == b:
                for w in range(W):
                    S[a, b, w] += R[a]
        for w in range(W):
            nu[a, w] = z[a, w] - PHT[N, a, w]
    joseph_tail_lanes(PX, S, Sinv, PHT, K, WT, T, work, nu, W, N, m)


# --- plain twins of the per-lane forms (the reference engine's phases; same signatures) ----------
# Each splits PX = [P ; xᵀ] (N + 1, N, W) into x (W, N) and P (W, N, N), calls the readable form
# (:func:`predict`, :func:`update`) and writes the result back in place. The batch-first copies are
# contiguous, so numpy's matmul takes the same path as for the engine's own (B, …) arrays.

def _split(PX):
    P = np.ascontiguousarray(np.moveaxis(PX[:-1], -1, 0))
    x = np.ascontiguousarray(np.moveaxis(PX[-1], -1, 0))
    return x, P


def _join(PX, x, P):
    PX[:-1] = np.moveaxis(P, 0, -1)
    PX[-1] = np.moveaxis(x, 0, -1)


def predict_lanes_numpy(PX, PhiA, M, qd, Y, W, N):
    """Plain twin of :func:`predict_lanes`: Φ = [[Φ_A, M], [0, I]] built whole, then :func:`predict`."""
    Phi = np.zeros((W, N, N))
    Phi[:, :N_NAV, :N_NAV] = PhiA
    Phi[:, :N_NAV, N_NAV:] = np.moveaxis(M, -1, 0)
    Phi[:, N_NAV:, N_NAV:] = np.eye(N - N_NAV)
    x, P = predict(*_split(PX), Phi, np.zeros(N))
    i = np.arange(N)
    P[:, i, i] += qd.T                                   # each run's own diagonal of Q_d
    _join(PX, x, P)


def add_off_diagonal_lanes_numpy(PX, Q_off, W):
    """Plain twin of :func:`add_off_diagonal_lanes`."""
    PX[:-1] += Q_off


def _update_numpy(PX, z, H, R, S, nu):
    x, P = _split(PX)
    innovation = np.ascontiguousarray(np.moveaxis(z, -1, 0)) - (H @ x[..., None])[..., 0]
    x, P, S_b = update(x, P, innovation, H, R)
    _join(PX, x, P)
    S[...] = np.moveaxis(S_b, 0, -1)
    nu[...] = np.moveaxis(innovation, 0, -1)


def update_direct_lanes_numpy(PX, z, R, S, Sinv, K, WT, T, nu, W, N):
    """Plain twin of :func:`update_direct_lanes`: :func:`update` with H = [I₃ 0]."""
    H = np.zeros((3, N))
    H[:, :3] = np.eye(3)
    _update_numpy(PX, z, H, R, S, nu)


def update_joseph_lanes_numpy(PX, z, Hc, R, S, Sinv, PHT, K, WT, T, work, nu, W, N, m):
    """Plain twin of :func:`update_joseph_lanes`: :func:`update` with H = [H_c 0]."""
    H = np.zeros((Hc.shape[0], N))
    H[:, :Hc.shape[1]] = Hc
    _update_numpy(PX, z, H, R, S, nu)


def update_joseph_rows_lanes_numpy(PX, z, Hl, R, S, Sinv, PHT, K, WT, T, work, nu, W, N, m):
    """Plain twin of :func:`update_joseph_rows_lanes`: :func:`update` with each run's H = [H_c 0]."""
    H = np.zeros((W, Hl.shape[0], N))
    H[:, :, :Hl.shape[1]] = np.moveaxis(Hl, -1, 0)
    _update_numpy(PX, z, H, R, S, nu)
