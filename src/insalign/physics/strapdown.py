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

      Δv_b = ΣΔβ + ½ θ × ΣΔβ + ⅙ θ × (θ × ΣΔβ) + (c·α) × Δβ4 + (c·Δβ) × α4   (θ = Σα_j)
      v_k  = v_{k−1} + (I − ½[ζ×]) C_{k−1} Δv_b + (g_NED − 2 Ω_NED × v_{k−1}) Δt

  Both the body rotation term ½ θ×Δv and the frame-rotation term −½ ζ× are kept: at rest they
  cancel, while keeping only one would create a false acceleration of ≈ 1.3 µg.
  The second-order rotation term ⅙ θ×(θ×Δv) (Savage, Strapdown Analytics §7.2) is negligible at
  rest (θ ≈ 3e-6 rad) but not on a turntable: without it a 180° roll slew at 10 °/s, where the
  specific force turns in the body, leaves 1.4 mm/s of velocity error (θ = 7e-3 rad per step;
  ⅙ θ² |Δv| ≈ 3 µm/s per step, always along f); with it, tests/test_motion.py.

Two forms of the same mechanisation: :class:`StrapdownINS` (plain numpy, a batch of runs,
the readable reference) and :func:`step_lanes` / :func:`reset_lanes` (compiled, a block of W
runs on the last axis, used by the engine). ``tests/test_kernels.py`` holds them equal.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from insalign.core.jit import kernel
from insalign.core.rotations import (
    C_from_quat,
    C_from_quat_lanes,
    cross,
    quat_conjugate,
    quat_from_C,
    quat_from_rotvec,
    quat_from_rotvec_lanes,
    quat_multiply,
    quat_multiply_lanes,
    quat_normalise_lanes,
)

#: Optimal 4-sample coning/sculling coefficients multiplying (α1, α2, α3), crossed with α4.
CONING_4 = np.array([54.0, 92.0, 214.0]) / 105.0


class Mechanisation(NamedTuple):
    """Constants of the mechanisation at a fixed site (SI, NED)."""

    coning: bool                  #: 4-sample coning/sculling corrections on (else one-sample sums)
    coning_coeff: np.ndarray      #: (3,) CONING_4
    q_frame: np.ndarray           #: (4,) q(−ζ): rotation of the navigation frame over one step
    zeta: np.ndarray              #: (3,) ζ = Ω_NED Δt, rad
    two_omega: np.ndarray         #: (3,) 2 Ω_NED, rad/s (Coriolis)
    g_ned: np.ndarray             #: (3,) gravity, m/s²
    dt: float                     #: output period Δt, s

    @classmethod
    def at_rest(cls, gravity_ned, earth_rate_ned, step_dt_s: float, coning: bool = True) -> Mechanisation:
        w = np.asarray(earth_rate_ned, float)
        zeta = w * step_dt_s
        return cls(bool(coning), CONING_4.copy(), quat_conjugate(quat_from_rotvec(zeta)), zeta,
                   2.0 * w, np.asarray(gravity_ned, float).copy(), float(step_dt_s))


