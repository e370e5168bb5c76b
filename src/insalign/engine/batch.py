"""The engine: IMU → TRIAD → strapdown INS → Kalman filter for a batch of runs.

One time loop for both filters — the EKF is the LKF plus sensor compensation with the
accumulated calibration and a reset after the update — in two forms:

* ``compiled`` (default): :func:`advance`, a numba kernel that calls the per-lane step of each
  physics module (:func:`~insalign.physics.imu.increments_lanes`,
  :func:`~insalign.physics.error_model.transition_rows_lanes`, :func:`~insalign.physics.strapdown.step_lanes`,
  :func:`~insalign.filter.kalman.predict_lanes`, the measurements' ``*_z_lanes``,
  :func:`~insalign.filter.kalman.update_direct_lanes` or ``update_velocity_mag_lanes``,
  :func:`~insalign.physics.strapdown.reset_lanes`) over blocks of W runs ("lanes"), a chunk of steps per call;
* ``reference`` (``INSALIGN_ENGINE=reference``, for tests): the same loop in plain numpy with the
  readable forms (:class:`~insalign.physics.strapdown.StrapdownINS`, :meth:`Discretisation.transition`,
  :func:`kalman.predict` / :func:`kalman.update`, :class:`~insalign.physics.measurements.Aiding`).

Both hand the same raw records (``[P ; xᵀ]`` before and after the update, ν, diag S, the INS
attitude and velocity, the EKF calibration) to :class:`_Recorder`, which turns them into the
arrays of :mod:`insalign.core.schema`:

* ``truth`` — the true error state ``[V_INS, Ψ_k, ∇_b, ε_b]`` (EKF: the bias and drift left
  after the accumulated calibration; V_INS before the reset), with ``filter.second_order``
  also ``c = ½[Ψ_k×]²(−g_NED)``; Ψ_k the exact rotation vector of ``D_t^p``;
* ``error_prior`` / ``error_post`` — estimate minus truth, ``e = x̂ − x`` (EKF after a reset:
  the velocity error ``ΔV̂⁺ − V_INS`` the posterior P describes, and ψ, ∇, ε of the reset INS);
* ``P0`` — each run's P(0): ``filter.p0: triad`` evaluates TRIAD's error map at the run's own
  TRIAD attitude (what a real filter knows), not at the true one;
* ``sigma_*`` ``√diag P``; ``innovation`` / ``innovation_sigma`` ν and ``√diag S``;
* ``nees_*`` — ``eᵀ P⁻¹ e`` with the full P; ``nees_hidden_*`` the same over every state but
  the (directly measured) velocity, with their marginal P.

A run's numbers do not depend on its batch, its lane or the chunk length (tested).

``run_batch(…, imu=source)`` replays a recorded log (:class:`insalign.io.recorded.RecordedImu`,
``align process``) through the same loop: the file's ``mode = "recorded"`` adds the estimates
(``estimate_*``, ``attitude_*``) and, without a truth, leaves out ``truth``/``error_*``/``nees_*``.
"""

from __future__ import annotations

import functools
import os
from typing import NamedTuple

import numpy as np

from insalign.core.jit import ENGINE_ID, kernel
from insalign.core.rotations import (
    C_from_quat,
    C_from_rotvec,
    euler_from_C_ned_from_body,
    quat_from_rotvec,
    quat_multiply,
)
from insalign.core.schema import N_CALIB, BatchResult
from insalign.core.seeds import run_streams
from insalign.core.states import ACCEL_SCALE, BIAS, DRIFT, GYRO_SCALE, N_NAV, PSI, SECOND_ORDER, SENSOR, V
from insalign.filter import kalman
from insalign.physics.error_model import (
    Discretisation,
    misalignment,
    scale_factor_rows_lanes,
    scale_states_lanes,
    second_order_term,
    transition_rows_gm_lanes,
    transition_rows_lanes,
)
from insalign.physics.imu import ImuSimulator, increments_lanes, make_simulator
from insalign.physics.measurements import Aiding, magnetometer_z_lanes, velocity_z_lanes
from insalign.physics.strapdown import StrapdownINS, reset_lanes, step_lanes
from insalign.physics.triad import triad_from_increments
from insalign.scenario.plan import Plan

ENGINES = ("compiled", "reference")
#: Steps advanced per call of the compiled kernel (speed only: no effect on the numbers).
CHUNK_STEPS = 128
#: Runs per lane block of the compiled kernel (speed only). A block's filter state
#: ((N + 1) N W doubles and its work arrays) stays in the L1/L2 cache.
LANES = 16
#: The velocity block, measured directly: ``nees_hidden_*`` covers the states after it.
N_MEASURED = V.stop


