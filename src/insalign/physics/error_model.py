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

The compiled engine never forms the 12×12 Φ: it needs only its top block row
``G = [Φ_A  M]`` with ``M = Γ B(D)`` (:func:`transition_rows_lanes`, tested against
:meth:`Discretisation.transition`) and the structured predict of :func:`insalign.filter.kalman.predict_lanes`.
A is block upper triangular, so ``Γ21 = 0`` and ``Φ_A,21 = 0`` exactly.

With ``filter.second_order`` the layout (:func:`insalign.core.states.layout_for`) appends three
states ``c = ½[Ψ×]²f`` (NED, f = −g_NED), the second-order part of the specific-force error
``(exp(−[Ψ×]) − I) f ≈ [f×]Ψ + ½[Ψ×]²f``, modelled as random constants entering ``ΔV̇``
directly: ``F_V,c = I``, so ``Φ_nav,c = Γ[:, V]``, a constant (:func:`constant_rows`).
Its vertical part ``½ g |Ψ_h|²`` is what the linear model misses once the tilt (≈ |∇_h|/g) is
large enough for the velocity to resolve it  (:func:`insalign.physics.second_order.second_order_term`,
:func:`second_order_moments`).

The misalignment Ψ of a computed attitude is defined here too (:func:`misalignment`).

**Sensor terms that multiply the sensed value** (scale factors, axis misalignments, k₂;
docs/imu-model.md §1a): with ``ω̃ = (I + M_g) ω + ε``, ``f̃ = (I + M_a) f + ∇ + k₂ ⊙ f²`` a term
m_ij adds ``m_ij x_j`` to the bias (drift) of axis i, so its column of F (and of Φ, ZOH) is the
bias (drift) column of axis i times the step's sensed component x_j; k₂_i's is the bias column i
times f_i². :func:`sensed_terms` lists each such state once (its base column, component and power);
:func:`sensed_rows_lanes` and its twin build the columns of the compiled loop from it, and
:func:`system_matrix` and :meth:`Discretisation.transition` the same columns of F and Φ.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import literally
from scipy.linalg import expm

from insalign.core.jit import kernel
from insalign.core.rotations import quat_conjugate, quat_from_C, quat_multiply, rotvec_from_quat, skew
from insalign.core.states import (
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    ACCEL_SCALE,
    BIAS,
    CENTRE_GROUPS,
    DRIFT,
    GYRO_MISALIGNMENT,
    GYRO_SCALE,
    LAYOUT,
    N_NAV,
    PSI,
    SECOND_ORDER,
    StateLayout,
    V,
    misalignment_pairs,
)
from insalign.physics.centre_motion import oscillator_step
from insalign.physics.second_order import second_order_term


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


def system_matrix(earth_rate_ned, gravity_ned, C_ned_from_body, layout: StateLayout = LAYOUT,
                  bias_rate_rps=None, f_body=None, w_body=None) -> np.ndarray:
    """Continuous-time F (n×n, or (..., n, n) for a batch of DCMs) of the layout's states.

    ``bias_rate_rps`` (6,): 1/τ of the layout's first-order Gauss–Markov sensor states
    (:attr:`StateLayout.gauss_markov`: ``[∇ | ε]`` with ``filter.bias_model: gauss_markov``, the
    instability states beside them with ``turn_on_plus_instability``), put on F's diagonal as
    −1/τ; None (or 0): random constants. The instability states enter [ΔV̇, ψ̇] as the turn-on
    bias does, through ``B(D)``.
    """
    C = np.asarray(C_ned_from_body)
    n = layout.n
    F = np.zeros(C.shape[:-2] + (n, n))
    F[..., :N_NAV, :N_NAV] = navigation_block(earth_rate_ned, gravity_ned)
    F[..., :N_NAV, N_NAV:DRIFT.stop] = sensor_block(C)
    gm0 = layout.gauss_markov.start
    if gm0 != N_NAV:
        F[..., :N_NAV, gm0:gm0 + 6] = sensor_block(C)
    if layout.has(SECOND_ORDER):
        F[..., V, layout.slice(SECOND_ORDER)] = np.eye(3)
    if bias_rate_rps is not None:
        i = np.arange(gm0, gm0 + 6)
        F[..., i, i] = -np.asarray(bias_rate_rps, float)
    if layout.has(ACCEL_SCALE):
        f_b, w_b = _sensed_default(C, gravity_ned, earth_rate_ned, f_body, w_body)
        F[..., V, layout.slice(ACCEL_SCALE)] = C * f_b[..., None, :]          # D diag(f_b)
        F[..., PSI, layout.slice(GYRO_SCALE)] = -C * w_b[..., None, :]       # −D diag(ω_b)
        _sensed_columns(F, layout, f_b, w_b)
    return F


