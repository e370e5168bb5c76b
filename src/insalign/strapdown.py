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

Implementation (see ``docs/performance.md``): the state is stored as structure of arrays (component
axis first, run axis last) and :meth:`StrapdownINS.advance` moves a whole chunk of n steps at once.
Everything that depends only on the increments (coning/sculling sums, q(φ)) is computed for the
chunk in bulk; the quaternion recursion runs as ``p_j = p_{j−1} ⊗ q(φ_j)`` (body side only,
normalised every step), and the navigation-frame rotation, which commutes with it, is applied
afterwards in bulk: ``q_j = q(−j ζ) ⊗ p_j`` — the same product ``q(−ζ) ⊗ … ⊗ q(φ_j)`` as the
step-by-step form. The chain is re-anchored (``p ← q_j/|q_j|``, j ← 0) every :data:`ANCHOR`
steps and at every reset, i.e. at fixed step counts: the arithmetic of a run never depends on
how its steps are cut into chunks (which depends on the batch size). The velocity recursion is
step by step, with the DCMs of the chunk computed in bulk. :meth:`StrapdownINS.step` is
``advance`` with n = 1.
"""

from __future__ import annotations

import numpy as np

from .rotations import (
    C_from_quat_soa,
    cross_soa,
    quat_conjugate,
    quat_from_C,
    quat_from_rotvec,
    quat_from_rotvec_soa,
    quat_multiply_soa,
)

#: Optimal 4-sample coning/sculling coefficients multiplying (α1, α2, α3), crossed with α4.
CONING_4 = np.array([54.0, 92.0, 214.0]) / 105.0

#: Steps between re-anchorings of the body-side quaternion chain (a fixed count: see above).
ANCHOR = 64


def coning_rotation_vector(dtheta: np.ndarray, coning: bool = True) -> np.ndarray:
    """Rotation vector (rad) of one step from its sub-increments, shape (B, n, 3) → (B, 3).

    With ``coning=False`` (or one sample) this is the one-sample update ``Σα``.
    """
    from .rotations import cross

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


def _sum4_soa(x: np.ndarray) -> np.ndarray:
    """``((x1 + x2) + x3) + x4`` over axis 2 of a (3, n, 4, B) array → (3, n, B)."""
    s = x[:, :, 0] + x[:, :, 1]
    s += x[:, :, 2]
    s += x[:, :, 3]
    return s


def _coning_sum_soa(x: np.ndarray) -> np.ndarray:
    c1, c2, c3 = CONING_4
    s = c1 * x[:, :, 0]
    s += c2 * x[:, :, 1]
    s += c3 * x[:, :, 2]
    return s


def _normalise(q: np.ndarray, t: np.ndarray, ns: np.ndarray) -> None:
    """``q /= |q|`` in place for a (4, …) array, sum in the fixed order ((w² + x²) + y²) + z²."""
    np.multiply(q, q, out=t)
    np.add(t[0], t[1], out=ns)
    ns += t[2]
    ns += t[3]
    np.sqrt(ns, out=ns)
    q /= ns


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

    ``q_ned_from_body`` (B, 4), ``C_ned_from_body`` (B, 3, 3) and ``v_ned`` (B, 3) are views of
    the structure-of-arrays state (``_q`` (4, B), ``_C`` (3, 3, B), ``_v`` (3, B)).
    """

    def __init__(self, C_ned_from_body, gravity_ned, earth_rate_ned, step_dt_s, coning=True):
        C0 = np.asarray(C_ned_from_body, float)
        if C0.ndim != 3:
            raise ValueError("C_ned_from_body must have shape (B, 3, 3)")
        self._q = np.ascontiguousarray(quat_from_C(C0).T)          # (4, B)
        self._C = C_from_quat_soa(self._q)                          # (3, 3, B)
        self._v = np.zeros((3, C0.shape[0]))                        # (3, B)
        self.dt = step_dt_s
        self.g_ned = np.asarray(gravity_ned, float)
        self.w_ned = np.asarray(earth_rate_ned, float)
        self.coning = coning
        zeta = self.w_ned * step_dt_s
        self._zeta = zeta                                   # frame rotation −½[ζ×] in the velocity update
        self._q_nav = quat_conjugate(quat_from_rotvec(zeta))  # q(−ζ)
        self._nav_rotvec = -zeta                            # attitude: q(−i ζ) after i steps
        self._two_omega = 2.0 * self.w_ned
        i = np.arange(1, ANCHOR + 1, dtype=float)[:, None]
        self._nav = np.ascontiguousarray(quat_from_rotvec(i * self._nav_rotvec).T)   # q(−j ζ), j = 1..ANCHOR
        self._p = self._q.copy()                                # body-side chain since the anchor
        self._j = 0                                             # steps since the anchor

    # --- array-of-structures views of the state ----------------------------------------------
    @property
    def q_ned_from_body(self) -> np.ndarray:
        return self._q.T

    @property
    def C_ned_from_body(self) -> np.ndarray:
        return self._C.transpose(2, 0, 1)

    @property
    def v_ned(self) -> np.ndarray:
        return self._v.T

    @v_ned.setter
    def v_ned(self, value) -> None:
        value = np.asarray(value, float)
        if not np.shares_memory(value, self._v):
            self._v[...] = value.T

    def step(self, dtheta: np.ndarray, dv: np.ndarray) -> None:
        """Advance one output step with increments of shape (B, 4, 3) (rad, m/s)."""
        dtheta, dv = np.asarray(dtheta, float), np.asarray(dv, float)
        if dtheta.shape[-2] != 4:
            raise ValueError("the strapdown algorithm takes 4 sub-increments per step")
        B = self._v.shape[1]
        a = np.broadcast_to(dtheta, (B, 4, 3)).T[:, None]         # (3, 1, 4, B)
        f = np.broadcast_to(dv, (B, 4, 3)).T[:, None]
        self.advance(a, f)

    def advance(self, a: np.ndarray, f: np.ndarray):
        """Advance n steps with increments in structure-of-arrays layout.

        Parameters
        ----------
        a, f : ndarray, shape (3, n, 4, B)
            Angular (rad) and velocity (m/s) increments: component, step, sub-sample, run.

        Returns
        -------
        q : ndarray, shape (4, n, B)
            Attitude quaternion after each step.
        C : ndarray, shape (3, 3, n + 1, B)
            DCMs; ``C[:, :, 0]`` is the attitude before the chunk, ``C[:, :, i]`` after step i.
        v : ndarray, shape (3, n, B)
            Velocity after each step.
        """
        n, B = a.shape[1], a.shape[3]
        # ---- increments only: bulk over the chunk ----
        theta = _sum4_soa(a)
        dvel = _sum4_soa(f)
        dv_b = cross_soa(theta, dvel)
        dv_b *= 0.5
        dv_b += dvel
        if self.coning:
            ca, cv = _coning_sum_soa(a), _coning_sum_soa(f)
            a4, v4 = a[:, :, 3], f[:, :, 3]
            scul = cross_soa(ca, v4)
            scul += cross_soa(cv, a4)
            dv_b += scul
            phi = cross_soa(ca, a4)
            phi += theta
        else:
            phi = theta
        r = quat_from_rotvec_soa(phi)                                 # (4, n, B)
        # columns of the right-multiplication matrix: p ⊗ r = Σ_j p_j col_j(r)
        rw, rx, ry, rz = r
        cols = np.empty((3, 4, n, B))
        c1, c2, c3 = cols
        c1[0], c1[1], c1[2], c1[3] = -rx, rw, -rz, ry
        c2[0], c2[1], c2[2], c2[3] = -ry, rz, rw, -rx
        c3[0], c3[1], c3[2], c3[3] = -rz, -ry, rx, rw
        # ---- body-side quaternion recursion, normalised every step ----
        p_hist = np.empty((4, n, B))
        nav_idx = np.empty(n, dtype=np.intp)
        t = np.empty((4, B))
        ns = np.empty(B)
        p, j = self._p, self._j
        for i in range(n):
            pn = p_hist[:, i]
            np.multiply(r[:, i], p[0], out=pn)
            np.multiply(c1[:, i], p[1], out=t)
            pn += t
            np.multiply(c2[:, i], p[2], out=t)
            pn += t
            np.multiply(c3[:, i], p[3], out=t)
            pn += t
            _normalise(pn, t, ns)
            nav_idx[i] = j
            j += 1
            p = pn
            if j == ANCHOR:                                   # re-anchor at a fixed step count
                p = quat_multiply_soa(self._nav[:, j - 1, None], pn)
                _normalise(p, t, ns)
                j = 0
        self._p, self._j = p.copy(), j
        # ---- navigation-frame rotation, DCMs: bulk ----
        q_hist = quat_multiply_soa(self._nav[:, nav_idx, None], p_hist)
        C = np.empty((3, 3, n + 1, B))
        C[:, :, 0] = self._C
        C_from_quat_soa(q_hist, out=C[:, :, 1:])
        # ---- velocity with the attitude at the start of each step ----
        Cp = C[:, :, :n]
        dv_n = Cp[:, 0] * dv_b[0]
        dv_n += Cp[:, 1] * dv_b[1]
        dv_n += Cp[:, 2] * dv_b[2]
        half_zeta = 0.5 * cross_soa(np.asarray(self._zeta, float)[:, None, None], dv_n)
        dv_n -= half_zeta
        v_hist = np.empty((3, n, B))
        tw = self._two_omega
        A1, A2 = tw[[1, 2, 0]][:, None], tw[[2, 0, 1]][:, None]
        g = self.g_ned[:, None]
        i1, i2 = np.array([2, 0, 1]), np.array([1, 2, 0])
        v = self._v
        u1, u2, acc = np.empty((3, B)), np.empty((3, B)), np.empty((3, B))
        for i in range(n):
            # coriolis = 2Ω × v (the arithmetic of rotations.cross); v += dv_n + (g − coriolis) Δt
            np.take(v, i1, axis=0, out=u1)
            np.take(v, i2, axis=0, out=u2)
            u1 *= A1
            u2 *= A2
            u1 -= u2
            np.subtract(g, u1, out=acc)
            acc *= self.dt
            acc += dv_n[:, i]
            np.add(v, acc, out=v_hist[:, i])
            v = v_hist[:, i]
        # ---- new state: exactly the last step's values ----
        self._q = q_hist[:, -1].copy()
        self._C = C[:, :, -1].copy()
        self._v = v_hist[:, -1].copy()
        return q_hist, C, v_hist

    def reset(self, misalignment_ned: np.ndarray | None = None, zero_velocity: bool = False) -> None:
        """EKF reset: remove an estimated misalignment ψ̂ (rad, NED) and/or zero the velocity.

        With ``D_p^t = I − [ψ×]`` the corrected attitude is ``D_p^b ← exp([ψ̂×]) D_p^b``
        (rotation applied on the navigation side, i.e. the left of body→NED).
        """
        if misalignment_ned is not None:
            psi = np.asarray(misalignment_ned, float)
            psi = np.broadcast_to(psi, (self._v.shape[1], 3)).T
            q = quat_multiply_soa(quat_from_rotvec_soa(psi), self._q)
            _normalise(q, np.empty_like(q), np.empty(q.shape[1:]))
            self._q = q
            self._C = C_from_quat_soa(q)
            self._p, self._j = q.copy(), 0                  # re-anchor the chain at the reset
        if zero_velocity:
            self._v[...] = 0.0
