"""The 12-state error model of the stationary INS and its zero-order-hold discretisation.

State (SI), the same order everywhere::

    Δx = [ΔV_N, ΔV_E, ΔV_D | ψ_N, ψ_E, ψ_D | ∇_x, ∇_y, ∇_z | ε_x, ε_y, ε_z]

Continuous dynamics (assignment; ρ = 0, ``D_p^b A_sp,b = −g_NED``), with ``D = D_p^b`` the INS
attitude (body→computed NED)::

    F = [ −[2Ω×]   [f×]     D     0 ]        f = −g_NED
        [   0     −[Ω×]     0    −D ]
        [   0       0       0     0 ]
        [   0       0       0     0 ]

Because ``F = [[A, B(D)], [0, 0]]`` with a constant 6×6 ``A``, the exact ZOH transition matrix
(what MATLAB's ``c2d`` gives, ``Φ = expm(F T)``) is::

    Φ = [[e^{A T}, Γ B(D)], [0, I]],   Γ = ∫_0^T e^{A s} ds,   B(D) = blockdiag(D, −D)

so Φ is assembled per step from two constant matrices and the current DCM, with no ``expm``.

The batched filter never forms the 12×12 Φ: it needs only its top block row
``G = [Φ_A  M]`` with ``M = Γ B(D)`` (6×12, and its transpose), see
:meth:`Discretisation.transition_rows` and :func:`insalign.kalman.predict_structured`.
A is block upper triangular, so ``Γ21 = 0`` and ``Φ_A,21 = 0`` exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from .rotations import skew


def navigation_block(earth_rate_ned: np.ndarray, gravity_ned: np.ndarray) -> np.ndarray:
    """The constant 6×6 block ``A`` of F acting on [ΔV, ψ]."""
    A = np.zeros((6, 6))
    A[0:3, 0:3] = -skew(2.0 * np.asarray(earth_rate_ned))
    A[0:3, 3:6] = skew(-np.asarray(gravity_ned))
    A[3:6, 3:6] = -skew(np.asarray(earth_rate_ned))
    return A


def sensor_block(C_ned_from_body: np.ndarray) -> np.ndarray:
    """The block ``B(D) = blockdiag(D, −D)`` of F mapping [∇_b, ε_b] into [ΔV̇, ψ̇]; (..., 6, 6)."""
    C = np.asarray(C_ned_from_body)
    B = np.zeros(C.shape[:-2] + (6, 6))
    B[..., 0:3, 0:3] = C
    B[..., 3:6, 3:6] = -C
    return B


def system_matrix(earth_rate_ned, gravity_ned, C_ned_from_body) -> np.ndarray:
    """Continuous-time F (12×12, or (..., 12, 12) for a batch of DCMs)."""
    C = np.asarray(C_ned_from_body)
    F = np.zeros(C.shape[:-2] + (12, 12))
    F[..., 0:6, 0:6] = navigation_block(earth_rate_ned, gravity_ned)
    F[..., 0:6, 6:12] = sensor_block(C)
    return F


@dataclass(frozen=True)
class Discretisation:
    """Constant parts of the ZOH transition matrix for a step ``T``.

    ``Phi_A = e^{A T}`` (6×6) and ``Gamma = ∫_0^T e^{A s} ds`` (6×6).
    """

    T: float
    Phi_A: np.ndarray
    Gamma: np.ndarray

    @classmethod
    def build(cls, earth_rate_ned, gravity_ned, T: float) -> Discretisation:
        A = navigation_block(earth_rate_ned, gravity_ned)
        # expm([[A, I], [0, 0]] T) = [[e^{AT}, Γ], [0, I]]  (Van Loan)
        M = np.zeros((12, 12))
        M[:6, :6] = A
        M[:6, 6:] = np.eye(6)
        E = expm(M * T)
        return cls(T=T, Phi_A=E[:6, :6].copy(), Gamma=E[:6, 6:].copy())

    def transition(self, C_ned_from_body: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Φ for the INS attitude(s) ``C_ned_from_body`` (..., 3, 3) → (..., 12, 12)."""
        C = np.asarray(C_ned_from_body)
        if out is None:
            out = np.zeros(C.shape[:-2] + (12, 12))
            out[..., 6:, 6:] = np.eye(6)
        out[..., :6, :6] = self.Phi_A
        G = self.Gamma
        # Γ B(D) = [[Γ11 D, −Γ12 D], [Γ21 D, −Γ22 D]]
        out[..., 0:3, 6:9] = G[0:3, 0:3] @ C
        out[..., 0:3, 9:12] = -(G[0:3, 3:6] @ C)
        out[..., 3:6, 6:9] = G[3:6, 0:3] @ C
        out[..., 3:6, 9:12] = -(G[3:6, 3:6] @ C)
        return out


    def new_rows(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Buffers for ``G = [Φ_A  M]`` (shape + (6, 12)) and ``Gᵀ`` (shape + (12, 6)), with the
        constant ``Φ_A`` part filled in (the M part is written by :meth:`transition_rows`)."""
        G = np.zeros(shape + (6, 12))
        GT = np.zeros(shape + (12, 6))
        G[..., :, 0:6] = self.Phi_A
        GT[..., 0:6, :] = self.Phi_A.T
        return G, GT

    def transition_rows(self, C_soa: np.ndarray, G: np.ndarray, GT: np.ndarray) -> None:
        """Write ``M = Γ B(D)`` into the top block row ``G = [Φ_A  M]`` of Φ and into ``Gᵀ``.

        Parameters
        ----------
        C_soa : ndarray, shape (3, 3, *S)
            DCMs ``D = C_ned_from_body`` in structure-of-arrays layout (``C_soa[i, j]`` is the
            element (i, j) of every matrix).
        G, GT : ndarray, shapes S + (6, 12) and S + (12, 6)
            From :meth:`new_rows`. ``M[i, j] = Σ_k Γ[i, k] B(D)[k, j]`` is summed in the fixed
            order k = 0, 1, 2 (elementwise, the same bits for a run whatever the batch).
        """
        nd = C_soa.ndim - 2
        M = np.zeros((6, 6) + C_soa.shape[2:])
        blocks = ((slice(0, 3), slice(0, 3), self.Gamma[0:3, 0:3]),
                  (slice(0, 3), slice(3, 6), -self.Gamma[0:3, 3:6]),
                  (slice(3, 6), slice(0, 3), self.Gamma[3:6, 0:3]),
                  (slice(3, 6), slice(3, 6), -self.Gamma[3:6, 3:6]))
        ex = (slice(None), None) + (None,) * nd          # Γ[:, k] broadcast over (j, *S)
        t = np.empty((3, 3) + C_soa.shape[2:])
        for rows, cols, g in blocks:
            if not np.any(g):
                continue                                  # Γ21 = 0 exactly (block triangular A)
            out = M[rows, cols]
            np.multiply(g[:, 0][ex], C_soa[0][None], out=out)
            for k in (1, 2):
                np.multiply(g[:, k][ex], C_soa[k][None], out=t)
                out += t
        G[..., :, 6:12] = M.transpose(tuple(range(2, 2 + nd)) + (0, 1))
        GT[..., 6:12, :] = np.swapaxes(G[..., :, 6:12], -1, -2)      # AoS → AoS: cheaper


def propagate_state(x0: np.ndarray, F: np.ndarray, t: float) -> np.ndarray:
    """Reference solution ``expm(F t) x0`` of the error model (used by tests and analyses)."""
    return expm(F * t) @ x0
