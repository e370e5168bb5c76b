"""The second-order specific-force term of a large misalignment: ``c = ½[Ψ×]²(−g_NED)``, which
enters ΔV̇ directly (``filter.second_order``), and its moments for a Gaussian Ψ — the prior of the
``c`` states (:mod:`insalign.physics.error_model` carries them as random constants)."""

from __future__ import annotations

import numpy as np


def second_order_term(psi: np.ndarray, f_ned: np.ndarray) -> np.ndarray:
    """``c = ½[Ψ×]²f = ½(Ψ (Ψ·f) − f |Ψ|²)`` (m/s², NED) for misalignments Ψ (..., 3), rad.

    With ``f = −g_NED = (0, 0, −g)``: ``c = (−½ g Ψ_D Ψ_N, −½ g Ψ_D Ψ_E, ½ g (Ψ_N² + Ψ_E²))``.
    """
    psi = np.asarray(psi, float)
    f = np.asarray(f_ned, float)
    return 0.5 * (psi * (psi @ f)[..., None] - f * np.sum(psi * psi, axis=-1)[..., None])


def second_order_moments(P_psi: np.ndarray, f_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``E[c]`` (..., 3) and ``Cov(c)`` (..., 3, 3) of :func:`second_order_term` for Ψ ~ N(0, P_ψψ).

    Each component is a quadratic form ``c_i = Ψᵀ A_i Ψ`` with ``A_i = ½ (sym(e_i fᵀ) − f_i I)``;
    for a zero-mean Gaussian (Isserlis) ``E[c_i] = tr(A_i P)`` and
    ``E[c_i c_j] = tr(A_i P) tr(A_j P) + 2 tr(A_i P A_j P)``, so ``Cov(c_i, c_j) = 2 tr(A_i P A_j P)``.
    With f = −g_NED: ``E[c] = ½ g (−P_DN, −P_DE, P_NN + P_EE)`` — the vertical part is never zero.
    c is uncorrelated with Ψ and with any state jointly Gaussian with it (odd moments vanish). The
    filter starts its c states at ``E[c]`` with this covariance (an unbiased prior; starting at 0
    with ``E[ccᵀ]`` biased every c and scale-factor estimate by −0.7 … −0.8 σ, issue 25).
    """
    P = np.asarray(P_psi, float)
    f = np.asarray(f_ned, float)
    E = np.eye(3)
    A = 0.5 * (0.5 * (E[:, :, None] * f[None, None, :] + f[None, :, None] * E[:, None, :]) - f[:, None, None] * E)
    AP = np.einsum("iab,...bc->...iac", A, P)                     # A_i P
    mean = np.einsum("...iaa->...i", AP)
    cross = np.einsum("...iab,...jba->...ij", AP, AP)
    return mean, 2.0 * cross
