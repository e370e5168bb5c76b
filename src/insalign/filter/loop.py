"""The one time loop: calibrate, mechanise, linearise, propagate, measure, update, reset, record.

The loop is written once, :func:`_loop`, against the phase names of :mod:`insalign.filter.kernels`
(``ph``). :func:`advance` returns it for one :class:`Variant` in one of two backends:

* ``compiled``: the function numba compiles, the phases bound to their kernels; the variant's
  flags are constants of the closure, so numba prunes the branches a variant does not take
  (each variant compiles only what it runs and is cached on its own, keyed on the flags);
* ``reference``: the same code object run by Python with ``ph`` bound to
  :mod:`insalign.filter.plain`, the numpy twins (readable forms: :func:`kalman.predict` with a whole
  Φ, :func:`kalman.update`, :func:`strapdown.mechanise`…): one sequence, two backends.

State lives in lane blocks (:class:`Lanes`: the LAST axis a block of W runs); a chunk of n steps
per call; per recorded step the kernel fills :class:`Records` (B, r, …).
"""

from __future__ import annotations

import functools
import types
from typing import NamedTuple

import numpy as np

from insalign.core.jit import kernel
from insalign.core.states import N_NAV
from insalign.filter import kernels as ph
from insalign.filter import plain

#: Steps advanced per call (speed only: no effect on the numbers).
CHUNK_STEPS = 128
#: Runs per lane block (speed only). A block's filter state ((N + 1) N W doubles and its work
#: arrays) stays in the L1/L2 cache.
LANES = 16
BACKENDS = ("compiled", "reference")


class Variant(NamedTuple):
    """Which phases the loop runs (hashable; built once from the plan)."""

    direct: bool              #: H = [I₃ 0] (velocity only): the sliced update
    ekf: bool                 #: sensor compensation with the accumulated calibration, and resets
    first_estimate: bool      #: Φ at the first (TRIAD) attitude throughout
    general: bool             #: full Q_d and/or Gauss–Markov sensor states (FilterModel.scale…)
    scale_factors: bool       #: Φ's scale-factor (misalignment, k₂) columns from the step's mean sensed f, ω
    midpoint: bool            #: a turning profile: Φ's B(D) at the step's mid attitude
    n_states: int             #: N: 12, 15 with the second-order states, + 6 with scale factors
    n_meas: int               #: m, the measurement rows (compiled literally, as N)
    #: a measurement's H rows depend on the INS attitude: each lane's own rows, written by the
    #: measure phase (:attr:`insalign.physics.measurements.Aiding.attitude_rows`)
    attitude_rows: bool = False
    #: a moving base's terms (:mod:`insalign.physics.centre_motion`): the centre oscillators turn,
    #: Φ's [f×] follows the sensed specific force, and with a lever arm H's ψ columns −[u×]
    moving_base: bool = False


class FilterModel(NamedTuple):
    """Constants of the filter (SI)."""

    PhiA: np.ndarray          #: (6, 6) e^{A T}
    Gamma: np.ndarray         #: (6, 6) ∫ e^{A s} ds
    M0: np.ndarray            #: (6, N − 6) attitude-independent part of Φ's top block row
    Hc: np.ndarray            #: (m, c) non-zero columns of H
    R: np.ndarray             #: (m,) measurement variances
    reset_every: int
    zupt: bool
    record_every: int
    #: general process model: ``Φ = Φ' diag(scale)`` with Φ''s M from the per-column Gammas
    #: (6, 6, 6) (:meth:`Discretisation.predict_factors`); Q_d is per run (:class:`Lanes`)
    scale: np.ndarray
    Gammas: np.ndarray
    #: first state index of the accelerometer / gyro scale factors (−1: not estimated)
    sa: int
    sg: int
    #: M column of the first instability state (``turn_on_plus_instability``), 0: none (the
    #: Gauss–Markov columns, if any, are the bias and drift's)
    gm0: int
    feedback: Feedback
    #: (k, 4) int: the misalignment and k₂ columns (:func:`insalign.physics.error_model.sensed_terms`)
    terms: np.ndarray
    #: the centre oscillators (:meth:`Discretisation.centre_step`): first state of each pair
    #: (k,) int64, its Φ (Φ00, Φ01, Φ10, Φ11) (k, 4) and Q_d (Q00, Q01, Q11) (k, 3); empty without them
    pairs: np.ndarray = np.zeros(0, dtype=np.int64)
    pair_phi: np.ndarray = np.zeros((0, 4))
    pair_q: np.ndarray = np.zeros((0, 3))
    g_ned: np.ndarray = np.zeros(3)       #: (3,) g_NED, m/s² (the moving base's f^n + g)
    step_dt: float = 0.0                  #: the filter step, s
    lever: bool = False                   #: the velocity part has a lever arm (its samples are ω̂ × r)
    lever_arm: np.ndarray = np.zeros(3)   #: (3,) r, body axes, m
    earth_rate: np.ndarray = np.zeros(3)  #: (3,) Ω_NED, rad/s