def sensed_terms(layout: StateLayout) -> np.ndarray:
    """The states whose F and Φ columns are a bias or drift column times a sensed component (the
    misalignments and k₂; the scale factors have their own kernel, :func:`scale_factor_rows_lanes`).

    Returns
    -------
    ndarray of int64, shape (k, 4)
        Per state: its index, the base column b (0…5 of ``[∇_x, ∇_y, ∇_z | ε_x, ε_y, ε_z]``), the
        component j of the sensed ``f_b`` (b < 3) or ``ω_b`` (b ≥ 3) and the power p (1, or 2 for
        k₂): column = base column × x_j^p.
    """
    rows = []
    if layout.has(GYRO_MISALIGNMENT):
        start = layout.slice(GYRO_MISALIGNMENT).start
        rows += [(start + k, 3 + i, j, 1) for k, (i, j) in enumerate(misalignment_pairs(GYRO_MISALIGNMENT))]
    if layout.has(ACCEL_MISALIGNMENT):
        start = layout.slice(ACCEL_MISALIGNMENT).start
        rows += [(start + k, i, j, 1) for k, (i, j) in enumerate(misalignment_pairs(ACCEL_MISALIGNMENT))]
    if layout.has(ACCEL_K2):
        start = layout.slice(ACCEL_K2).start
        rows += [(start + i, i, i, 2) for i in range(3)]
    return np.array(rows, dtype=np.int64).reshape(-1, 4)


def _sensed_columns(out, layout: StateLayout, f_b, w_b) -> None:
    """The columns of :func:`sensed_terms` in F or Φ (..., n, n), from its bias and drift columns and
    the sensed specific force f_b, rate w_b (..., 3), in place."""
    for state, base, j, p in sensed_terms(layout):
        x = (np.asarray(f_b, float) if base < 3 else np.asarray(w_b, float))[..., j] ** p
        out[..., :N_NAV, state] = out[..., :N_NAV, N_NAV + base] * x[..., None]


def _sensed_default(C, gravity_ned, earth_rate_ned, f_body, w_body):
    """The body specific force and rate the scale factors multiply: given, or those at rest."""
    CT = np.swapaxes(np.asarray(C, float), -1, -2)
    f_b = CT @ -np.asarray(gravity_ned, float) if f_body is None else np.asarray(f_body, float)
    w_b = CT @ np.asarray(earth_rate_ned, float) if w_body is None else np.asarray(w_body, float)
    return f_b, w_b


