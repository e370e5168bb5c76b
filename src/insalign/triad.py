"""TRIAD coarse alignment from window-averaged accelerometer and gyro outputs.

Reference vectors in NED: specific force ``−g_NED`` (primary, trusted fully) and Earth rate
``Ω_NED``; body vectors: the window means of the measured specific force and angular rate.
With perfect sensors the result is exact. To first order its error (ψ of the computed frame)
is ``ψ_N = ∇_E/g, ψ_E = −∇_N/g, ψ_D = ε_E/(Ω cos λ) − tan λ ∇_E/g`` (∇, ε resolved in NED).
"""

from __future__ import annotations

import numpy as np


def _triad_frame(v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """Orthonormal triad [t1 t2 t3] as columns: t1 ∥ v1, t2 ∥ v1×v2, t3 = t1×t2; shape (..., 3, 3)."""
    t1 = v1 / np.linalg.norm(v1, axis=-1, keepdims=True)
    t2 = np.cross(v1, v2)
    t2 /= np.linalg.norm(t2, axis=-1, keepdims=True)
    t3 = np.cross(t1, t2)
    return np.stack([t1, t2, t3], axis=-1)


def triad(f_body: np.ndarray, w_body: np.ndarray, f_ned: np.ndarray, w_ned: np.ndarray) -> np.ndarray:
    """Body-to-NED DCM ``C_ned_from_body`` (the INS's initial ``D_p^b``) from two vector pairs.

    Parameters
    ----------
    f_body, w_body : ndarray, shape (..., 3)
        Mean specific force (m/s²) and angular rate (rad/s) measured in body axes.
    f_ned, w_ned : ndarray, shape (3,)
        The same vectors in NED: ``−g_NED`` and ``Ω_NED``.
    """
    Mb = _triad_frame(f_body, w_body)
    Mn = _triad_frame(np.broadcast_to(f_ned, np.shape(f_body)), np.broadcast_to(w_ned, np.shape(w_body)))
    return Mn @ np.swapaxes(Mb, -1, -2)


def triad_from_increments(dtheta: np.ndarray, dv: np.ndarray, imu_dt_s: float,
                          gravity_ned: np.ndarray, earth_rate_ned: np.ndarray) -> np.ndarray:
    """TRIAD over a window of increments, shape (B, n, 3) each; returns (B, 3, 3) ``C_ned_from_body``."""
    n = dtheta.shape[-2]
    f_b, w_b = np.zeros(dv.shape[:-2] + (3,)), np.zeros(dtheta.shape[:-2] + (3,))
    for j in range(n):  # sequential sums: the same bits for a run whatever the batch layout
        f_b += dv[..., j, :]
        w_b += dtheta[..., j, :]
    f_b /= n * imu_dt_s
    w_b /= n * imu_dt_s
    return triad(f_b, w_b, -np.asarray(gravity_ned), np.asarray(earth_rate_ned))