class Feedback(NamedTuple):
    """What the EKF's reset does besides the velocity and attitude (:func:`insalign.filter.phases.ekf_reset_lanes`)."""

    cal: np.ndarray           #: (n_cal,) int: the state of each calibration component (StateLayout.calibration_states)
    c0: int                   #: first second-order state, −1: none
    f_ned: np.ndarray         #: (3,) −g_NED, m/s² (the specific force c is made of)
    jacobian: bool            #: ``filter.reset_covariance: jacobian``
    #: (3,) int: first calibration index of the gyro and accelerometer misalignments and k₂, −1: absent
    #: (:func:`insalign.physics.sensor_model.compensate_lanes`)
    comp: np.ndarray = np.full(3, -1, dtype=np.int64)


class Sensors(NamedTuple):
    """The raw sensor data of one chunk."""

    raw: np.ndarray           #: (B, 4n, 6) IMU standard normals [gyro | accel]
    var: np.ndarray           #: (B, 4n, 6) time-varying sensed additions (bias walk, motion), or (B, 0, 6)
    sigma: np.ndarray         #: (6,) IMU σ per sample [gyro | accel]
    T: float                  #: IMU period, s
    parts: np.ndarray         #: (k, 2) int: each measurement's kind and first row (Aiding.part_rows)
    meas: np.ndarray          #: (B, n, m) the measurements' samples side by side (Aiding.samples)
    meas_const: np.ndarray    #: (m,) their constants (Aiding.constants; the magnetometer's m_NED, nT)


class Lanes(NamedTuple):
    """Per-run state in lane blocks: (blocks, …, W); lanes past the last run repeat it."""

    mean: np.ndarray          #: (nb, 6, W) noise-free sensed rate and specific force [gyro | accel]
    q: np.ndarray             #: (nb, 4, W)
    C: np.ndarray             #: (nb, 3, 3, W)
    C_first: np.ndarray       #: (nb, 3, 3, W) the first estimate (TRIAD attitude)
    v: np.ndarray             #: (nb, 3, W)
    PX: np.ndarray            #: (nb, N + 1, N, W)
    calib: np.ndarray         #: (nb, n_cal, W) accumulated [Σ∇̂ | Σε̂ (| Σŝ_a | Σŝ_g (| Σm̂_g | Σm̂_a | Σk̂₂))]
    qd: np.ndarray            #: (nb, N, W) each run's diagonal of Q_d
    Q_off: np.ndarray         #: (nb, N, N, W) … and its off-diagonal (general process model; else (nb, 1, 1, W))


class Records(NamedTuple):
    """Raw records of one chunk (B, r, …), filled by the loop's record phases."""

    prior: np.ndarray         #: [P ; xᵀ] before the update
    post: np.ndarray          #: [P ; xᵀ] after the update, before the EKF's reset
    nu: np.ndarray            #: innovation ν (m,)
    S: np.ndarray             #: diag S (m,)
    q: np.ndarray             #: INS attitude after the step, before the reset
    v: np.ndarray             #: INS velocity after the step, before the reset
    calib: np.ndarray         #: accumulated calibration before the reset
    calib_post: np.ndarray    #: … after it
    q_post: np.ndarray        #: INS attitude after the reset

    @classmethod
    def allocate(cls, B: int, r: int, n: int, m: int, n_calib: int) -> Records:
        shapes = ((n + 1, n), (n + 1, n), (m,), (m,), (4,), (3,), (n_calib,), (n_calib,), (4,))
        return cls(*(np.empty((B, r) + tail) for tail in shapes))

    def head(self, r: int) -> Records:
        """The first r records of the chunk."""
        return Records(*(a[:, :r] for a in self))


