"""The engine: IMU → TRIAD → strapdown INS → Kalman filter for a batch of runs.

One time loop for both filters — the EKF is the LKF plus sensor compensation with the
accumulated calibration and a reset after the update — :func:`insalign.filter.loop.advance`, in
two backends chosen here (``INSALIGN_ENGINE`` or ``engine=``):

* ``compiled`` (default): the loop compiled by numba, its phases the per-lane kernels of the
  physics and filter modules, over blocks of W runs ("lanes"), a chunk of steps per call;
* ``reference`` (for tests): the same loop run by Python with the plain numpy twins of the
  phases (readable forms: :func:`~insalign.physics.strapdown.mechanise`, a whole Φ into
  :func:`kalman.predict`, :func:`kalman.update`, :meth:`Velocity.z`/:meth:`Magnetometer.z`).

The loop hands its raw records (:class:`insalign.filter.loop.Records`: ``[P ; xᵀ]`` before and
after the update, ν, diag S, the INS attitude and velocity, the EKF calibration) to
:class:`_Recorder`, which turns them into the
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

``run_batch(…, imu=source)`` replays a recorded log (:class:`insalign.io.log_source.RecordedImu`,
``align process``) through the same loop: the file's ``mode = "recorded"`` adds the estimates
(``estimate_*``, ``attitude_*``) and, without a truth, leaves out ``truth``/``error_*``/``nees_*``.
"""

from __future__ import annotations

import os

import numpy as np

from insalign.core.jit import ENGINE_ID
from insalign.core.rotations import (
    C_from_quat,
    C_from_rotvec,
    euler_from_C_ned_from_body,
    quat_from_rotvec,
    quat_multiply,
)
from insalign.core.schema import BatchResult
from insalign.core.seeds import run_streams
from insalign.core.states import (
    ACCEL_INSTABILITY,
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    ACCEL_SCALE,
    CENTRE_GROUPS,
    GYRO_MISALIGNMENT,
    GYRO_SCALE,
    IMU_ACCEL,
    IMU_GYRO,
    N_NAV,
    PSI,
    SECOND_ORDER,
    V,
)
from insalign.engine.truth import sensor_truth
from insalign.filter import kalman
from insalign.filter.loop import (
    BACKENDS,
    CHUNK_STEPS,
    LANES,
    Feedback,
    FilterModel,
    Lanes,
    Records,
    Sensors,
    Variant,
    advance,
    from_lanes,
    to_lanes,
)
from insalign.physics.error_model import Discretisation, misalignment, sensed_terms
from insalign.physics.imu import make_simulator
from insalign.physics.imu_source import ImuSource
from insalign.physics.inertial_frame import inertial_frame_alignment
from insalign.physics.measurements import LEVER_ARM_VELOCITY, Aiding, step_end_weights
from insalign.physics.second_order import second_order_term
from insalign.physics.strapdown import StrapdownINS
from insalign.physics.triad import triad_from_increments
from insalign.scenario.plan import Plan

#: The velocity block, measured directly: ``nees_hidden_*`` covers the states after it.
N_MEASURED = V.stop


def engine_name(requested: str | None = None) -> str:
    """``compiled`` unless ``requested`` or ``$INSALIGN_ENGINE`` says ``reference``."""
    want = (requested or os.environ.get("INSALIGN_ENGINE") or "compiled").lower()
    if want not in BACKENDS:
        raise ValueError(f"INSALIGN_ENGINE must be one of {', '.join(BACKENDS)}, not {want!r}")
    return want


def engine_id(requested: str | None = None) -> str:
    """What the results file records as its ``engine``: ``numba-0.68.1`` or ``reference-numpy-2.4.6``."""
    return ENGINE_ID if engine_name(requested) == "compiled" else f"reference-numpy-{np.__version__}"