@dataclass(frozen=True)
class Discretisation:
    """Constant parts of the ZOH transition matrix for a step ``T``.

    ``Phi_A = e^{A T}`` (6×6) and ``Gamma = ∫_0^T e^{A s} ds`` (6×6).
    """

    T: float
    Phi_A: np.ndarray
    Gamma: np.ndarray
    layout: StateLayout = LAYOUT
    #: Gauss–Markov sensor states (``bias_rate_rps`` given; the six of :attr:`StateLayout.gauss_markov`):
    #: decay ``φ_j = e^{−T/τ_j}`` (6,) and per sensor column j ``Γ_j = ∫_0^T e^{A (T−s)} e^{−s/τ_j} ds``
    #: (6, 6, 6); None: random constants
    decay: np.ndarray | None = None
    Gammas: np.ndarray | None = None
    #: (3,) ω of the centre's oscillation per level axis, rad/s (the layout's centre groups,
    #: :data:`insalign.core.states.CENTRE_GROUPS`); None: no centre states
    centre_rate_rps: np.ndarray | None = None
    #: the oscillators' relative damping ζ (0: undamped, no process noise) and (3,) stationary
    #: variance σ² = ½ (a ω)² per level axis, m²/s² (:func:`insalign.physics.centre_motion.oscillator_step`)
    centre_damping: float = 0.0
    centre_variance: np.ndarray | None = None

    @classmethod
    def build(cls, earth_rate_ned, gravity_ned, T: float, layout: StateLayout = LAYOUT,
              bias_rate_rps=None, centre_rate_rps=None, centre_damping: float = 0.0,
              centre_variance=None) -> Discretisation:
        d = cls._build(earth_rate_ned, gravity_ned, T, layout, bias_rate_rps)
        if centre_rate_rps is None or not layout.centre_axes:
            return d
        var = np.zeros(3) if centre_variance is None else np.asarray(centre_variance, float)
        return dataclasses.replace(d, centre_rate_rps=np.asarray(centre_rate_rps, float),
                                   centre_damping=float(centre_damping), centre_variance=var)

    def centre_step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The centre oscillators' exact step: each pair's first state (k,) int64, its Φ
        ``(Φ00, Φ01, Φ10, Φ11)`` (k, 4) and Q_d ``(Q00, Q01, Q11)`` (k, 3)
        (:func:`insalign.physics.centre_motion.oscillator_step`; undamped: the rotation by ωT,
        no process noise)."""
        axes = self.layout.centre_axes
        idx = np.array([self.layout.slice(CENTRE_GROUPS[k]).start for k in axes], dtype=np.int64)
        if not axes:
            return idx, np.zeros((0, 4)), np.zeros((0, 3))
        phi, q = oscillator_step(self.centre_rate_rps[list(axes)], self.centre_damping, self.T,
                                 self.centre_variance[list(axes)])
        return (idx, np.ascontiguousarray(phi.reshape(-1, 4)),
                np.ascontiguousarray(np.stack([q[:, 0, 0], q[:, 0, 1], q[:, 1, 1]], -1)))

    def centre_process_noise(self) -> np.ndarray:
        """(n, n) the centre oscillators' Q_d blocks (zero elsewhere), SI: what the covariance
        mode adds to the diagonal Q_d."""
        out = np.zeros((self.layout.n, self.layout.n))
        if self.centre_rate_rps is None:
            return out
        for i, _, (q0, q1, q2) in zip(*self.centre_step(), strict=True):
            out[i:i + 2, i:i + 2] = [[q0, q1], [q1, q2]]
        return out

    def _with_centre(self, out: np.ndarray) -> np.ndarray:
        """Φ's centre-oscillator blocks (their nav rows stay zero: v_c enters only H)."""
        if self.centre_rate_rps is None:
            return out
        for i, f, _ in zip(*self.centre_step(), strict=True):
            out[..., i, i], out[..., i, i + 1], out[..., i + 1, i], out[..., i + 1, i + 1] = f
        return out

    @classmethod
    def _build(cls, earth_rate_ned, gravity_ned, T, layout, bias_rate_rps) -> Discretisation:
        A = navigation_block(earth_rate_ned, gravity_ned)
        # expm([[A, I], [0, 0]] T) = [[e^{AT}, Γ], [0, I]]  (Van Loan)
        M = np.zeros((12, 12))
        M[:6, :6] = A
        M[:6, 6:] = np.eye(6)
        E = expm(M * T)
        if bias_rate_rps is None:
            return cls(T=T, Phi_A=E[:6, :6].copy(), Gamma=E[:6, 6:].copy(), layout=layout)
        # F = [[A, B(D)], [0, −Λ]]: column j of Φ's top-right block is Γ_j B(D)[:, j], with
        # expm([[A, I], [0, −λ_j I]] T) = [[e^{AT}, Γ_j], [0, e^{−λ_j T} I]]
        rates = np.asarray(bias_rate_rps, float)
        Gammas = np.empty((DRIFT.stop - N_NAV, 6, 6))
        for j, lam in enumerate(rates):
            Mj = M.copy()
            Mj[6:, 6:] = -lam * np.eye(6)
            Gammas[j] = expm(Mj * T)[:6, 6:]
        return cls(T=T, Phi_A=E[:6, :6].copy(), Gamma=E[:6, 6:].copy(), layout=layout,
                   decay=np.exp(-rates * T), Gammas=Gammas)

    def constant_rows(self) -> np.ndarray:
        """The attitude-independent part of ``M`` (6, n − 6): zero in the bias and drift columns,
        ``Γ[:, V]`` in the columns of c (``F_V,c = I``)."""
        n = self.layout.n
        M = np.zeros((N_NAV, n - N_NAV))
        if self.layout.has(SECOND_ORDER):
            sl = self.layout.slice(SECOND_ORDER)
            M[:, sl.start - N_NAV:sl.stop - N_NAV] = self.Gamma[:, V]
        return M

    def transition(self, C_ned_from_body: np.ndarray, out: np.ndarray | None = None,
                   f_body=None, w_body=None) -> np.ndarray:
        """Φ for the INS attitude(s) ``C_ned_from_body`` (..., 3, 3) → (..., n, n).

        With scale-factor states, ``f_body`` / ``w_body`` (..., 3) are the step's mean sensed
        specific force (m/s²) and rate (rad/s): ``F_V,s_a = D diag(f_b)``, ``F_ψ,s_g = −D diag(ω_b)``,
        so Φ's columns are the bias and drift columns times diag(f_b), diag(ω_b); the misalignment
        and k₂ columns follow the same pattern (:func:`sensed_terms`)."""
        C = np.asarray(C_ned_from_body)
        n = self.layout.n
        if self.decay is not None:
            out = self._transition_gauss_markov(C)
            if self.layout.has(ACCEL_SCALE) and f_body is not None:   # as the compiled loop: bias columns × f, ω
                sa, sg = self.layout.slice(ACCEL_SCALE), self.layout.slice(GYRO_SCALE)
                out[..., :N_NAV, sa] = out[..., :N_NAV, BIAS] * np.asarray(f_body, float)[..., None, :]
                out[..., :N_NAV, sg] = out[..., :N_NAV, DRIFT] * np.asarray(w_body, float)[..., None, :]
                _sensed_columns(out, self.layout, f_body, w_body)
            return self._with_centre(out)
        if out is None:
            out = np.zeros(C.shape[:-2] + (n, n))
            out[..., N_NAV:, N_NAV:] = np.eye(n - N_NAV)
            out[..., :N_NAV, N_NAV:] = self.constant_rows()
        out[..., :N_NAV, :N_NAV] = self.Phi_A
        G = self.Gamma
        # Γ B(D) = [[Γ11 D, −Γ12 D], [Γ21 D, −Γ22 D]]
        out[..., V, BIAS] = G[V, V] @ C
        out[..., V, DRIFT] = -(G[V, PSI] @ C)
        out[..., PSI, BIAS] = G[PSI, V] @ C
        out[..., PSI, DRIFT] = -(G[PSI, PSI] @ C)
        if self.layout.has(ACCEL_SCALE):
            sa, sg = self.layout.slice(ACCEL_SCALE), self.layout.slice(GYRO_SCALE)
            out[..., :N_NAV, sa] = out[..., :N_NAV, BIAS] * np.asarray(f_body, float)[..., None, :]
            out[..., :N_NAV, sg] = out[..., :N_NAV, DRIFT] * np.asarray(w_body, float)[..., None, :]
            _sensed_columns(out, self.layout, f_body, w_body)
        return self._with_centre(out)


    def _transition_gauss_markov(self, C: np.ndarray) -> np.ndarray:
        n = self.layout.n
        gm0 = self.layout.gauss_markov.start
        out = np.zeros(C.shape[:-2] + (n, n))
        out[..., N_NAV:, N_NAV:] = np.eye(n - N_NAV)
        out[..., :N_NAV, N_NAV:] = self.constant_rows()
        out[..., :N_NAV, :N_NAV] = self.Phi_A
        B = sensor_block(C)                                        # (..., 6, 6)
        if gm0 != N_NAV:                                           # the turn-on bias: random constants
            out[..., :N_NAV, N_NAV:DRIFT.stop] = self.Gamma @ B
        for j in range(DRIFT.stop - N_NAV):
            out[..., :N_NAV, gm0 + j] = (self.Gammas[j] @ B[..., :, j, None])[..., 0]
            out[..., gm0 + j, gm0 + j] = self.decay[j]
        return out

    def predict_factors(self) -> tuple[np.ndarray, np.ndarray]:
        """For the compiled predict with Gauss–Markov states: ``Φ = Φ' Λ̃`` with
        ``Λ̃ = diag(1, …, 1, φ, 1, …)`` (n,: φ on the Gauss–Markov states) and
        ``Φ' = [[Φ_A, M Λ⁻¹], [0, I]]`` — the random-constant structure — whose M comes from the
        per-column ``Γ_j/φ_j`` (6, 6, 6) returned here (the constant columns are unchanged: their
        scale is 1)."""
        scale = np.ones(self.layout.n)
        gm0 = self.layout.gauss_markov.start
        scale[gm0:gm0 + 6] = self.decay
        return scale, self.Gammas / self.decay[:, None, None]


