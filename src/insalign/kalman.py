"""Batched discrete Kalman filter: every array has a leading run axis B.

Shapes: state ``x`` (B, n); covariance ``P`` (B, n, n); measurement matrix ``H`` (m, n)
shared by the batch or (B, m, n); measurement-noise variances ``R`` (m,) (diagonal).
The covariance update is the Joseph form ``P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ``.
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


def update(x: np.ndarray, P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R_diag: np.ndarray):
    """Measurement update with innovation ``ν = z − H x⁻``; Joseph-form covariance.

    Returns
    -------
    x_post, P_post : ndarray
    S : ndarray, shape (B, m, m)
        Innovation covariance ``H P⁻ Hᵀ + R``.
    """
    HT = np.swapaxes(H, -1, -2)
    PHT = np.matmul(P, HT)                               # (B, n, m)
    S = np.matmul(H, PHT)                                # (B, m, m)
    m = S.shape[-1]
    S.reshape(S.shape[:-2] + (m * m,))[..., :: m + 1] += R_diag
    # K = P Hᵀ S⁻¹  ⇔  Kᵀ = S⁻¹ H P  (S symmetric)
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHT, -1, -2)), -1, -2)   # (B, n, m)
    x = x + np.matmul(K, innovation[..., None])[..., 0]
    n = P.shape[-1]
    A = -np.matmul(K, H)
    A.reshape(A.shape[:-2] + (n * n,))[..., :: n + 1] += 1.0
    P = np.matmul(np.matmul(A, P), np.swapaxes(A, -1, -2)) + np.matmul(K * R_diag, np.swapaxes(K, -1, -2))
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    return x, P, S


def sigmas(P: np.ndarray) -> np.ndarray:
    """Standard deviations ``√diag P``, shape (B, n)."""
    return np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