def engine_name(requested: str | None = None) -> str:
    """``compiled`` unless ``requested`` or ``$INSALIGN_ENGINE`` says ``reference``."""
    want = (requested or os.environ.get("INSALIGN_ENGINE") or "compiled").lower()
    if want not in ENGINES:
        raise ValueError(f"INSALIGN_ENGINE must be one of {', '.join(ENGINES)}, not {want!r}")
    return want


def engine_id(requested: str | None = None) -> str:
    """What the results file records as its ``engine``: ``numba-0.68.1`` or ``reference-numpy-2.4.6``."""
    return ENGINE_ID if engine_name(requested) == "compiled" else f"reference-numpy-{np.__version__}"


def initial_attitude(plan: Plan, imu: ImuSimulator) -> np.ndarray:
    """Initial INS attitude ``C_ned_from_body`` (B, 3, 3): TRIAD over the window, or given ψ0."""
    B = len(imu.generators)
    C_true = plan.C_body_from_ned.T
    if plan.scenario.ins.alignment == "given":
        # D_p^b = D_p^t D_t^b with D_p^t = exp(−[ψ0×])
        return np.broadcast_to(C_from_rotvec(-plan.initial_misalignment_rad) @ C_true, (B, 3, 3)).copy()
    dtheta, dv = imu.increments(plan.n_triad)
    return triad_from_increments(dtheta, dv, plan.imu_dt_s, plan.gravity_ned, plan.earth_rate_ned_rps)


class _Setup:
    """Everything a batch starts from: streams, truth, IMU, initial INS state, models.

    ``imu``: an IMU source with the :class:`ImuSimulator` interface to use instead of the
    simulator (``align process``: :class:`insalign.io.recorded.RecordedImu`, one run, ``mode =
    "recorded"``); its ``has_truth`` says whether errors can be recorded and its
    ``q_true_ned_from_body`` is then the true attitude (a simulator's is the plan's,
    :meth:`Plan.true_attitude_q`).
    """

    def __init__(self, plan: Plan, runs: np.ndarray, imu=None):
        self.plan, self.runs = plan, runs
        self.streams = [run_streams(plan.scenario.monte_carlo.seed, int(r)) for r in runs]
        n_samples = (plan.n_triad if plan.scenario.ins.alignment != "given" else 0) + plan.n_sub * plan.n_steps
        self.mode = "monte_carlo" if imu is None else "recorded"
        self.imu = make_simulator(plan, self.streams, total_samples=n_samples) if imu is None else imu
        self.truth = bool(self.imu.has_truth)
        self.q_true = None if imu is None else imu.q_true_ned_from_body      # None: the plan's
        # the sensor errors the bias states estimate: at rest the effective constants (turn-on
        # bias + scale factor × true value); with scale-factor states the turn-on values, and
        # the scale factors ``[s_a | s_g]`` (state order) are states of their own
        self.bias, self.drift = self.imu.bias, self.imu.drift
        self.scale = None
        if plan.layout.has(ACCEL_SCALE):
            self.bias, self.drift = self.imu.bias_turn_on, self.imu.drift_turn_on
            sf = np.zeros((len(runs), 6)) if self.imu.scale_factor is None else self.imu.scale_factor
            self.scale = np.concatenate([sf[:, 3:6], sf[:, 0:3]], axis=1)
        C0 = initial_attitude(plan, self.imu)
        self.ins = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
        #: the first estimate of the attitude (TRIAD): where ``jacobian: first_estimate`` keeps Φ
        self.C_first = self.ins.C_ned_from_body.copy()
        self.layout = plan.layout
        self.disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, plan.layout,
                                         bias_rate_rps=plan.bias_rate_rps)
        self.aiding = Aiding.of(plan)
        n, B = plan.layout.n, len(runs)
        if plan.p0_per_run:
            self.P0 = plan.initial_covariance(np.swapaxes(self.C_first, -1, -2))
        else:
            self.P0 = np.broadcast_to(plan.P0, (B, n, n)).copy()