def step_increments(dtheta: np.ndarray, dv: np.ndarray, coning: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Rotation vector φ (rad) and body velocity increment Δv_b (m/s) of one step from its four
    sub-increments (B, 4, 3) each: the coning and sculling corrections of the module docstring."""
    theta = dtheta[:, 0] + dtheta[:, 1] + dtheta[:, 2] + dtheta[:, 3]
    dvel = dv[:, 0] + dv[:, 1] + dv[:, 2] + dv[:, 3]
    dv_b = dvel + 0.5 * cross(theta, dvel) + cross(theta, cross(theta, dvel)) / 6.0
    phi = theta.copy()
    if coning:
        c1, c2, c3 = CONING_4
        ca = c1 * dtheta[:, 0] + c2 * dtheta[:, 1] + c3 * dtheta[:, 2]
        cv = c1 * dv[:, 0] + c2 * dv[:, 1] + c3 * dv[:, 2]
        dv_b += cross(ca, dv[:, 3]) + cross(cv, dtheta[:, 3])
        phi += cross(ca, dtheta[:, 3])
    return phi, dv_b


def mechanise(mech: Mechanisation, q, C, v, dtheta, dv):
    """One output step of the mechanisation (plain form): the state ``q_ned_from_body`` (B, 4),
    ``C_ned_from_body`` (B, 3, 3) (the attitude at the start of the step) and ``v_ned`` (B, 3)
    m/s, with the step's four sub-increments dtheta, dv (B, 4, 3) rad, m/s. Returns new q, C, v."""
    phi, dv_b = step_increments(dtheta, dv, mech.coning)
    q = quat_multiply(mech.q_frame, quat_multiply(q, quat_from_rotvec(phi)))
    q /= np.sqrt((q * q).sum(axis=-1))[:, None]
    # velocity with the attitude at the start of the step, then the frame-rotation term −½[ζ×]
    dv_n = (C @ dv_b[..., None])[..., 0]
    dv_n -= 0.5 * cross(np.broadcast_to(mech.zeta, dv_n.shape), dv_n)
    coriolis = cross(np.broadcast_to(mech.two_omega, v.shape), v)
    v = v + ((mech.g_ned - coriolis) * mech.dt + dv_n)
    return q, C_from_quat(q), v


def rotate_navigation_side(q, psi):
    """``D_p^b ← exp([ψ×]) D_p^b`` for q_ned_from_body (B, 4) and ψ (B, 3) rad: the EKF's attitude
    reset (rotation on the navigation side, the left of body→NED), renormalised."""
    q = quat_multiply(quat_from_rotvec(psi), q)
    q /= np.sqrt((q * q).sum(axis=-1))[:, None]
    return q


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

    State: ``q_ned_from_body`` (B, 4), ``C_ned_from_body`` (B, 3, 3), ``v_ned`` (B, 3).
    """

    def __init__(self, C_ned_from_body, gravity_ned, earth_rate_ned, step_dt_s, coning=True):
        C0 = np.asarray(C_ned_from_body, float)
        if C0.ndim != 3:
            raise ValueError("C_ned_from_body must have shape (B, 3, 3)")
        self.mech = Mechanisation.at_rest(gravity_ned, earth_rate_ned, step_dt_s, coning)
        self.q_ned_from_body = quat_from_C(C0)
        self.C_ned_from_body = C_from_quat(self.q_ned_from_body)
        self.v_ned = np.zeros((C0.shape[0], 3))

    def step(self, dtheta: np.ndarray, dv: np.ndarray) -> None:
        """Advance one output step with the increments (B, 4, 3) of its four IMU samples (rad, m/s)."""
        dtheta, dv = np.asarray(dtheta, float), np.asarray(dv, float)
        if dtheta.shape[-2] != 4:
            raise ValueError("the strapdown algorithm takes 4 sub-increments per step")
        B = self.v_ned.shape[0]
        dtheta, dv = np.broadcast_to(dtheta, (B, 4, 3)), np.broadcast_to(dv, (B, 4, 3))
        self.q_ned_from_body, self.C_ned_from_body, self.v_ned = mechanise(
            self.mech, self.q_ned_from_body, self.C_ned_from_body, self.v_ned, dtheta, dv)

    def reset(self, misalignment_ned: np.ndarray | None = None, zero_velocity: bool = False) -> None:
        """EKF reset: remove an estimated misalignment ψ̂ (rad, NED) and/or zero the velocity.

        With ``D_p^t = I − [ψ×]`` the corrected attitude is ``D_p^b ← exp([ψ̂×]) D_p^b``
        (rotation applied on the navigation side, i.e. the left of body→NED).
        """
        if misalignment_ned is not None:
            psi = np.broadcast_to(np.asarray(misalignment_ned, float), self.v_ned.shape)
            self.q_ned_from_body = rotate_navigation_side(self.q_ned_from_body, psi)
            self.C_ned_from_body = C_from_quat(self.q_ned_from_body)
        if zero_velocity:
            self.v_ned = np.zeros_like(self.v_ned)


# --- compiled per-lane forms ---------------------------------------------------------------------

@kernel
def step_lanes(mech, a, f, q, C, v, phi, dv_b, r, W):
    """:meth:`StrapdownINS.step` for a block of W runs.

    a, f (4, 3, W): the step's angular and velocity sub-increments; q (4, W), C (3, 3, W),
    v (3, W): the state, updated in place (C must hold the attitude at the start of the step);
    phi, dv_b (3, W), r (4, W): work arrays.
    """
    c1, c2, c3 = mech.coning_coeff[0], mech.coning_coeff[1], mech.coning_coeff[2]
    for w in range(W):
        th0 = a[0, 0, w] + a[1, 0, w] + a[2, 0, w] + a[3, 0, w]
        th1 = a[0, 1, w] + a[1, 1, w] + a[2, 1, w] + a[3, 1, w]
        th2 = a[0, 2, w] + a[1, 2, w] + a[2, 2, w] + a[3, 2, w]
        dl0 = f[0, 0, w] + f[1, 0, w] + f[2, 0, w] + f[3, 0, w]
        dl1 = f[0, 1, w] + f[1, 1, w] + f[2, 1, w] + f[3, 1, w]
        dl2 = f[0, 2, w] + f[1, 2, w] + f[2, 2, w] + f[3, 2, w]
        x0 = th1 * dl2 - th2 * dl1                   # θ × Δv
        x1 = th2 * dl0 - th0 * dl2
        x2 = th0 * dl1 - th1 * dl0
        b0 = dl0 + 0.5 * x0 + (th1 * x2 - th2 * x1) / 6.0
        b1 = dl1 + 0.5 * x1 + (th2 * x0 - th0 * x2) / 6.0
        b2 = dl2 + 0.5 * x2 + (th0 * x1 - th1 * x0) / 6.0
        if mech.coning:
            ca0 = c1 * a[0, 0, w] + c2 * a[1, 0, w] + c3 * a[2, 0, w]
            ca1 = c1 * a[0, 1, w] + c2 * a[1, 1, w] + c3 * a[2, 1, w]
            ca2 = c1 * a[0, 2, w] + c2 * a[1, 2, w] + c3 * a[2, 2, w]
            cv0 = c1 * f[0, 0, w] + c2 * f[1, 0, w] + c3 * f[2, 0, w]
            cv1 = c1 * f[0, 1, w] + c2 * f[1, 1, w] + c3 * f[2, 1, w]
            cv2 = c1 * f[0, 2, w] + c2 * f[1, 2, w] + c3 * f[2, 2, w]
            a40, a41, a42 = a[3, 0, w], a[3, 1, w], a[3, 2, w]
            v40, v41, v42 = f[3, 0, w], f[3, 1, w], f[3, 2, w]
            b0 += (ca1 * v42 - ca2 * v41) + (cv1 * a42 - cv2 * a41)
            b1 += (ca2 * v40 - ca0 * v42) + (cv2 * a40 - cv0 * a42)
            b2 += (ca0 * v41 - ca1 * v40) + (cv0 * a41 - cv1 * a40)
            th0 += ca1 * a42 - ca2 * a41
            th1 += ca2 * a40 - ca0 * a42
            th2 += ca0 * a41 - ca1 * a40
        phi[0, w], phi[1, w], phi[2, w] = th0, th1, th2
        dv_b[0, w], dv_b[1, w], dv_b[2, w] = b0, b1, b2
    # attitude: q ← q(−ζ) ⊗ q ⊗ q(φ), normalised
    quat_from_rotvec_lanes(phi, r, W)
    quat_multiply_lanes(q, r, q, W)
    lw, lx, ly, lz = mech.q_frame[0], mech.q_frame[1], mech.q_frame[2], mech.q_frame[3]
    for w in range(W):
        qw, qx, qy, qz = q[0, w], q[1, w], q[2, w], q[3, w]
        q[0, w] = lw * qw - lx * qx - ly * qy - lz * qz
        q[1, w] = lw * qx + lx * qw + ly * qz - lz * qy
        q[2, w] = lw * qy - lx * qz + ly * qw + lz * qx
        q[3, w] = lw * qz + lx * qy - ly * qx + lz * qw
    quat_normalise_lanes(q, W)
    # velocity with the attitude at the start of the step
    z0, z1, z2 = mech.zeta[0], mech.zeta[1], mech.zeta[2]
    o0, o1, o2 = mech.two_omega[0], mech.two_omega[1], mech.two_omega[2]
    g0, g1, g2 = mech.g_ned[0], mech.g_ned[1], mech.g_ned[2]
    dt = mech.dt
    for w in range(W):
        b0, b1, b2 = dv_b[0, w], dv_b[1, w], dv_b[2, w]
        d0 = C[0, 0, w] * b0 + C[0, 1, w] * b1 + C[0, 2, w] * b2
        d1 = C[1, 0, w] * b0 + C[1, 1, w] * b1 + C[1, 2, w] * b2
        d2 = C[2, 0, w] * b0 + C[2, 1, w] * b1 + C[2, 2, w] * b2
        e0 = d0 - 0.5 * (z1 * d2 - z2 * d1)
        e1 = d1 - 0.5 * (z2 * d0 - z0 * d2)
        e2 = d2 - 0.5 * (z0 * d1 - z1 * d0)
        v0, v1, v2 = v[0, w], v[1, w], v[2, w]
        c0 = o1 * v2 - o2 * v1
        c1_ = o2 * v0 - o0 * v2
        c2_ = o0 * v1 - o1 * v0
        v[0, w] = v0 + ((g0 - c0) * dt + e0)
        v[1, w] = v1 + ((g1 - c1_) * dt + e1)
        v[2, w] = v2 + ((g2 - c2_) * dt + e2)
    C_from_quat_lanes(q, C, W)


@kernel
def reset_lanes(psi, q, C, r, W):
    """:meth:`StrapdownINS.reset` of the attitude for W runs: ``q ← q(ψ̂) ⊗ q``, normalised;
    psi (3, W) rad, r (4, W) work."""
    quat_from_rotvec_lanes(psi, r, W)
    quat_multiply_lanes(r, q, q, W)
    quat_normalise_lanes(q, W)
    C_from_quat_lanes(q, C, W)


def step_lanes_numpy(mech, a, f, q, C, v, phi, dv_b, r, W):
    """Plain twin of :func:`step_lanes`: :func:`mechanise` over the lanes."""
    # batch-first copies: numpy's matmul then takes the same (BLAS) path as StrapdownINS.step
    qn, Cn, vn = mechanise(mech, *(np.ascontiguousarray(np.moveaxis(x, -1, 0)) for x in (q, C, v, a, f)))
    q[...], C[...], v[...] = np.moveaxis(qn, 0, -1), np.moveaxis(Cn, 0, -1), np.moveaxis(vn, 0, -1)


def reset_lanes_numpy(psi, q, C, r, W):
    """Plain twin of :func:`reset_lanes`: :func:`rotate_navigation_side` over the lanes."""
    qn = rotate_navigation_side(*(np.ascontiguousarray(np.moveaxis(x, -1, 0)) for x in (q, psi)))
    q[...], C[...] = np.moveaxis(qn, 0, -1), np.moveaxis(C_from_quat(qn), 0, -1)