def reset_jacobian(psi_hat: np.ndarray, f_ned: np.ndarray, n: int, c0: int = -1, attitude: bool = False,
                   zupt: bool = False) -> np.ndarray:
    """G (..., n, n) of the EKF's reset ``D ← exp([ψ̂×]) D`` for the estimated misalignment ψ̂ (..., 3),
    rad: the new error state is ``G`` times the old one, ``P ← G P Gᵀ``.

    * ``attitude``: Ψ' = Ψ − ψ̂ + ½ ψ̂ × Ψ (BCH, with D_p = exp(−[Ψ×]) D_t), so the residual
      ψ' = (I + ½[ψ̂×]) δψ (``filter.reset_covariance: jacobian``).
    * ``zupt`` (with ``attitude``): the velocity reset zeroes the INS velocity of a vehicle at rest,
      so the velocity error is then exactly 0 whatever the other states: its rows of G are 0.
    * c at ``c0`` (≥ 0, ``filter.second_order``): the second-order term is defined at the INS's
      attitude, so the reset moves it: with Ψ = ψ̂ + δψ, ``c' = c(δψ) = c − c(ψ̂) − L(ψ̂) δψ``
      exactly (c quadratic), ``L = ∂c/∂Ψ(ψ̂) = ½(ψ̂ fᵀ + (ψ̂·f) I − 2 f ψ̂ᵀ)`` (f = −g_NED); the
      estimate moves by −c(ψ̂) (:func:`second_order_term`). Always applied with the c states.
    """
    psi = np.asarray(psi_hat, float)
    f = np.asarray(f_ned, float)
    G = np.broadcast_to(np.eye(n), psi.shape[:-1] + (n, n)).copy()
    if attitude:
        G[..., PSI, PSI] += 0.5 * skew(psi)
        if zupt:
            G[..., V, :] = 0.0
    if c0 >= 0:
        pf = psi @ f
        L = 0.5 * (psi[..., :, None] * f[None, :] + pf[..., None, None] * np.eye(3)
                   - 2.0 * f[:, None] * psi[..., None, :])
        G[..., c0:c0 + 3, PSI] -= L
    return G