class _Recorder:
    """Turns raw records into the schema arrays of a batch (bulk numpy over records)."""

    def __init__(self, setup: _Setup):
        p = setup.plan
        self.plan, self.setup = p, setup
        self.res = BatchResult.allocate(setup.runs, p.kind, p.n_records, setup.aiding.m, setup.layout.n,
                                        mode=setup.mode, truth=setup.truth)
        self.res.arrays["P0"][...] = setup.P0
        self.ekf = p.kind == "ekf"
        self.c = setup.layout.slice(SECOND_ORDER) if setup.layout.has(SECOND_ORDER) else None
        self.estimates = setup.mode == "recorded"

    def initial(self, PX0: np.ndarray, ins: StrapdownINS) -> None:
        """Record 0: the initial condition (x̂ = 0, P(0))."""
        s = self.setup
        B = len(s.runs)
        calib0 = np.zeros((B, 1, N_CALIB))
        sensor = None if s.imu.walk is None or not s.truth else s.imu.current_sensor_errors()[:, None]
        self.write(np.array([0]), PX0[:, None], PX0[:, None], None, None, ins.q_ned_from_body[:, None],
                   ins.v_ned[:, None], calib0, calib0, ins.q_ned_from_body[:, None], np.array([False]), sensor)

    def write(self, j, prior, post, nu, S, q, v, calib, calib_post, q_post, reset, sensor=None) -> None:
        """Records j (r,) from raw per-record arrays (B, r, …): ``[P ; xᵀ]`` before and after the
        update (the posterior before the EKF's reset), ν and diag S (None at record 0), the INS
        attitude and velocity after the step, the EKF calibration before and after the step's
        reset, the attitude after it; reset (r,); sensor (B, r, 6): the true sensor errors
        ``[ε | ∇]`` at the records when they vary in time (:meth:`ImuSimulator.sensor_errors` of
        the step's last sample), None: the constants."""
        s, res, n = self.setup, self.res, self.setup.layout.n
        a = res.arrays
        for tag, PX in (("prior", prior), ("post", post)):
            a[f"sigma_{tag}"][:, j] = kalman.sigmas(PX[..., :n, :])
        if nu is not None:
            a["innovation"][:, j] = nu
            a["innovation_sigma"][:, j] = np.sqrt(S)
        if self.ekf:
            a["calibration"][:, j] = calib_post
        if self.estimates:
            self._estimates(j, prior, post, q, calib)
        if s.truth:
            self._errors(j, prior, post, q, v, calib, calib_post, q_post, reset, sensor)

    def _estimates(self, j, prior, post, q, calib) -> None:
        """The estimates themselves (``mode = "recorded"``): x̂ with the sensor states as the total
        estimate, and the attitude estimate exp([ψ̂⁺×]) D_p^b (what the EKF's reset makes) with σ."""
        a, n = self.res.arrays, self.setup.layout.n
        for tag, PX in (("prior", prior), ("post", post)):
            x = PX[..., n, :].copy()
            x[..., SENSOR] += calib
            a[f"estimate_{tag}"][:, j] = x
        psi = post[..., n, PSI]
        att, sig = attitude_estimate(q, psi, post[..., PSI, PSI])
        a["attitude_post"][:, j] = att
        a["attitude_sigma_post"][:, j] = sig

    def _errors(self, j, prior, post, q, v, calib, calib_post, q_post, reset, sensor) -> None:
        """Estimate minus truth, the truth and the NEES."""
        s, res, n = self.setup, self.res, self.setup.layout.n
        if sensor is None:
            bias, drift = s.bias[:, None], s.drift[:, None]
        else:
            bias, drift = sensor[..., 3:6], sensor[..., 0:3]
        truth = np.empty(v.shape[:2] + (n,))
        truth[..., V] = v
        # the plan's true attitude (per record with a motion profile), or a recording's own
        q_true = self.plan.true_attitude_q(np.asarray(j) * self.plan.record_every) if s.q_true is None else s.q_true
        truth[..., PSI] = misalignment(q, q_true)
        truth[..., BIAS] = bias - calib[..., 0:3]
        truth[..., DRIFT] = drift - calib[..., 3:6]
        if self.c is not None:
            truth[..., self.c] = second_order_term(truth[..., PSI], -self.plan.gravity_ned)
        if s.scale is not None:
            sa = s.layout.slice(ACCEL_SCALE)
            truth[..., sa.start:sa.start + 6] = s.scale[:, None]
        e_prior = prior[..., n, :] - truth
        e_post = post[..., n, :] - truth
        if self.ekf and reset.any():
            # after a reset: e_ΔV = ΔV̂⁺ − V_INS,k (the error P describes; the assignment's −V_INS
            # is −truth_ΔV), e_ψ of the corrected attitude, e_∇ = Σ∇̂ − ∇_b, e_ε = Σε̂ − ε_b
            e = e_post[:, reset]
            q_t = q_true if q_true.ndim == 1 else q_true[reset]
            e[..., PSI] = -misalignment(q_post[:, reset], q_t)
            e[..., BIAS] = calib_post[:, reset][..., 0:3] - (bias if sensor is None else bias[:, reset])
            e[..., DRIFT] = calib_post[:, reset][..., 3:6] - (drift if sensor is None else drift[:, reset])
            e_post[:, reset] = e
        a = res.arrays
        a["truth"][:, j] = truth
        for tag, PX, e in (("prior", prior, e_prior), ("post", post, e_post)):
            P = PX[..., :n, :]
            a[f"error_{tag}"][:, j] = e
            # the velocity is measured directly with a noise-free z and R a regulariser: its σ is
            # pessimistic by construction; the NEES of the other states judges the filter honestly
            a[f"nees_{tag}"][:, j], a[f"nees_hidden_{tag}"][:, j] = kalman.nees(e, P, first=N_MEASURED)

    def finish(self, P_final: np.ndarray) -> BatchResult:
        self.res.arrays["P_post_final"][...] = P_final
        return self.res