def initial_attitude(plan: Plan, imu: ImuSource) -> np.ndarray:
    """Initial INS attitude ``C_ned_from_body`` (B, 3, 3): TRIAD or the inertial-frame alignment
    over the window, or a given ψ0."""
    B = imu.n_runs
    C_true = plan.C_body_from_ned.T
    if plan.scenario.ins.alignment == "given":
        # D_p^b = D_p^t D_t^b with D_p^t = exp(−[ψ0×]); on a moving base D_t^b of each run at t = 0
        moving = imu.true_motion(np.zeros(1)) if imu.has_truth else None
        if moving is not None:
            C_true = C_from_quat(moving[0][:, 0])
        return np.broadcast_to(C_from_rotvec(-plan.initial_misalignment_rad) @ C_true, (B, 3, 3)).copy()
    dtheta, dv = imu.increments(plan.n_coarse)
    if plan.scenario.ins.alignment == "inertial_frame":
        return inertial_frame_alignment(dtheta, dv, plan.imu_dt_s, plan.gravity_ned, plan.earth_rate_ned_rps)
    return triad_from_increments(dtheta, dv, plan.imu_dt_s, plan.gravity_ned, plan.earth_rate_ned_rps)


class _Setup:
    """Everything a batch starts from: streams, truth, IMU, initial INS state, models.

    ``imu``: an IMU source (:class:`~insalign.physics.imu_source.ImuSource`) to use instead of the
    simulator (``align process``: :class:`insalign.io.log_source.RecordedImu`, one run, ``mode =
    "recorded"``); its ``has_truth`` says whether errors can be recorded and its
    ``q_true_ned_from_body`` is then the true attitude (a simulator's is the plan's,
    :meth:`Plan.true_attitude_q`).
    """

    def __init__(self, plan: Plan, runs: np.ndarray, imu: ImuSource | None = None):
        self.plan, self.runs = plan, runs
        self.streams = [run_streams(plan.scenario.monte_carlo.seed, int(r)) for r in runs]
        n_samples = plan.imu_site.samples_before_navigation + plan.n_sub * plan.n_steps
        self.mode = "monte_carlo" if imu is None else "recorded"
        self.imu = imu if imu is not None else make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec,
                                                              self.streams, total_samples=n_samples)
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
            self.scale = np.concatenate([sf[:, IMU_ACCEL], sf[:, IMU_GYRO]], axis=1)   # → state order
            self._calibration_truth(plan.layout, len(runs))
        C0 = initial_attitude(plan, self.imu)
        self.ins = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
        #: the first estimate of the attitude (TRIAD): where ``jacobian: first_estimate`` keeps Φ
        self.C_first = self.ins.C_ned_from_body.copy()
        self.layout = plan.layout
        self.disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, plan.layout,
                                         bias_rate_rps=plan.bias_rate_rps,
                                         **plan.centre_oscillators)
        self.aiding = Aiding.of(plan.aiding_spec)
        self.aiding.draw_constants(self.streams)         # each run's magnetometer errors, its own streams
        n, B = plan.layout.n, len(runs)
        if plan.p0_per_run:
            self.P0 = plan.initial_covariance(np.swapaxes(self.C_first, -1, -2))
        else:
            self.P0 = np.broadcast_to(plan.P0, (B, n, n)).copy()


    def _calibration_truth(self, layout, B: int) -> None:
        """Misalignments and k₂ (simulated, with scale-factor states): a term without states of its
        own stays in the bias states' truth (its constant at rest); with states, the truth
        ``misalignment`` (B, 9) and ``k2`` (B, 3) of :func:`insalign.engine.truth.sensor_truth`
        (None: no such states)."""
        imu = self.imu
        self.misalignment = self.k2 = None
        mis, k2 = getattr(imu, "misalignment", None), getattr(imu, "k2", None)
        if layout.has(GYRO_MISALIGNMENT):
            self.misalignment = np.zeros((B, 9)) if mis is None else mis
        elif getattr(imu, "drift_misalignment", None) is not None:
            self.drift = self.drift + imu.drift_misalignment
            self.bias = self.bias + imu.bias_misalignment
        if layout.has(ACCEL_K2):
            self.k2 = np.zeros((B, 3)) if k2 is None else k2
        elif getattr(imu, "bias_k2", None) is not None:
            self.bias = self.bias + imu.bias_k2