@kernel
def reset_covariance_lanes(PX, psi, c0, f, jac, zupt, E, Gw, W, N):
    """:func:`reset_jacobian` applied for W runs: ``P ← G P Gᵀ`` and ``ĉ ← ĉ − c(ψ̂)``; PX (N + 1, N, W)
    in place, psi (3, W) the ψ̂ of the reset, f (3,) = −g_NED; G − I is non-zero only in the ψ
    columns of the rows of ψ (``jac``) and of c (c0 ≥ 0), held in E (6, 3, W), and with ``jac`` and
    ``zupt`` the velocity rows are zero; Gw (6, N, W) work."""
    literally(N)
    f0, f1, f2 = f[0], f[1], f[2]
    for w in range(W):
        p0, p1, p2 = psi[0, w], psi[1, w], psi[2, w]
        h = 0.5 if jac else 0.0
        E[0, 0, w], E[0, 1, w], E[0, 2, w] = 0.0, -h * p2, h * p1
        E[1, 0, w], E[1, 1, w], E[1, 2, w] = h * p2, 0.0, -h * p0
        E[2, 0, w], E[2, 1, w], E[2, 2, w] = -h * p1, h * p0, 0.0
        pf = p0 * f0 + p1 * f1 + p2 * f2
        pv = (p0, p1, p2)
        fv = (f0, f1, f2)
        for i in range(3):
            for k in range(3):
                lik = 0.5 * (pv[i] * fv[k] - 2.0 * fv[i] * pv[k])
                if i == k:
                    lik += 0.5 * pf
                E[3 + i, k, w] = -lik if c0 >= 0 else 0.0
        if c0 >= 0:                                  # the estimate: ĉ −= ½(ψ̂ (ψ̂·f) − f |ψ̂|²)
            pp = p0 * p0 + p1 * p1 + p2 * p2
            PX[N, c0, w] -= 0.5 * (p0 * pf - f0 * pp)
            PX[N, c0 + 1, w] -= 0.5 * (p1 * pf - f1 * pp)
            PX[N, c0 + 2, w] -= 0.5 * (p2 * pf - f2 * pp)
    nr = 6 if c0 >= 0 else 3
    # rows: G P (the rows of ψ and c gain E times the old ψ rows)
    for r in range(nr):
        for col in range(N):
            for w in range(W):
                Gw[r, col, w] = E[r, 0, w] * PX[3, col, w] + E[r, 1, w] * PX[4, col, w] + E[r, 2, w] * PX[5, col, w]
    for r in range(nr):
        row = 3 + r if r < 3 else c0 + r - 3
        for col in range(N):
            for w in range(W):
                PX[row, col, w] += Gw[r, col, w]
    # columns: (G P) Gᵀ
    for r in range(nr):
        for row in range(N):
            for w in range(W):
                Gw[r, row, w] = PX[row, 3, w] * E[r, 0, w] + PX[row, 4, w] * E[r, 1, w] + PX[row, 5, w] * E[r, 2, w]
    for r in range(nr):
        col = 3 + r if r < 3 else c0 + r - 3
        for row in range(N):
            for w in range(W):
                PX[row, col, w] += Gw[r, row, w]
    if jac and zupt:
        for r in range(3):
            for k in range(N):
                for w in range(W):
                    PX[r, k, w] = 0.0
                    PX[k, r, w] = 0.0
    # only the block of the changed rows and columns can differ from its mirror by rounding (outside
    # it the row and the column updates are the same sums of the same symmetric entries)
    for r in range(nr):
        row = 3 + r if r < 3 else c0 + r - 3
        for q in range(r + 1, nr):
            col = 3 + q if q < 3 else c0 + q - 3
            for w in range(W):
                s = 0.5 * (PX[row, col, w] + PX[col, row, w])
                PX[row, col, w] = s
                PX[col, row, w] = s


