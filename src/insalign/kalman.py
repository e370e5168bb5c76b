"""Batched discrete Kalman filter: every array has a leading run axis B.

Shapes: state ``x`` (B, n); covariance ``P`` (B, n, n); measurement matrix ``H`` (m, n)
shared by the batch; measurement-noise variances ``R`` (m,) (diagonal).
The covariance update is the Joseph form ``P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ``, computed
with the structure of H (no n×n products with dense I − K H).
"""

from __future__ import annotations

import numpy as np


def predict(x: np.ndarray, P: np.ndarray, Phi: np.ndarray, Qd_diag: np.ndarray):
    """Time update ``x⁻ = Φ x``, ``P⁻ = Φ P Φᵀ + Q_d`` (Q_d diagonal). Returns new arrays."""
    x = np.matmul(Phi, x[..., None])[..., 0]
    P = np.matmul(np.matmul(Phi, P), np.swapaxes(Phi, -1, -2))
    n = P.shape[-1]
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
    the first m states, e.g. the INS velocity) takes a fast path that only slices P.

    Returns
    -------
    x_post, P_post : ndarray
    S : ndarray, shape (B, m, m)
        Innovation covariance ``H P⁻ Hᵀ + R``.
    """
    m, n = H.shape
    direct = _is_direct(H)
    if direct:
        PHT = P[..., :, :m]                                  # (B, n, m)
        S = PHT[..., :m, :].copy()
    else:
        PHT = np.matmul(P, H.T)
        S = np.matmul(H, PHT)
    S.reshape(S.shape[:-2] + (m * m,))[..., :: m + 1] += R_diag
    K = np.matmul(PHT, _inverse_spd(S))                      # (B, n, m)
    x = x + np.matmul(K, innovation[..., None])[..., 0]
    # Joseph form with A = I − K H:  A P Aᵀ = (P − K (H P)) − ((P − K H P) Hᵀ) Kᵀ
    HP = P[..., :m, :] if direct else np.matmul(H, P)        # (B, m, n)
    AP = P - np.matmul(K, HP)
    APHT = AP[..., :, :m] if direct else np.matmul(AP, H.T)
    P = AP - np.matmul(APHT, np.swapaxes(K, -1, -2)) + np.matmul(K * R_diag, np.swapaxes(K, -1, -2))
    P += np.swapaxes(P, -1, -2)
    P *= 0.5
    return x, P, S


def _is_direct(H: np.ndarray) -> bool:
    m = H.shape[0]
    return bool(np.array_equal(H[:, :m], np.eye(m)) and not np.any(H[:, m:]))


def sigmas(P: np.ndarray) -> np.ndarray:
    """Standard deviations ``√diag P``, shape (B, n)."""
    return np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