def attitude_estimate(q_ned_from_body: np.ndarray, psi_hat: np.ndarray, P_psi: np.ndarray):
    """Roll, pitch, yaw (..., 3) rad of the INS attitude ``q_ned_from_body`` (..., 4) corrected with
    the estimated misalignment ψ̂ (..., 3) (``D ← exp([ψ̂×]) D``, the EKF's reset), and their σ
    (..., 3) from the misalignment covariance ``P_psi`` (..., 3, 3) through the Euler angles'
    Jacobian in ψ (central differences of 1 µrad; yaw wrapped)."""
    q = quat_multiply(quat_from_rotvec(psi_hat), q_ned_from_body)
    C = C_from_quat(q / np.linalg.norm(q, axis=-1, keepdims=True))
    att = euler_from_C_ned_from_body(C)
    h = 1e-6
    J = np.empty(att.shape + (3,))
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        diff = euler_from_C_ned_from_body(C_from_rotvec(d) @ C) - euler_from_C_ned_from_body(C_from_rotvec(-d) @ C)
        J[..., i] = (diff + np.pi) % (2 * np.pi) - np.pi
    J /= 2 * h
    cov = J @ P_psi @ np.swapaxes(J, -1, -2)
    return att, np.sqrt(np.maximum(np.diagonal(cov, axis1=-2, axis2=-1), 0.0))


def run_batch(plan: Plan, runs, engine: str | None = None, imu=None) -> BatchResult:
    """Simulate and filter the runs ``runs`` (global indices) together.

    ``engine``: ``compiled`` (default) or ``reference`` (see the module docstring; also
    ``$INSALIGN_ENGINE``). The engines agree to rounding; each is bit-identical whatever the batch.
    ``imu``: a recorded IMU source instead of the simulator (:class:`_Setup`; one run).
    """
    runs = np.asarray(runs, dtype=np.int64)
    setup = _Setup(plan, runs, imu)
    rec = _Recorder(setup)
    B, n = len(runs), setup.layout.n
    PX0 = np.zeros((B, n + 1, n))
    PX0[:, :n] = setup.P0
    rec.initial(PX0, setup.ins)
    run = _run_reference if engine_name(engine) == "reference" else _run_compiled
    return rec.finish(run(setup, rec, PX0))


def warm_up(plan: Plan, engine: str | None = None) -> None:
    """Compile the kernel for this plan's variant in this process (or load it from the cache),
    by running one run for one chunk: worker processes then only load the cache."""
    if engine_name(engine) != "compiled":
        return
    import dataclasses

    small = dataclasses.replace(plan, n_steps=min(plan.n_steps, max(plan.record_every, 1)))
    run_batch(small, np.array([0]), engine="compiled")


# --- reference engine --------------------------------------------------------------------------