def reset_covariance_lanes_numpy(PX, psi, c0, f, jac, zupt, E, Gw, W, N):
    """Plain twin of :func:`reset_covariance_lanes`: G from :func:`reset_jacobian`, ``G P Gᵀ``."""
    ps = np.ascontiguousarray(psi.T)                                       # (W, 3)
    G = reset_jacobian(ps, f, N, c0, bool(jac), bool(zupt))
    P = np.moveaxis(PX[:N], -1, 0)
    P = G @ P @ np.swapaxes(G, -1, -2)
    PX[:N] = np.moveaxis(0.5 * (P + np.swapaxes(P, -1, -2)), 0, -1)
    if c0 >= 0:
        PX[N, c0:c0 + 3] -= second_order_term(ps, f).T


def misalignment(attitude_ins: np.ndarray, q_ned_from_body_true: np.ndarray) -> np.ndarray:
    """Ψ (rad, NED) of a computed attitude, shape (..., 3): ``D_p^b D_b^t = exp(−[Ψ×])``
    (the exact rotation vector; ``≈ I − [Ψ×]`` for small Ψ).

    ``attitude_ins``: the INS attitude as quaternions ``q_ned_from_body`` (..., 4) or DCMs
    ``C_ned_from_body`` (..., 3, 3).
    """
    att = np.asarray(attitude_ins, float)
    q_ins = quat_from_C(att) if att.shape[-2:] == (3, 3) else att
    # D_p^t = D_p^b D_b^t  ↔  q_ins ⊗ q_true*
    return -rotvec_from_quat(quat_multiply(q_ins, quat_conjugate(q_ned_from_body_true)))