class _Recorder:
    """Turns raw records into the schema arrays of a batch (bulk numpy over records)."""

    def __init__(self, setup: _Setup):
        p = setup.plan
        self.plan, self.setup = p, setup
        self.res = BatchResult.allocate(setup.runs, p.kind, p.n_records, setup.aiding.m, setup.layout.n,
                                        mode=setup.mode, truth=setup.truth, n_calib=setup.layout.n_calibration)
        self.res.arrays["P0"][...] = setup.P0
        self.ekf = p.kind == "ekf"
        self.c = setup.layout.slice(SECOND_ORDER) if setup.layout.has(SECOND_ORDER) else None
        lay = setup.layout
        self.instability = lay.gauss_markov if lay.has(ACCEL_INSTABILITY) else None
        self.estimates = setup.mode == "recorded"

    def initial(self, PX0: np.ndarray, ins: StrapdownINS) -> None:
        """Record 0: the initial condition (x̂ = 0, P(0))."""
        s = self.setup
        B = len(s.runs)
        calib0 = np.zeros((B, 1, s.layout.n_calibration))
        varying = s.imu.time_varying_errors and s.truth
        sensor = s.imu.current_sensor_errors()[:, None] if varying else None
        instability = s.imu.current_instability()[:, None] if varying and self.instability is not None else None
        q0, v0 = ins.q_ned_from_body[:, None], ins.v_ned[:, None]
        self.write(np.array([0]), Records(PX0[:, None], PX0[:, None], None, None, q0, v0, calib0, calib0, q0),
                   np.array([False]), sensor, instability)

    def write(self, j, raw: Records, reset, sensor=None, instability=None) -> None:
        """Records j (r,) from the raw records (:class:`insalign.filter.loop.Records`, (B, r, …);
        ν and diag S None at record 0); reset (r,); sensor (B, r, 6): the true sensor errors
        ``[ε | ∇]`` at the records when they vary in time (:meth:`ImuSimulator.sensor_errors` of
        the step's last sample), None: the constants; instability (B, r, 6): their Gauss–Markov
        part ``[ε_GM | ∇_GM]`` when the layout has the instability states."""
        s, res, n = self.setup, self.res, self.setup.layout.n
        a = res.arrays
        for tag, PX in (("prior", raw.prior), ("post", raw.post)):
            a[f"sigma_{tag}"][:, j] = kalman.sigmas(PX[..., :n, :])
        if raw.nu is not None:
            a["innovation"][:, j] = raw.nu
            a["innovation_sigma"][:, j] = np.sqrt(raw.S)
        if self.ekf:
            a["calibration"][:, j] = raw.calib_post
        if self.estimates:
            self._estimates(j, raw.prior, raw.post, raw.q, raw.calib)
        if s.truth:
            self._errors(j, raw, reset, sensor, instability)

    def _estimates(self, j, prior, post, q, calib) -> None:
        """The estimates themselves (``mode = "recorded"``): x̂ with the sensor states as the total
        estimate, and the attitude estimate exp([ψ̂⁺×]) D_p^b (what the EKF's reset makes) with σ."""
        a, n = self.res.arrays, self.setup.layout.n
        for tag, PX in (("prior", prior), ("post", post)):
            x = PX[..., n, :].copy()
            x[..., list(self.setup.layout.calibration_states)] += calib
            a[f"estimate_{tag}"][:, j] = x
        psi = post[..., n, PSI]
        att, sig = attitude_estimate(q, psi, post[..., PSI, PSI])
        a["attitude_post"][:, j] = att
        a["attitude_sigma_post"][:, j] = sig

    def _errors(self, j, raw: Records, reset, sensor, instability=None) -> None:
        """Estimate minus truth, the truth and the NEES."""
        s, res, n = self.setup, self.res, self.setup.layout.n
        prior, post, _, _, q, v, calib, calib_post, q_post = raw                  # Records' fields
        if sensor is None:
            bias, drift = s.bias[:, None], s.drift[:, None]
        else:
            bias, drift = sensor[..., IMU_ACCEL], sensor[..., IMU_GYRO]
            if s.scale is not None:           # the scale factors are states of their own: not s ⊙ (f, ω) at rest
                bias = bias - (s.imu.bias - s.bias)[:, None]
                drift = drift - (s.imu.drift - s.drift)[:, None]
        gm = None
        if self.instability is not None:         # the turn-on part is the rest ([accel | gyro] states)
            gm = (np.zeros(bias.shape[:1] + (1, 6)) if instability is None
                  else np.concatenate([instability[..., IMU_ACCEL], instability[..., IMU_GYRO]], axis=-1))
            bias, drift = bias - gm[..., 0:3], drift - gm[..., 3:6]
        truth = np.empty(v.shape[:2] + (n,))
        truth[..., V] = v
        # the plan's true attitude (per record with a motion profile), a moving base's per run and
        # record (with its velocity), or a recording's own
        steps = np.asarray(j) * self.plan.record_every
        moving = s.imu.true_motion(steps * self.plan.step_dt_s) if s.truth else None
        if moving is not None:
            q_true, v_true = moving
            truth[..., V] = v - v_true
        else:
            q_true = self.plan.true_attitude_q(steps) if s.q_true is None else s.q_true
        truth[..., PSI] = misalignment(q, q_true)
        sensor_truth(self.setup, truth, bias, drift, calib)
        if self.c is not None:
            truth[..., self.c] = second_order_term(truth[..., PSI], -self.plan.gravity_ned)
        if gm is not None:
            truth[..., self.instability] = gm
        for i, value in s.aiding.true_states().items():     # the aiding's own constants (δD, hard iron)
            truth[..., i] = value[:, None]
        if s.layout.centre_axes:
            self._centre_truth(truth, steps)
        e_prior = prior[..., n, :] - truth
        e_post = post[..., n, :] - truth
        if self.ekf and reset.any():
            # after a reset: e_ΔV = ΔV̂⁺ − V_INS,k (the error P describes; the assignment's −V_INS
            # is −truth_ΔV), e_ψ of the corrected attitude, the fed-back sensor states' e = −(what
            # is left after the new calibration), e_c of the c moved to the new attitude
            e = e_post[:, reset]
            q_t = q_true if q_true.ndim == 1 else (q_true[reset] if q_true.ndim == 2 else q_true[:, reset])
            psi_post = misalignment(q_post[:, reset], q_t)
            e[..., PSI] = -psi_post
            left = np.empty_like(e)
            b_r = bias if bias.shape[1] == 1 else bias[:, reset]
            d_r = drift if drift.shape[1] == 1 else drift[:, reset]
            sensor_truth(self.setup, left, b_r, d_r, calib_post[:, reset])
            cal = list(s.layout.calibration_states)
            e[..., cal] = -left[..., cal]
            if self.c is not None:
                f = -self.plan.gravity_ned
                c_post = e[..., self.c] + truth[:, reset][..., self.c]              # ĉ⁺ before the move
                c_hat = c_post - second_order_term(post[:, reset][..., n, PSI], f)
                e[..., self.c] = c_hat - second_order_term(psi_post, f)
            e_post[:, reset] = e
        a = res.arrays
        a["truth"][:, j] = truth
        for tag, PX, e in (("prior", prior, e_prior), ("post", post, e_post)):
            P = PX[..., :n, :]
            a[f"error_{tag}"][:, j] = e
            # the velocity is measured directly with a noise-free z and R a regulariser: its σ is
            # pessimistic by construction; the NEES of the other states judges the filter honestly
            a[f"nees_{tag}"][:, j], a[f"nees_hidden_{tag}"][:, j] = kalman.nees(e, P, first=N_MEASURED)

    def _centre_truth(self, truth, steps) -> None:
        """The centre oscillators' true states (the simulator's sway; zeros when the source does
        not know it: a recording brings no centre motion)."""
        s = self.setup
        bm = getattr(s.imu, "base_motion", None)
        for k in s.layout.centre_axes:
            sl = s.layout.slice(CENTRE_GROUPS[k])
            truth[..., sl] = 0.0 if bm is None else bm.centre_states(steps * self.plan.step_dt_s)[:, :, k]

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


