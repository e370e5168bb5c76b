"""A batch's set-up: everything the time loop starts from, built once by :func:`make_setup`.

:class:`BatchSetup` is frozen: the driver (:mod:`insalign.engine.batch`) copies what the loop
changes into its own :class:`insalign.filter.loop.Lanes`; the recorder
(:mod:`insalign.engine.recorder`) reads the rest. Building it draws, in this order, from the
runs' streams (:func:`insalign.core.seeds.run_streams`): the simulator's truth, the coarse
window's increments (the initial attitude), the aiding's constants — the same order as before
the split, so a run's numbers do not change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.rotations import C_from_quat, C_from_rotvec
from insalign.core.seeds import run_streams
from insalign.core.states import (
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    ACCEL_SCALE,
    GYRO_MISALIGNMENT,
    GYRO_SCALE,
    N_NAV,
    SECOND_ORDER,
    StateLayout,
)
from insalign.engine.truth import SensorTruth, sensor_constants
from insalign.filter import kalman
from insalign.filter.loop import LANES, Feedback, FilterModel, Variant, to_lanes
from insalign.physics.error_model import Discretisation, sensed_terms
from insalign.physics.imu import make_simulator
from insalign.physics.imu_source import ImuSource
from insalign.physics.inertial_frame import inertial_frame_alignment
from insalign.physics.measurements import LEVER_ARM_VELOCITY, Aiding
from insalign.physics.strapdown import StrapdownINS
from insalign.physics.triad import triad_from_increments
from insalign.scenario.plan import Plan


@dataclass(frozen=True)
class BatchSetup:
    """What a batch of B runs starts from (SI; NED navigation frame, body axes).

    Attributes
    ----------
    plan : Plan
        The plan the batch runs.
    runs : ndarray of int, shape (B,)
        Global run indices.
    streams : list of dict
        Each run's named random streams (:func:`insalign.core.seeds.run_streams`).
    mode : {"monte_carlo", "recorded"}
        Simulated, or a recorded log (``align process``: estimates recorded too).
    imu : ImuSource
        The simulator, or the recording given to :func:`make_setup` (a stream: the driver draws
        from it chunk by chunk).
    has_truth : bool
        Whether the source knows its truth (errors, truth and NEES recorded).
    q_true : ndarray, shape (4,) or None
        A recording's own true attitude ``q_ned_from_body``; None: the plan's
        (:meth:`Plan.true_attitude_q`).
    sensor : SensorTruth
        The runs' sensor constants the bias and calibration states estimate.
    ins : StrapdownINS
        The INS at t = 0 (attitude ``D_p^b`` from TRIAD, the inertial-frame alignment or a given
        ψ0; v = 0); its mechanisation constants ``ins.mech``. Read only: the loop's lanes hold the
        state it advances.
    C_first : ndarray, shape (B, 3, 3)
        The first estimate of the attitude ``C_ned_from_body``: where ``jacobian: first_estimate``
        keeps Φ, and the attitude P(0) (``filter.p0: triad``) and Q_d (``qd: from_imu``) are
        evaluated at.
    disc : Discretisation
        The error model's discretisation over a step.
    aiding : Aiding
        The measurements, with each run's drawn constants.
    P0 : ndarray, shape (B, N, N)
        Each run's P(0).
    PX0 : ndarray, shape (B, N + 1, N)
        ``[P(0) ; x̂(0)ᵀ]``: x̂(0) the unbiased prior (:meth:`Plan.initial_estimate`).
    width : int
        Runs per lane block W.
    qd : ndarray, shape (nb, N, W)
        Each run's diagonal of Q_d in lanes.
    Q_off : ndarray, shape (nb, N, N, W) or (nb, 1, 1, W)
        Its off-diagonal (general process model; else zeros of the small shape).
    model : FilterModel
        The filter's constants.
    variant : Variant
        Which phases the loop runs.
    """

    plan: Plan
    runs: np.ndarray
    streams: list
    mode: str
    imu: ImuSource
    has_truth: bool
    q_true: np.ndarray | None
    sensor: SensorTruth
    ins: StrapdownINS
    C_first: np.ndarray
    disc: Discretisation
    aiding: Aiding
    P0: np.ndarray
    PX0: np.ndarray
    width: int
    qd: np.ndarray
    Q_off: np.ndarray
    model: FilterModel
    variant: Variant

    @property
    def layout(self) -> StateLayout:
        """The filter's state layout (the plan's)."""
        return self.plan.layout

    @property
    def n_runs(self) -> int:
        """B, the runs of the batch."""
        return len(self.runs)


def make_setup(plan: Plan, runs: np.ndarray, imu: ImuSource | None = None) -> BatchSetup:
    """Build the set-up of the runs ``runs`` (global indices, (B,) int) of ``plan``.

    Parameters
    ----------
    plan : Plan
        From :func:`insalign.make_plan`.
    runs : ndarray of int, shape (B,)
        Global run indices.
    imu : ImuSource, optional
        A source to use instead of the simulator (``align process``:
        :class:`insalign.io.log_source.RecordedImu`, one run, ``mode = "recorded"``); its
        ``has_truth`` says whether errors can be recorded and its ``q_true_ned_from_body`` is then
        the true attitude.

    Returns
    -------
    BatchSetup
    """
    streams = [run_streams(plan.scenario.monte_carlo.seed, int(r)) for r in runs]
    n_samples = plan.imu_site.samples_before_navigation + plan.n_sub * plan.n_steps
    mode = "monte_carlo" if imu is None else "recorded"
    source = imu if imu is not None else make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec,
                                                        streams, total_samples=n_samples)
    B, layout = len(runs), plan.layout
    sensor = sensor_constants(source, layout, B)
    ins = StrapdownINS(initial_attitude(plan, source), plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    C_first = ins.C_ned_from_body.copy()
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, layout,
                                bias_rate_rps=plan.bias_rate_rps, **plan.centre_oscillators)
    aiding = Aiding.of(plan.aiding_spec)
    aiding.draw_constants(streams)         # each run's magnetometer errors, its own streams
    n = layout.n
    if plan.p0_per_run:
        P0 = plan.initial_covariance(np.swapaxes(C_first, -1, -2))
    else:
        P0 = np.broadcast_to(plan.P0, (B, n, n)).copy()
    PX0 = np.zeros((B, n + 1, n))
    PX0[:, :n] = P0
    PX0[:, n] = plan.initial_estimate(P0)        # unbiased prior: the c states start at E[c]
    W = lane_width(B)
    qd, Q_off = process_noise_lanes(plan, C_first, W)
    return BatchSetup(plan=plan, runs=runs, streams=streams, mode=mode, imu=source,
                      has_truth=bool(source.has_truth), q_true=None if imu is None else imu.q_true_ned_from_body,
                      sensor=sensor, ins=ins, C_first=C_first, disc=disc, aiding=aiding, P0=P0, PX0=PX0,
                      width=W, qd=qd, Q_off=Q_off, model=filter_model(plan, disc, aiding),
                      variant=variant_of(plan, aiding))


def lane_width(B: int) -> int:
    """Runs per lane block for a batch of B runs: LANES, or B rounded up to a multiple of 4."""
    return LANES if B >= LANES else -(-B // 4) * 4


def initial_attitude(plan: Plan, imu: ImuSource) -> np.ndarray:
    """Initial INS attitude ``C_ned_from_body`` (B, 3, 3): TRIAD or the inertial-frame alignment
    over the window (draws the window's increments from ``imu``), or a given ψ0."""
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


def process_noise_lanes(plan: Plan, C_first: np.ndarray, W: int) -> tuple[np.ndarray, np.ndarray]:
    """Each run's Q_d in lanes of width W: its diagonal (nb, N, W) and, with the general process
    model, its off-diagonal (nb, N, N, W) — evaluated at the run's own first (coarse) attitude
    ``C_first`` (B, 3, 3) ``C_ned_from_body`` with ``qd: from_imu`` (:meth:`Plan.process_noise_at`)."""
    B, n = C_first.shape[0], plan.layout.n
    if not plan.general_process_model:
        return to_lanes(np.broadcast_to(plan.qd_sigma ** 2, (B, n)), W), np.zeros((-(-B // W), 1, 1, W))
    Qd = plan.process_noise_at(C_first)
    i = np.arange(n)
    qd = Qd[:, i, i]
    Q_off = Qd.copy()
    Q_off[:, i, i] = 0.0
    return to_lanes(qd, W), to_lanes(Q_off, W)


def filter_model(plan: Plan, disc: Discretisation, aiding: Aiding) -> FilterModel:
    """The filter's constants (:class:`insalign.filter.loop.FilterModel`, SI) for ``plan``, its
    discretisation and its measurements."""
    H = aiding.H
    c = int(np.flatnonzero(np.any(H != 0, axis=0)).max()) + 1       # H = [H_c 0]
    lay = plan.layout
    n = lay.n
    scale, Gammas = np.ones(n), np.zeros((6, 6, 6))
    if plan.general_process_model:
        if disc.decay is None:            # random constants: every column's Γ is Γ
            Gammas[:] = disc.Gamma
        else:
            scale, Gammas = disc.predict_factors()
    sa, sg = scale_factor_columns(lay)
    pairs, pair_phi, pair_q = disc.centre_step()
    gm0 = lay.gauss_markov.start - N_NAV                # M's column of the first Gauss–Markov state
    fb = Feedback(cal=np.array(lay.calibration_states, dtype=np.int64),
                  c0=lay.slice(SECOND_ORDER).start if lay.has(SECOND_ORDER) else -1,
                  f_ned=-np.asarray(plan.gravity_ned, float), jacobian=plan.reset_covariance == "jacobian",
                  comp=np.array([lay.calibration_start(g) for g in (GYRO_MISALIGNMENT, ACCEL_MISALIGNMENT, ACCEL_K2)],
                                dtype=np.int64))
    return FilterModel(PhiA=disc.Phi_A.copy(), Gamma=disc.Gamma.copy(), M0=disc.constant_rows(),
                       Hc=np.ascontiguousarray(H[:, :c]), R=aiding.R,
                       reset_every=int(plan.reset_every), zupt=bool(plan.zupt), record_every=int(plan.record_every),
                       scale=np.ascontiguousarray(scale), Gammas=np.ascontiguousarray(Gammas),
                       sa=sa, sg=sg, gm0=gm0, feedback=fb, terms=sensed_terms(lay),
                       pairs=pairs, pair_phi=pair_phi, pair_q=pair_q,
                       g_ned=np.asarray(plan.gravity_ned, float), step_dt=float(plan.step_dt_s),
                       lever=bool(aiding.parts[0].kind == LEVER_ARM_VELOCITY),
                       lever_arm=np.asarray(aiding.parts[0].lever_arm_m, float),
                       earth_rate=np.asarray(plan.earth_rate_ned_rps, float))


def variant_of(plan: Plan, aiding: Aiding) -> Variant:
    """Which phases the loop runs for ``plan`` and its measurements (:class:`insalign.filter.loop.Variant`)."""
    rows = aiding.attitude_rows
    return Variant(direct=kalman.is_direct(aiding.H) and not rows, ekf=plan.kind == "ekf",
                   first_estimate=plan.jacobian == "first_estimate", general=bool(plan.general_process_model),
                   scale_factors=plan.layout.has(ACCEL_SCALE), midpoint=plan.moving,
                   n_states=plan.layout.n, n_meas=aiding.m, attitude_rows=rows,
                   moving_base=plan.moving_base_model)


def scale_factor_columns(layout: StateLayout) -> tuple[int, int]:
    """The first state index of the accelerometer and gyro scale factors (−1, −1: not estimated)."""
    if not layout.has(ACCEL_SCALE):
        return -1, -1
    return layout.slice(ACCEL_SCALE).start, layout.slice(GYRO_SCALE).start