@kernel
def transition_rows_gm_lanes(C, Gamma, Gammas, M, gm0, W):
    """:func:`transition_rows_lanes` with one Γ per sensor column j (Gauss–Markov sensor states):
    ``M[:, gm0 + j] = Γ_j B(D)[:, j]`` for the attitudes C (3, 3, W); Gammas (6, 6, 6) as from
    :meth:`Discretisation.predict_factors` (column j scaled by 1/φ_j). gm0 = 0: the bias and drift
    columns themselves decay (``gauss_markov``); gm0 > 0 (``turn_on_plus_instability``): the
    columns 0…5 (turn-on bias, random constants) are ``Γ B(D)`` and the instability's follow at
    gm0 (= its first state − 6). Rows 3…5 of the accelerometer columns are left as the caller's
    zeros (Γ_j[3:6, 0:3] = 0)."""
    if gm0 > 0:
        transition_rows_lanes(C, Gamma, M, W)
    for bi in range(2):
        for bj in range(2):
            if bi == 1 and bj == 0:
                continue
            sg = 1.0 if bj == 0 else -1.0
            for rr in range(3):
                for c in range(3):
                    j = 3 * bj + c
                    g0 = sg * Gammas[j, 3 * bi + rr, 3 * bj + 0]
                    g1 = sg * Gammas[j, 3 * bi + rr, 3 * bj + 1]
                    g2 = sg * Gammas[j, 3 * bi + rr, 3 * bj + 2]
                    for w in range(W):
                        M[3 * bi + rr, gm0 + j, w] = g0 * C[0, c, w] + g1 * C[1, c, w] + g2 * C[2, c, w]


@kernel
def scale_states_lanes(PX, scale, W):
    """``[P ; xᵀ] ← [Λ̃ P Λ̃ ; (Λ̃ x)ᵀ]`` for the diagonal Λ̃ = diag(scale) (n,): the Gauss–Markov
    decay applied before the random-constant predict (:meth:`Discretisation.predict_factors`).
    PX (n + 1, n, W) in place; entries with scale 1 are left unchanged."""
    n = PX.shape[1]
    for r in range(n + 1):
        sr = scale[r] if r < n else 1.0
        for c in range(n):
            f = sr * scale[c]
            if f != 1.0:
                for w in range(W):
                    PX[r, c, w] = PX[r, c, w] * f


@kernel
def scale_factor_rows_lanes(M, fb, wb, sa, sg, W):
    """The scale-factor columns of M (6, N − 6, W): the bias and drift columns (from
    :func:`transition_rows_lanes`) times the step's mean sensed specific force fb and rate wb
    (3, W); sa, sg: the first state index of s_a, s_g (:meth:`Discretisation.transition`)."""
    for r in range(N_NAV):
        for c in range(3):
            for w in range(W):
                M[r, sa - N_NAV + c, w] = M[r, c, w] * fb[c, w]
                M[r, sg - N_NAV + c, w] = M[r, 3 + c, w] * wb[c, w]


@kernel
def sensed_rows_lanes(M, fb, wb, terms, W):
    """The misalignment and k₂ columns of M (6, N − 6, W): per row of ``terms``
    (:func:`sensed_terms`, (k, 4): state, base column b, component j, power p) the bias (b < 3) or
    drift column b of M times the step's mean sensed ``fb[j]`` or ``wb[j]`` (3, W) to the power p."""
    for t in range(terms.shape[0]):
        col, b, j, p = terms[t, 0] - N_NAV, terms[t, 1], terms[t, 2], terms[t, 3]
        for w in range(W):
            x = fb[j, w] if b < 3 else wb[j, w]
            if p == 2:
                x = x * x
            for r in range(N_NAV):
                M[r, col, w] = M[r, b, w] * x