def to_lanes(a: np.ndarray, W: int) -> np.ndarray:
    """(B, …) → (ceil(B/W), …, W), padding with copies of the last run."""
    B = a.shape[0]
    nb = -(-B // W)
    idx = np.minimum(np.arange(nb * W), B - 1)
    pad = a[idx].reshape((nb, W) + a.shape[1:])
    return np.ascontiguousarray(np.moveaxis(pad, 1, -1))


def from_lanes(a: np.ndarray, B: int) -> np.ndarray:
    """Inverse of :func:`to_lanes`: (blocks, …, W) → (B, …)."""
    return np.moveaxis(a, -1, 1).reshape((-1,) + a.shape[1:-1])[:B]


def _loop(variant: Variant):
    """The loop of one variant (the flags are the closure's constants)."""
    direct, ekf, first_estimate, general, scale_factors, midpoint = variant[:6]
    n_states, n_meas, attitude_rows, moving_base = variant[6:]

    def advance(mech, fm, sens, st, rec, B, k0, n):
        """Advance every run of the batch by n steps from global step k0 (``st`` in place); per
        recorded step (k ≡ 0 mod record_every, in order) fill ``rec`` (:class:`Records`)."""
        W = st.q.shape[-1]
        N = n_states
        m = n_meas
        a = np.empty((4, 3, W))
        f = np.empty((4, 3, W))
        phi = np.empty((3, W))
        dvb = np.empty((3, W))
        r4 = np.empty((4, W))
        fb = np.empty((3, W))
        wb = np.empty((3, W))
        Cm = np.empty((3, 3, W))
        M = np.zeros((N_NAV, N - N_NAV, W))
        ph.constant_rows(fm.M0, M, W)
        Y = np.empty((N + 1, N_NAV, W))
        S = np.empty((m, m, W))
        Sinv = np.empty((m, m, W))
        PHT = np.empty((N + 1, m, W))
        K = np.empty((N, m, W))
        WT = np.empty((m, N, W))
        Tm = np.empty((N, N, W))
        work = np.empty((m, 2 * m, W))
        nu = np.empty((m, W))
        z = np.empty((m, W))
        Hl = np.empty((m, fm.Hc.shape[1], W))
        E = np.empty((6, 3, W))
        Gw = np.empty((6, N, W))
        Kd = np.zeros((3, 3, W))
        T = sens.T
        for blk in range(st.q.shape[0]):
            b0 = blk * W
            nb = min(W, B - b0)
            mean, q, C, v, PX, calib = st.mean[blk], st.q[blk], st.C[blk], st.v[blk], st.PX[blk], st.calib[blk]
            r_i = 0
            if first_estimate:                                 # linearise once, at the TRIAD attitude
                if general:
                    ph.transition_rows_gm(st.C_first[blk], fm.Gamma, fm.Gammas, M, fm.gm0, W)
                else:
                    ph.transition_rows(st.C_first[blk], fm.Gamma, M, W)
            for i in range(n):
                k = k0 + i + 1
                # calibrate: the step's four increments, compensated with the EKF's calibration
                ph.increments(sens.raw, 4 * i, b0, nb, sens.sigma, mean, sens.var, T, a, f, W)
                if ekf:
                    ph.compensate(a, f, calib, fm.feedback.comp, T, W)
                # linearise at D_p,INS,k−1^b (turning: at the step's mid attitude)
                if midpoint:
                    ph.hold_attitude(C, Cm, W)
                elif not first_estimate:
                    if general:
                        ph.transition_rows_gm(C, fm.Gamma, fm.Gammas, M, fm.gm0, W)
                    else:
                        ph.transition_rows(C, fm.Gamma, M, W)
                if general:                                    # Φ = Φ' diag(scale): decay, then Φ'
                    ph.scale_states(PX, fm.scale, W)
                    if ekf:
                        ph.decay_calibration(calib, fm.feedback.cal, fm.scale, W)
                if moving_base:                                # Φ = Φ' R: the oscillators step (+ their Q_d)
                    ph.step_pairs(PX, fm.pairs, fm.pair_phi, fm.pair_q, W)
                ph.mechanise(mech, a, f, q, C, v, phi, dvb, r4, W)
                if midpoint:
                    ph.mid_attitude(Cm, C, W)
                    if general:
                        ph.transition_rows_gm(Cm, fm.Gamma, fm.Gammas, M, fm.gm0, W)
                    else:
                        ph.transition_rows(Cm, fm.Gamma, M, W)
                if scale_factors:
                    ph.mean_sensed(a, f, T, fb, wb, W)
                    ph.scale_factor_rows(M, fb, wb, fm.sa, fm.sg, W)
                    ph.sensed_rows(M, fb, wb, fm.terms, W)
                # propagate
                ph.predict(PX, fm.PhiA, M, st.qd[blk], Y, W, N)
                if general:
                    ph.add_off_diagonal(PX, st.Q_off[blk], W)
                if moving_base:                                # Φ's [f×]: the sensed f, not −g
                    ph.mean_sensed(a, f, T, fb, wb, W)
                    ph.dynamics_shear(Cm, fb, fm.g_ned, fm.step_dt, Kd, W)
                    ph.shear(PX, Kd, 1.0, W)
                # measure: each part of the aiding set on its rows
                ph.measure(sens.parts, v, C, sens.meas, sens.meas_const, i, b0, nb, z, W)
                if moving_base and fm.lever:                   # ω_nb's Earth rate at the INS attitude
                    ph.lever_earth_rate(z, C, st.C_first[blk], fm.earth_rate, fm.lever_arm, W)
                if attitude_rows:
                    ph.measure_rows(sens.parts, C, fm.Hc, sens.meas, i, b0, nb, Hl, W)
                record = k % fm.record_every == 0
                if record:
                    ph.record_prior(rec, r_i, b0, nb, PX, q, v, calib, N)
                # update (a lever arm on a moving base: on the state sheared by H's −[u×] ψ columns)
                if moving_base and fm.lever:
                    ph.measurement_shear(C, sens.meas, i, b0, nb, Kd, W)
                    ph.shear(PX, Kd, 1.0, W)
                if attitude_rows:
                    ph.update_joseph_rows(PX, z, Hl, fm.R, S, Sinv, PHT, K, WT, Tm, work, nu, W, N, m)
                elif direct:
                    ph.update_direct(PX, z, fm.R, S, Sinv, K, WT, Tm, nu, W, N)
                else:
                    ph.update_joseph(PX, z, fm.Hc, fm.R, S, Sinv, PHT, K, WT, Tm, work, nu, W, N, m)
                if moving_base and fm.lever:
                    ph.shear(PX, Kd, -1.0, W)
                if record:
                    ph.record_post(rec, r_i, b0, nb, PX, nu, S, N)
                # reset
                if ekf and k % fm.reset_every == 0:
                    ph.ekf_reset(PX, v, q, C, calib, phi, r4, fm.zupt, fm.feedback, E, Gw, W, N)
                if record:
                    ph.record_reset(rec, r_i, b0, nb, q, calib)
                    r_i += 1

    return advance


@functools.cache
def advance(variant: Variant, backend: str = "compiled"):
    """The loop of ``variant`` in ``backend`` (``compiled`` | ``reference``), called as
    ``advance(variant, backend)(mech, fm, sens, st, rec, B, k0, n)``."""
    fn = _loop(variant)
    if backend == "compiled":
        return kernel(fn)
    if backend != "reference":
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    # the same code object with the phases bound to the plain twins
    return types.FunctionType(fn.__code__, {**fn.__globals__, "ph": plain}, fn.__name__, None, fn.__closure__)