def run_batch(plan: Plan, runs, engine: str | None = None, imu: ImuSource | None = None) -> BatchResult:
    """Simulate and filter the runs ``runs`` (global indices) together, in memory.

    Parameters
    ----------
    plan : Plan
        From :func:`insalign.make_plan`.
    runs : iterable of int
        Global run indices: run r draws only from ``SeedSequence(seed).spawn(runs)[r]``, so a
        run's numbers do not depend on the batch it is in.
    engine : {"compiled", "reference"}, optional
        The numba loop (default, also ``$INSALIGN_ENGINE``) or the same loop with the plain numpy
        forms; they agree to rounding.
    imu : ImuSource, optional
        A recorded IMU source instead of the simulator (one run).

    Returns
    -------
    BatchResult
        Arrays (run, record, state) in SI: errors, σ before and after each update, truth, NEES
        (the state order of :mod:`insalign.core.states`).
    """
    runs = np.asarray(runs, dtype=np.int64)
    setup = _Setup(plan, runs, imu)
    rec = _Recorder(setup)
    B, n = len(runs), setup.layout.n
    PX0 = np.zeros((B, n + 1, n))
    PX0[:, :n] = setup.P0
    PX0[:, n] = plan.initial_estimate(setup.P0)        # unbiased prior: the c states start at E[c]
    rec.initial(PX0, setup.ins)
    return rec.finish(_run(setup, rec, PX0, engine_name(engine)))


