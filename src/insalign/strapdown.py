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
    quat_conjugate,
    quat_from_C,
    quat_from_rotvec,
    quat_left_matrix,
    quat_multiply,
)

#: Optimal 4-sample coning/sculling coefficients multiplying (α1, α2, α3), crossed with α4.
CONING_4 = np.array([54.0, 92.0, 214.0]) / 105.0


def coning_rotation_vector(dtheta: np.ndarray, coning: bool = True) -> np.ndarray:
    """Rotation vector (rad) of one step from its sub-increments, shape (B, n, 3) → (B, 3).

    With ``coning=False`` (or one sample) this is the one-sample update ``Σα``.
    """
    phi = dtheta.sum(axis=-2)
    if coning and dtheta.shape[-2] == 4:
        c = np.tensordot(CONING_4, dtheta[..., :3, :], axes=([0], [-2]))
        phi += np.cross(c, dtheta[..., 3, :])
    return phi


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
        # q(−ζ) ⊗ q as a constant 4×4 matrix acting on q
        self._L_nav = quat_left_matrix(quat_conjugate(quat_from_rotvec(zeta)))
        # (I − ½[ζ×]) as a matrix
        zx = np.array([[0, -zeta[2], zeta[1]], [zeta[2], 0, -zeta[0]], [-zeta[1], zeta[0], 0]])
        self._frame_rot = np.eye(3) - 0.5 * zx
        self._two_omega = 2.0 * self.w_ned

    def step(self, dtheta: np.ndarray, dv: np.ndarray) -> None:
        """Advance one output step with increments of shape (B, 4, 3) (rad, m/s)."""
        theta = dtheta.sum(axis=-2)
        dvel = dv.sum(axis=-2)
        dv_b = dvel + 0.5 * np.cross(theta, dvel)
        if self.coning and dtheta.shape[-2] == 4:
            ca = np.tensordot(CONING_4, dtheta[..., :3, :], axes=([0], [-2]))
            cv = np.tensordot(CONING_4, dv[..., :3, :], axes=([0], [-2]))
            dv_b += np.cross(ca, dv[..., 3, :]) + np.cross(cv, dtheta[..., 3, :])
            phi = theta + np.cross(ca, dtheta[..., 3, :])
        else:
            phi = theta
        # velocity with the attitude at the start of the step
        dv_n = np.matmul(self.C_ned_from_body, dv_b[..., None])[..., 0] @ self._frame_rot.T
        coriolis = np.cross(self._two_omega, self.v_ned)
        self.v_ned += dv_n + (self.g_ned - coriolis) * self.dt
        # attitude: body rotation on the right, navigation-frame rotation on the left
        q = self.q_ned_from_body @ self._L_nav.T
        q = quat_multiply(q, quat_from_rotvec(phi))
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