def _run_reference(setup: _Setup, rec: _Recorder, PX0: np.ndarray) -> np.ndarray:
    """The time loop with the plain numpy forms, one step at a time. Returns the final P."""
    plan, ins, imu, aiding = setup.plan, setup.ins, setup.imu, setup.aiding
    B, n = len(setup.runs), setup.layout.n
    H, R = aiding.H, aiding.R
    qd = plan.process_noise if plan.general_process_model else plan.qd_sigma ** 2
    fej = plan.jacobian == "first_estimate"
    midpoint = plan.motion is not None
    x, P = PX0[:, n].copy(), PX0[:, :n].copy()
    calib = np.zeros((B, N_CALIB))
    ekf, T = plan.kind == "ekf", plan.imu_dt_s
    for k in range(1, plan.n_steps + 1):
        dtheta, dv = imu.increments(plan.n_sub)
        sensor = imu.step_sensor_errors(imu.last_variation, [-1])
        samples = [None if s is None else s[:, 0] for s in aiding.simulate(setup.streams, 1)]
        if ekf:                                            # the INS uses the calibrated increments
            dtheta = dtheta - calib[:, None, 3:6] * T
            dv = dv - calib[:, None, 0:3] * T
        # linearised at D_p,INS,k−1^b (turning: at the step's mid attitude, ½(D_k−1 + D_k));
        # scale factors at the step's mean sensed f and ω
        C_lin = setup.C_first if fej else ins.C_ned_from_body
        ins.step(dtheta, dv)
        if midpoint:
            C_lin = 0.5 * (C_lin + ins.C_ned_from_body)
        Phi = setup.disc.transition(C_lin, None, dv.mean(axis=1) / T, dtheta.mean(axis=1) / T)
        x, P = kalman.predict(x, P, Phi, qd)
        z = aiding.z(ins.v_ned, ins.C_ned_from_body, samples)
        nu = z - (H @ x[..., None])[..., 0]
        prior = np.concatenate([P, x[:, None]], axis=1)
        q_pre, v_pre, calib_pre = ins.q_ned_from_body, ins.v_ned, calib.copy()
        x, P, S = kalman.update(x, P, nu, H, R)
        post = np.concatenate([P, x[:, None]], axis=1)      # the posterior, before any reset
        reset = ekf and k % plan.reset_every == 0
        if reset:
            if not plan.zupt:
                ins.v_ned = ins.v_ned - x[:, V]
            ins.reset(misalignment_ned=x[:, PSI], zero_velocity=plan.zupt)
            calib = calib + x[:, SENSOR]
            x = np.zeros_like(x)
        if k % plan.record_every == 0:
            rec.write(np.array([k // plan.record_every]), prior[:, None], post[:, None], nu[:, None],
                      np.diagonal(S, axis1=1, axis2=2)[:, None], q_pre[:, None], v_pre[:, None],
                      calib_pre[:, None], calib[:, None], ins.q_ned_from_body[:, None], np.array([reset]), sensor)
    return P


# --- compiled engine ---------------------------------------------------------------------------

class FilterModel(NamedTuple):
    """Constants of the filter for the compiled kernel (SI)."""

    PhiA: np.ndarray          #: (6, 6) e^{A T}
    Gamma: np.ndarray         #: (6, 6) ∫ e^{A s} ds
    M0: np.ndarray            #: (6, N − 6) attitude-independent part of Φ's top block row
    qd: np.ndarray            #: (N,) diagonal of Q_d
    Hc: np.ndarray            #: (m, c) non-zero columns of H
    direct: bool              #: H = [I₃ 0]: the update slices P
    R: np.ndarray             #: (m,) measurement variances
    ekf: bool
    reset_every: int
    zupt: bool
    record_every: int
    #: general process model (``advance(…, general=True)``): ``Φ = Φ' diag(scale)`` with Φ''s M
    #: from the per-column Gammas (6, 6, 6) (:meth:`Discretisation.predict_factors`), and Q_off
    #: (N, N) the off-diagonal of a full Q_d (qd holds its diagonal)
    scale: np.ndarray
    Gammas: np.ndarray
    Q_off: np.ndarray
    #: first state index of the accelerometer / gyro scale factors (−1: not estimated)
    sa: int
    sg: int


class Sensors(NamedTuple):
    """The raw sensor data of one chunk for the compiled kernel."""

    raw: np.ndarray           #: (B, 4n, 6) IMU standard normals
    var: np.ndarray           #: (B, 4n, 6) time-varying sensor errors, or (B, 0, 6) (constant biases)
    sigma: np.ndarray         #: (6,) IMU σ per sample
    T: float                  #: IMU period, s
    vel_noise: np.ndarray     #: (B, n, 3) velocity-measurement noise, or (B, 0, 3)
    mag: np.ndarray           #: (B, n, 3) magnetometer samples, or (B, 0, 3)
    mag_field: np.ndarray     #: (3,) m_NED, nT (zeros without magnetometer)


class Lanes(NamedTuple):
    """Per-run state in lane blocks: (blocks, …, W); lanes past the last run repeat it."""

    mean: np.ndarray          #: (nb, 6, W) noise-free sensed rate and specific force
    q: np.ndarray             #: (nb, 4, W)
    C: np.ndarray             #: (nb, 3, 3, W)
    C_first: np.ndarray       #: (nb, 3, 3, W) the first estimate (TRIAD attitude)
    v: np.ndarray             #: (nb, 3, W)
    PX: np.ndarray            #: (nb, N + 1, N, W)
    calib: np.ndarray         #: (nb, 6, W) accumulated [Σ∇̂, Σε̂]


class Records(NamedTuple):
    """Raw records of one chunk (B, r, …), filled by the kernel (see :meth:`_Recorder.write`)."""

    prior: np.ndarray
    post: np.ndarray
    nu: np.ndarray
    S: np.ndarray
    q: np.ndarray
    v: np.ndarray
    calib: np.ndarray
    calib_post: np.ndarray
    q_post: np.ndarray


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


def _filter_model(plan: Plan, setup: _Setup) -> FilterModel:
    H = setup.aiding.H
    c = int(np.flatnonzero(np.any(H != 0, axis=0)).max()) + 1       # H = [H_c 0]
    m = H.shape[0]
    direct = kalman.is_direct(H)
    if not direct and m != 6:     # one compiled update per measurement set (kalman.update_*_lanes)
        raise ValueError(f"no compiled measurement update for {m} measurement rows")
    n = setup.layout.n
    qd = plan.qd_sigma ** 2
    scale, Gammas, Q_off = np.ones(n), np.zeros((6, 6, 6)), np.zeros((n, n))
    if plan.general_process_model:
        Qd = plan.process_noise
        qd = np.diag(Qd).copy()
        Q_off = Qd - np.diag(qd)
        if setup.disc.decay is None:            # random constants: every column's Γ is Γ
            Gammas[:] = setup.disc.Gamma
        else:
            scale, Gammas = setup.disc.predict_factors()
    return FilterModel(setup.disc.Phi_A.copy(), setup.disc.Gamma.copy(), setup.disc.constant_rows(), qd,
                       np.ascontiguousarray(H[:, :c]), direct, setup.aiding.R, plan.kind == "ekf",
                       int(plan.reset_every), bool(plan.zupt), int(plan.record_every),
                       np.ascontiguousarray(scale), np.ascontiguousarray(Gammas), np.ascontiguousarray(Q_off),
                       *_scale_factor_columns(setup.layout))


def _scale_factor_columns(layout) -> tuple[int, int]:
    if not layout.has(ACCEL_SCALE):
        return -1, -1
    return layout.slice(ACCEL_SCALE).start, layout.slice(GYRO_SCALE).start


def _run_compiled(setup: _Setup, rec: _Recorder, PX0: np.ndarray) -> np.ndarray:
    plan, imu, aiding = setup.plan, setup.imu, setup.aiding
    B, m, re = len(setup.runs), aiding.m, plan.record_every
    W = LANES if B >= LANES else -(-B // 4) * 4
    ins = setup.ins
    st = Lanes(to_lanes(imu.mean_rate, W), to_lanes(ins.q_ned_from_body, W), to_lanes(ins.C_ned_from_body, W),
               to_lanes(setup.C_first, W), to_lanes(ins.v_ned, W), to_lanes(PX0, W),
               np.zeros((-(-B // W), N_CALIB, W)))
    n_x = setup.layout.n
    fm = _filter_model(plan, setup)
    mech = ins.mech
    mag_part = aiding.part("magnetometer")
    field = np.zeros(3) if mag_part is None else mag_part.field_ned_nT
    none = np.empty((B, 0, 3))
    no_var = np.empty((B, 0, 6))
    r_max = CHUNK_STEPS // re + 1
    raw_rec = Records(*(np.empty((B, r_max) + tail) for tail in
                        ((n_x + 1, n_x), (n_x + 1, n_x), (m,), (m,), (4,), (3,),
                         (N_CALIB,), (N_CALIB,), (4,))))
    k = 0
    while k < plan.n_steps:
        n = min(CHUNK_STEPS, plan.n_steps - k)
        raw = np.ascontiguousarray(imu.draw(plan.n_sub * n))
        var = imu.variation(plan.n_sub * n)
        moving = imu.motion_delta(plan.n_sub * n)
        # the kernel's per-sample additive rate: bias walk and turntable motion (the same for all runs)
        if moving is not None and moving.ndim == 2:
            moving = moving[None]
        sensed_var = var if moving is None else (moving if var is None else var + moving)
        if sensed_var is not None:
            sensed_var = np.ascontiguousarray(np.broadcast_to(sensed_var, (B,) + sensed_var.shape[1:]))
        samples = dict(zip((p.name for p in aiding.parts), aiding.simulate(setup.streams, n), strict=True))
        vel = samples["velocity"]
        sens = Sensors(raw, no_var if sensed_var is None else sensed_var, imu.sigma, float(imu.T),
                       none if vel is None else vel,
                       samples.get("magnetometer", none), field)
        advance(fm.direct, fm.ekf, plan.jacobian == "first_estimate", plan.general_process_model, fm.sa >= 0,
                plan.motion is not None, n_x)(
            mech, fm, sens, st, raw_rec, B, k, n)
        steps = np.arange(k + 1, k + n + 1)
        ks = steps[steps % re == 0]
        r = len(ks)
        if r:
            reset = (ks % plan.reset_every == 0) if fm.ekf else np.zeros(r, bool)
            # the true sensor errors at the step's last sample
            sensor = imu.step_sensor_errors(var, plan.n_sub * (ks - k) - 1)
            rec.write(ks // re, *(a[:, :r] for a in raw_rec), reset, sensor)       # Records' field order
        k += n
    return from_lanes(st.PX, B)[:, :n_x].copy()


@functools.cache
def advance(direct: bool, ekf: bool, first_estimate: bool = False, general: bool = False,
            scale_factors: bool = False, midpoint: bool = False, n_states: int = 12):
    """The compiled driver of one filter variant: ``direct`` (H = [I₃ 0], velocity only),
    ``ekf``, ``first_estimate`` (Φ at the TRIAD attitude throughout) and ``general`` (full Q_d
    and/or Gauss–Markov sensor states: :class:`FilterModel`'s scale, Gammas, Q_off) are constants
    of the closure, so numba prunes the branches a variant does not take: each variant compiles only
    the code it runs (a short cold start) and is cached on its own. ``scale_factors``: Φ's
    scale-factor columns from the step's mean sensed force and rate; ``midpoint`` (a turning
    profile): Φ's B(D) at the step's mid attitude ½(D_k−1 + D_k) — at the start attitude it lags
    a slew by half a step, which the velocity resolves (≈ ½ T |∇| per slew). The state size N is the
    filter's ``n_states``: 12, 15 with the second-order states, + 6 with scale factors — a constant
    of the closure too, passed on to the kernels that loop over the states."""

    @kernel
    def advance_variant(mech, fm, sens, st, rec, B, k0, n):
        """Advance every run of the batch by n steps from global step k0 (state ``st`` in place).

        Per recorded step (k ≡ 0 mod record_every, in order) it stores into ``rec`` the prior
        and posterior ``[P ; xᵀ]`` (the posterior before the EKF's reset), ν, diag S, the INS
        attitude and velocity after the step and, for the EKF, the calibration before and after
        the reset and the attitude after it.
        """
        W = st.q.shape[-1]
        N = n_states
        m = fm.R.shape[0]
        a = np.empty((4, 3, W))
        f = np.empty((4, 3, W))
        phi = np.empty((3, W))
        dvb = np.empty((3, W))
        r4 = np.empty((4, W))
        fb = np.empty((3, W))
        wb = np.empty((3, W))
        Cm = np.empty((3, 3, W))
        M = np.zeros((N_NAV, N - N_NAV, W))
        for r in range(N_NAV):
            for c in range(N - N_NAV):
                for w in range(W):
                    M[r, c, w] = fm.M0[r, c]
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
        has_mag = sens.mag.shape[1] > 0
        T = sens.T
        for blk in range(st.q.shape[0]):
            b0 = blk * W
            nb = min(W, B - b0)
            mean, q, C, v, PX, calib = st.mean[blk], st.q[blk], st.C[blk], st.v[blk], st.PX[blk], st.calib[blk]
            r_i = 0
            if first_estimate:
                if general:
                    transition_rows_gm_lanes(st.C_first[blk], fm.Gammas, M, W)
                else:
                    transition_rows_lanes(st.C_first[blk], fm.Gamma, M, W)
            for i in range(n):
                k = k0 + i + 1
                increments_lanes(sens.raw, 4 * i, b0, nb, sens.sigma, mean, sens.var, T, a, f, W)
                if ekf:                                        # calibrated increments
                    for s in range(4):
                        for c in range(3):
                            for w in range(W):
                                a[s, c, w] = a[s, c, w] - calib[3 + c, w] * T
                                f[s, c, w] = f[s, c, w] - calib[c, w] * T
                if midpoint:
                    for r in range(3):
                        for c in range(3):
                            for w in range(W):
                                Cm[r, c, w] = C[r, c, w]
                elif not first_estimate:
                    if general:
                        transition_rows_gm_lanes(C, fm.Gammas, M, W)
                    else:
                        transition_rows_lanes(C, fm.Gamma, M, W)   # linearised at D_p,INS,k−1^b
                if general:                                    # Φ = Φ' diag(scale): decay, then Φ'
                    scale_states_lanes(PX, fm.scale, W)
                step_lanes(mech, a, f, q, C, v, phi, dvb, r4, W)
                if midpoint:                                   # Φ at ½(D_k−1 + D_k)
                    for r in range(3):
                        for c in range(3):
                            for w in range(W):
                                Cm[r, c, w] = 0.5 * (Cm[r, c, w] + C[r, c, w])
                    if general:
                        transition_rows_gm_lanes(Cm, fm.Gammas, M, W)
                    else:
                        transition_rows_lanes(Cm, fm.Gamma, M, W)
                if scale_factors:                              # the step's mean sensed f, ω
                    for c in range(3):
                        for w in range(W):
                            fb[c, w] = (f[0, c, w] + f[1, c, w] + f[2, c, w] + f[3, c, w]) / (4.0 * T)
                            wb[c, w] = (a[0, c, w] + a[1, c, w] + a[2, c, w] + a[3, c, w]) / (4.0 * T)
                    scale_factor_rows_lanes(M, fb, wb, fm.sa, fm.sg, W)
                kalman.predict_lanes(PX, fm.PhiA, M, fm.qd, Y, W, N)
                if general:
                    kalman.add_off_diagonal_lanes(PX, fm.Q_off, W)
                velocity_z_lanes(v, sens.vel_noise, i, b0, nb, z, 0, W)
                if has_mag:
                    magnetometer_z_lanes(C, sens.mag, i, b0, nb, sens.mag_field, z, 3, W)
                record = k % fm.record_every == 0
                if record:
                    for w in range(nb):
                        for s in range(N + 1):
                            for t in range(N):
                                rec.prior[b0 + w, r_i, s, t] = PX[s, t, w]
                        for s in range(4):
                            rec.q[b0 + w, r_i, s] = q[s, w]
                        for s in range(3):
                            rec.v[b0 + w, r_i, s] = v[s, w]
                        for s in range(N_CALIB):
                            rec.calib[b0 + w, r_i, s] = calib[s, w]
                if direct:
                    kalman.update_direct_lanes(PX, z, fm.R, S, Sinv, K, WT, Tm, nu, W, N)
                else:
                    kalman.update_velocity_mag_lanes(PX, z, fm.Hc, fm.R, S, Sinv, PHT, K, WT, Tm, work, nu, W, N)
                if record:                                     # the posterior, before the reset
                    for w in range(nb):
                        for s in range(N + 1):
                            for t in range(N):
                                rec.post[b0 + w, r_i, s, t] = PX[s, t, w]
                        for s in range(m):
                            rec.nu[b0 + w, r_i, s] = nu[s, w]
                            rec.S[b0 + w, r_i, s] = S[s, s, w]
                if ekf and k % fm.reset_every == 0:
                    # reset: velocity, attitude correction, accumulated calibration; x̂ ← 0
                    if not fm.zupt:
                        for s in range(3):
                            for w in range(W):
                                v[s, w] = v[s, w] - PX[N, s, w]
                    for s in range(3):
                        for w in range(W):
                            phi[s, w] = PX[N, N_NAV - 3 + s, w]
                    reset_lanes(phi, q, C, r4, W)
                    if fm.zupt:
                        for s in range(3):
                            for w in range(W):
                                v[s, w] = 0.0
                    for s in range(N_CALIB):
                        for w in range(W):
                            calib[s, w] = calib[s, w] + PX[N, N_NAV + s, w]
                    for s in range(N):
                        for w in range(W):
                            PX[N, s, w] = 0.0
                if record:
                    for w in range(nb):
                        for s in range(4):
                            rec.q_post[b0 + w, r_i, s] = q[s, w]
                        for s in range(N_CALIB):
                            rec.calib_post[b0 + w, r_i, s] = calib[s, w]
                    r_i += 1

    return advance_variant