def warm_up(plan: Plan, engine: str | None = None) -> None:
    """Compile the kernel for this plan's variant in this process (or load it from the cache),
    by running one run for one chunk: worker processes then only load the cache."""
    if engine_name(engine) != "compiled":
        return
    import dataclasses

    small = dataclasses.replace(plan, n_steps=min(plan.n_steps, max(plan.record_every, 1)))
    run_batch(small, np.array([0]), engine="compiled")


# --- the driver: chunks of steps through the one time loop ------------------------------------

def _process_noise_lanes(plan: Plan, setup: _Setup, W: int) -> tuple[np.ndarray, np.ndarray]:
    """Each run's Q_d in lanes: its diagonal (nb, N, W) and, with the general process model, its
    off-diagonal (nb, N, N, W) — evaluated at the run's own first (coarse) attitude with ``qd: from_imu``
    (:meth:`Plan.process_noise_at`)."""
    B, n = len(setup.runs), setup.layout.n
    if not plan.general_process_model:
        return to_lanes(np.broadcast_to(plan.qd_sigma ** 2, (B, n)), W), np.zeros((-(-B // W), 1, 1, W))
    Qd = plan.process_noise_at(setup.C_first)
    i = np.arange(n)
    qd = Qd[:, i, i]
    Q_off = Qd.copy()
    Q_off[:, i, i] = 0.0
    return to_lanes(qd, W), to_lanes(Q_off, W)


def _filter_model(plan: Plan, setup: _Setup) -> FilterModel:
    H = setup.aiding.H
    c = int(np.flatnonzero(np.any(H != 0, axis=0)).max()) + 1       # H = [H_c 0]
    n = setup.layout.n
    scale, Gammas = np.ones(n), np.zeros((6, 6, 6))
    if plan.general_process_model:
        if setup.disc.decay is None:            # random constants: every column's Γ is Γ
            Gammas[:] = setup.disc.Gamma
        else:
            scale, Gammas = setup.disc.predict_factors()
    sa, sg = _scale_factor_columns(setup.layout)
    pairs, pair_phi, pair_q = setup.disc.centre_step()
    lay = setup.layout
    gm0 = lay.gauss_markov.start - N_NAV                # M's column of the first Gauss–Markov state
    fb = Feedback(cal=np.array(lay.calibration_states, dtype=np.int64),
                  c0=lay.slice(SECOND_ORDER).start if lay.has(SECOND_ORDER) else -1,
                  f_ned=-np.asarray(plan.gravity_ned, float), jacobian=plan.reset_covariance == "jacobian",
                  comp=np.array([lay.calibration_start(g) for g in (GYRO_MISALIGNMENT, ACCEL_MISALIGNMENT, ACCEL_K2)],
                                dtype=np.int64))
    return FilterModel(PhiA=setup.disc.Phi_A.copy(), Gamma=setup.disc.Gamma.copy(), M0=setup.disc.constant_rows(),
                       Hc=np.ascontiguousarray(H[:, :c]), R=setup.aiding.R,
                       reset_every=int(plan.reset_every), zupt=bool(plan.zupt), record_every=int(plan.record_every),
                       scale=np.ascontiguousarray(scale), Gammas=np.ascontiguousarray(Gammas),
                       sa=sa, sg=sg, gm0=gm0, feedback=fb, terms=sensed_terms(lay),
                       pairs=pairs, pair_phi=pair_phi, pair_q=pair_q,
                       g_ned=np.asarray(plan.gravity_ned, float), step_dt=float(plan.step_dt_s),
                       lever=bool(setup.aiding.parts[0].kind == LEVER_ARM_VELOCITY),
                       lever_arm=np.asarray(setup.aiding.parts[0].lever_arm_m, float),
                       earth_rate=np.asarray(plan.earth_rate_ned_rps, float))


def variant_of(plan: Plan, setup: _Setup) -> Variant:
    """Which phases the loop runs for this plan (:class:`insalign.filter.loop.Variant`)."""
    rows = setup.aiding.attitude_rows
    return Variant(direct=kalman.is_direct(setup.aiding.H) and not rows, ekf=plan.kind == "ekf",
                   first_estimate=plan.jacobian == "first_estimate", general=bool(plan.general_process_model),
                   scale_factors=setup.layout.has(ACCEL_SCALE), midpoint=plan.moving,
                   n_states=setup.layout.n, n_meas=setup.aiding.m, attitude_rows=rows,
                   moving_base=plan.moving_base_model)


def plan_variant(plan: Plan) -> Variant:
    """The loop variant that :func:`run_batch` compiles for ``plan`` (set up for one run, one step)."""
    import dataclasses

    small = dataclasses.replace(plan, n_steps=1)
    return variant_of(small, _Setup(small, np.array([0])))


def true_attitude_body_from_ned(plan: Plan, imu: ImuSource, steps: np.ndarray) -> np.ndarray:
    """The true ``C_body_from_ned`` after navigation steps ``steps`` (r,): (B, r, 3, 3) on a moving
    base (each run's own), (1, r, 3, 3) on a turntable profile (one for every run)."""
    moving = imu.true_motion(np.asarray(steps) * plan.step_dt_s)
    q = plan.true_attitude_q(steps)[None] if moving is None else moving[0]
    return np.swapaxes(C_from_quat(q), -1, -2)


def step_end_rates(raw, sigma, mean_rate, var, n_sub: int) -> np.ndarray:
    """The gyro rate ω_ib^b (B, n, 3) rad/s at the end of each step of a chunk, extrapolated from its
    n_sub samples by their least-squares quadratic (:func:`insalign.physics.measurements.step_end_weights`;
    the samples' centres at (i + ½) T; the INS velocity the filter measures is the step end's)."""
    B = raw.shape[0]
    w = raw[..., 0:3] * sigma[0:3] + mean_rate[:, None, 0:3]
    if var is not None:
        w = w + var[..., 0:3]
    w = w.reshape(B, -1, n_sub, 3)
    return np.einsum("bnsc,s->bnc", w, step_end_weights(n_sub))


def _scale_factor_columns(layout) -> tuple[int, int]:
    if not layout.has(ACCEL_SCALE):
        return -1, -1
    return layout.slice(ACCEL_SCALE).start, layout.slice(GYRO_SCALE).start


def _run(setup: _Setup, rec: _Recorder, PX0: np.ndarray, backend: str) -> np.ndarray:
    """Every step of the batch through :func:`insalign.filter.loop.advance`, CHUNK_STEPS at a time.
    Returns the final P (B, N, N)."""
    plan, imu, aiding = setup.plan, setup.imu, setup.aiding
    B, m, re = len(setup.runs), aiding.m, plan.record_every
    W = LANES if B >= LANES else -(-B // 4) * 4
    ins = setup.ins
    st = Lanes(to_lanes(imu.mean_rate, W), to_lanes(ins.q_ned_from_body, W), to_lanes(ins.C_ned_from_body, W),
               to_lanes(setup.C_first, W), to_lanes(ins.v_ned, W), to_lanes(PX0, W),
               np.zeros((-(-B // W), setup.layout.n_calibration, W)), *_process_noise_lanes(plan, setup, W))
    n_x = setup.layout.n
    fm = _filter_model(plan, setup)
    loop = advance(variant_of(plan, setup), backend)
    mech = ins.mech
    parts, consts = aiding.part_rows, aiding.constants
    no_var = np.empty((B, 0, 6))
    raw_rec = Records.allocate(B, CHUNK_STEPS // re + 1, n_x, m, setup.layout.n_calibration)
    k = 0
    while k < plan.n_steps:
        n = min(CHUNK_STEPS, plan.n_steps - k)
        raw = np.ascontiguousarray(imu.draw(plan.n_sub * n))
        var = imu.variation(plan.n_sub * n)
        moving = imu.motion_delta(plan.n_sub * n)
        # the loop's per-sample additive rate: bias walk and turntable motion (the same for all runs)
        if moving is not None and moving.ndim == 2:
            moving = moving[None]
        sensed_var = var if moving is None else (moving if var is None else var + moving)
        if sensed_var is not None:
            sensed_var = np.ascontiguousarray(np.broadcast_to(sensed_var, (B,) + sensed_var.shape[1:]))
        rates = None
        if aiding.needs_rates:              # the lever arm's velocity: the gyros' rate at each step's end
            rates = step_end_rates(raw, imu.sigma, imu.mean_rate, sensed_var, plan.n_sub)
        C_true = None
        if aiding.needs_attitude and plan.moving and setup.truth:     # the field turns in the body
            C_true = true_attitude_body_from_ned(plan, imu, np.arange(k + 1, k + n + 1))
        samples = aiding.samples(setup.streams, n, rates, setup.C_first, C_true, k0=k)
        sens = Sensors(raw, no_var if sensed_var is None else sensed_var, imu.sigma, float(imu.T),
                       parts, samples, consts)
        loop(mech, fm, sens, st, raw_rec, B, k, n)
        steps = np.arange(k + 1, k + n + 1)
        ks = steps[steps % re == 0]
        r = len(ks)
        if r:
            reset = (ks % plan.reset_every == 0) if plan.kind == "ekf" else np.zeros(r, bool)
            # the true sensor errors at the step's last sample
            rows = plan.n_sub * (ks - k) - 1
            sensor = imu.step_sensor_errors(var, rows)
            instability = imu.step_instability(rows) if rec.instability is not None and sensor is not None else None
            head = raw_rec.head(r)
            missing = np.isnan(samples[:, ks - k - 1])          # no measurement there: no innovation
            if missing.any():
                head.nu[missing] = np.nan
                head.S[missing] = np.nan
            rec.write(ks // re, head, reset, sensor, instability)
        k += n
    return from_lanes(st.PX, B)[:, :n_x].copy()