@kernel
def transition_rows_lanes(C, Gamma, M, W):
    """``M = Γ B(D)`` (6, 6, W) for the INS attitudes C (3, 3, W): the part of the top block row
    ``[Φ_A  M]`` of :meth:`Discretisation.transition` that depends on the attitude.

    ``B(D) = blockdiag(D, −D)``; the block Γ21 is exactly zero (A block upper triangular), so
    M[3:6, 0:3] is left as the caller's zeros.
    """
    for bi in range(2):
        for bj in range(2):
            if bi == 1 and bj == 0:
                continue
            sg = 1.0 if bj == 0 else -1.0
            for rr in range(3):
                g0 = sg * Gamma[3 * bi + rr, 3 * bj + 0]
                g1 = sg * Gamma[3 * bi + rr, 3 * bj + 1]
                g2 = sg * Gamma[3 * bi + rr, 3 * bj + 2]
                for c in range(3):
                    for w in range(W):
                        M[3 * bi + rr, 3 * bj + c, w] = g0 * C[0, c, w] + g1 * C[1, c, w] + g2 * C[2, c, w]


# --- plain twins of the per-lane forms (the reference engine's phases; same signatures) ----------

def transition_rows_lanes_numpy(C, Gamma, M, W):
    """Plain twin of :func:`transition_rows_lanes`: ``M[:, 0:6] = Γ B(D)`` from :func:`sensor_block`."""
    GB = Gamma @ sensor_block(np.ascontiguousarray(np.moveaxis(C, -1, 0)))       # (W, 6, 6)
    M[:, 0:6] = np.moveaxis(GB, 0, -1)


def transition_rows_gm_lanes_numpy(C, Gamma, Gammas, M, gm0, W):
    """Plain twin of :func:`transition_rows_gm_lanes`: column j of ``Γ_j B(D)`` (after ``Γ B(D)``)."""
    B = sensor_block(np.ascontiguousarray(np.moveaxis(C, -1, 0)))    # (W, 6, 6)
    if gm0 > 0:
        M[:, 0:6] = np.moveaxis(Gamma @ B, 0, -1)
    for j in range(6):
        M[:, gm0 + j] = np.moveaxis(Gammas[j] @ B[:, :, j, None], 0, -1)[:, 0]


def scale_states_lanes_numpy(PX, scale, W):
    """Plain twin of :func:`scale_states_lanes`."""
    PX *= (np.append(scale, 1.0)[:, None] * scale[None, :])[..., None]


def scale_factor_rows_lanes_numpy(M, fb, wb, sa, sg, W):
    """Plain twin of :func:`scale_factor_rows_lanes`."""
    M[:, sa - N_NAV:sa - N_NAV + 3] = M[:, 0:3] * fb[None]
    M[:, sg - N_NAV:sg - N_NAV + 3] = M[:, 3:6] * wb[None]


def sensed_rows_lanes_numpy(M, fb, wb, terms, W):
    """Plain twin of :func:`sensed_rows_lanes`."""
    for state, b, j, p in terms:
        x = (fb if b < 3 else wb)[j] ** p
        M[:, state - N_NAV] = M[:, b] * x[None]


@kernel
def hold_attitude_lanes(C, Cm, W):
    """``Cm ← C`` (3, 3, W): the attitude at the start of a step, for :func:`mid_attitude_lanes`."""
    for r in range(3):
        for c in range(3):
            for w in range(W):
                Cm[r, c, w] = C[r, c, w]


def hold_attitude_lanes_numpy(C, Cm, W):
    """Plain twin of :func:`hold_attitude_lanes`."""
    Cm[...] = C


@kernel
def mid_attitude_lanes(Cm, C, W):
    """``Cm ← ½ (Cm + C)``: the step's mid attitude where Φ's B(D) is taken while turning (at the
    start attitude it lags a slew by half a step, which the velocity resolves)."""
    for r in range(3):
        for c in range(3):
            for w in range(W):
                Cm[r, c, w] = 0.5 * (Cm[r, c, w] + C[r, c, w])


def mid_attitude_lanes_numpy(Cm, C, W):
    """Plain twin of :func:`mid_attitude_lanes`."""
    Cm[...] = 0.5 * (Cm + C)
