"""Four-sample strapdown INS (attitude and velocity; position known and fixed).

Each 25 Hz step consumes 4 increments (α_j, Δβ_j), j = 1..4, of the 100 Hz IMU:

* Attitude (body→NED quaternion ``q_ned_from_body``, the assignment's ``D_p^b``)::

      φ  = Σα_j + (54 α1 + 92 α2 + 214 α3)/105 × α4          (4-sample coning correction)
      ζ  = Ω_NED Δt                                            (navigation-frame rotation)
      q_k = q(−ζ) ⊗ q_{k−1} ⊗ q(φ)

  The coning coefficients are the optimal 4-sample set of Ignagni (1990, "Optimal strapdown
  attitude integration algorithms", JGCD 13(2)) as tabulated by Yan (PSINS) and Savage
  (Strapdown Analytics §7): they minimise the coning error for pure coning motion. The
  course's "Salychev 4-sample" formula was not available to us; Salychev's book uses a
  4-sample rotation-vector algorithm of the same family. Only a coning test can tell a
  coning algorithm apart, see ``tests/test_strapdown.py``.

* Velocity (NED, transport rate ρ = 0 because the position is fixed and known)::

      Δv_b = ΣΔβ_j + ½ (Σα_j) × (ΣΔβ_j) + (c·α) × Δβ4 + (c·Δβ) × α4     (rotation + sculling)
      v_k  = v_{k−1} + (I − ½[ζ×]) C_{k−1} Δv_b + (g_NED − 2 Ω_NED × v_{k−1}) Δt

  Both the body rotation term ½ θ×Δv and the frame-rotation term −½ ζ× are kept: at rest they
  cancel, while keeping only one would create a false acceleration of ≈ 1.3 µg.
"""

from __future__ import annotations

import numpy as np

from .rotations import (
    C_from_quat,
    cross,
    quat_conjugate,
    quat_from_C,
    quat_from_rotvec,
    quat_multiply,
)

#: Optimal 4-sample coning/sculling coefficients multiplying (α1, α2, α3), crossed with α4.
CONING_4 = np.array([54.0, 92.0, 214.0]) / 105.0


def coning_rotation_vector(dtheta: np.ndarray, coning: bool = True) -> np.ndarray:
    """Rotation vector (rad) of one step from its sub-increments, shape (B, n, 3) → (B, 3).

    With ``coning=False`` (or one sample) this is the one-sample update ``Σα``.
    """
    phi = _sum4(dtheta) if dtheta.shape[-2] == 4 else dtheta.sum(axis=-2)
    if coning and dtheta.shape[-2] == 4:
        phi += cross(_coning_sum(dtheta), dtheta[..., 3, :])
    return phi


def _sum4(x: np.ndarray) -> np.ndarray:
    """Sum of the 4 sub-samples in a fixed order (bit-identical whatever the batch layout)."""
    return x[..., 0, :] + x[..., 1, :] + x[..., 2, :] + x[..., 3, :]


def _coning_sum(x: np.ndarray) -> np.ndarray:
    """(54 x1 + 92 x2 + 214 x3)/105 over the sub-sample axis (-2)."""
    c1, c2, c3 = CONING_4
    return c1 * x[..., 0, :] + c2 * x[..., 1, :] + c3 * x[..., 2, :]


class StrapdownINS:
    """Batched attitude/velocity mechanisation in the local NED frame at a fixed position.

    Parameters
    ----------
    C_ned_from_body : ndarray, shape (B, 3, 3)
        Initial attitude ``D_p^b`` (from TRIAD or given).
    gravity_ned : ndarray, shape (3,)
        ``g_NED``, m/s².
    earth_rate_ned : ndarray, shape (3,)
        ``Ω_NED``, rad/s.
    step_dt_s : float
        Output period Δt (4 IMU periods), s.
    """

    def __init__(self, C_ned_from_body, gravity_ned, earth_rate_ned, step_dt_s, coning=True):
        C0 = np.asarray(C_ned_from_body, float)
        self.q_ned_from_body = quat_from_C(C0)
        self.v_ned = np.zeros(C0.shape[:-2] + (3,))
        self.C_ned_from_body = C_from_quat(self.q_ned_from_body)
        self.dt = step_dt_s
        self.g_ned = np.asarray(gravity_ned, float)
        self.w_ned = np.asarray(earth_rate_ned, float)
        self.coning = coning
        zeta = self.w_ned * step_dt_s
        self._zeta = zeta                                   # frame rotation −½[ζ×] in the velocity update
        self._q_nav = quat_conjugate(quat_from_rotvec(zeta))  # q(−ζ)
        self._two_omega = 2.0 * self.w_ned

    def step(self, dtheta: np.ndarray, dv: np.ndarray) -> None:
        """Advance one output step with increments of shape (B, 4, 3) (rad, m/s)."""
        theta = _sum4(dtheta)
        dvel = _sum4(dv)
        dv_b = dvel + 0.5 * cross(theta, dvel)
        if self.coning and dtheta.shape[-2] == 4:
            ca, cv = _coning_sum(dtheta), _coning_sum(dv)
            a4, v4 = dtheta[..., 3, :], dv[..., 3, :]
            dv_b += cross(ca, v4) + cross(cv, a4)
            phi = theta + cross(ca, a4)
        else:
            phi = theta
        # velocity with the attitude at the start of the step
        C = self.C_ned_from_body
        dv_n = C[..., 0] * dv_b[..., 0:1] + C[..., 1] * dv_b[..., 1:2] + C[..., 2] * dv_b[..., 2:3]
        dv_n -= 0.5 * cross(self._zeta, dv_n)
        coriolis = cross(self._two_omega, self.v_ned)
        self.v_ned += dv_n + (self.g_ned - coriolis) * self.dt
        # attitude: body rotation on the right, navigation-frame rotation on the left
        q = quat_multiply(self._q_nav, quat_multiply(self.q_ned_from_body, quat_from_rotvec(phi)))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        self.q_ned_from_body = q
        self.C_ned_from_body = C_from_quat(q)

    def reset(self, misalignment_ned: np.ndarray | None = None, zero_velocity: bool = False) -> None:
        """EKF reset: remove an estimated misalignment ψ̂ (rad, NED) and/or zero the velocity.

        With ``D_p^t = I − [ψ×]`` the corrected attitude is ``D_p^b ← exp([ψ̂×]) D_p^b``
        (rotation applied on the navigation side, i.e. the left of body→NED).
        """
        if misalignment_ned is not None:
            q = quat_multiply(quat_from_rotvec(misalignment_ned), self.q_ned_from_body)
            q /= np.linalg.norm(q, axis=-1, keepdims=True)
            self.q_ned_from_body = q
            self.C_ned_from_body = C_from_quat(q)
        if zero_velocity:
            self.v_ned[...] = 0.0
