"""The engine's driver: IMU → TRIAD → strapdown INS → Kalman filter for a batch of runs.

One time loop for both filters — the EKF is the LKF plus sensor compensation with the
accumulated calibration and a reset after the update — :func:`insalign.filter.loop.advance`, in
two backends chosen here (``INSALIGN_ENGINE`` or ``engine=``):

* ``compiled`` (default): the loop compiled by numba, its phases the per-lane kernels of the
  physics and filter modules, over blocks of W runs ("lanes"), a chunk of steps per call;
* ``reference`` (for tests): the same loop run by Python with the plain numpy twins of the
  phases (readable forms: :func:`~insalign.physics.strapdown.mechanise`, a whole Φ into
  :func:`kalman.predict`, :func:`kalman.update`, :meth:`Velocity.z`/:meth:`Magnetometer.z`).

A batch is three hand-offs: :func:`insalign.engine.setup.make_setup` builds the frozen
:class:`~insalign.engine.setup.BatchSetup` (IMU source, initial INS, P(0)/x̂(0), Q_d lanes,
:class:`~insalign.filter.loop.FilterModel`, :class:`~insalign.filter.loop.Variant`); :func:`_run`
draws the IMU chunk by chunk and advances the loop's own :class:`~insalign.filter.loop.Lanes`;
its raw :class:`~insalign.filter.loop.Records` go to the :class:`~insalign.engine.recorder.Recorder`,
which reconstructs the truth (pure functions of :mod:`insalign.engine.truth`) and fills the
:class:`~insalign.core.schema.BatchResult`.

A run's numbers do not depend on its batch, its lane or the chunk length (tested).

``run_batch(…, imu=source)`` replays a recorded log (:class:`insalign.io.log_source.RecordedImu`,
``align process``) through the same loop: the file's ``mode = "recorded"`` adds the estimates
(``estimate_*``, ``attitude_*``) and, without a truth, leaves out ``truth``/``error_*``/``nees_*``.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from insalign.core.jit import ENGINE_ID
from insalign.core.rotations import C_from_quat
from insalign.core.schema import BatchResult
from insalign.engine.recorder import Recorder
from insalign.engine.setup import BatchSetup, make_setup
from insalign.filter.loop import (
    BACKENDS,
    CHUNK_STEPS,
    Lanes,
    Records,
    Sensors,
    Variant,
    advance,
    from_lanes,
    to_lanes,
)
from insalign.physics.imu_source import ImuSource
from insalign.physics.measurements import step_end_weights
from insalign.scenario.plan import Plan


def engine_name(requested: str | None = None) -> str:
    """``compiled`` unless ``requested`` or ``$INSALIGN_ENGINE`` says ``reference``."""
    want = (requested or os.environ.get("INSALIGN_ENGINE") or "compiled").lower()
    if want not in BACKENDS:
        raise ValueError(f"INSALIGN_ENGINE must be one of {', '.join(BACKENDS)}, not {want!r}")
    return want


def engine_id(requested: str | None = None) -> str:
    """What the results file records as its ``engine``: ``numba-0.68.1`` or ``reference-numpy-2.4.6``."""
    return ENGINE_ID if engine_name(requested) == "compiled" else f"reference-numpy-{np.__version__}"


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
    setup = make_setup(plan, np.asarray(runs, dtype=np.int64), imu)
    rec = Recorder(setup)
    rec.initial()
    return rec.finish(_run(setup, rec, engine_name(engine)))


def warm_up(plan: Plan, engine: str | None = None) -> None:
    """Compile the kernel for this plan's variant in this process (or load it from the cache),
    by running one run for one chunk: worker processes then only load the cache."""
    if engine_name(engine) != "compiled":
        return
    small = dataclasses.replace(plan, n_steps=min(plan.n_steps, max(plan.record_every, 1)))
    run_batch(small, np.array([0]), engine="compiled")


def plan_variant(plan: Plan) -> Variant:
    """The loop variant that :func:`run_batch` compiles for ``plan`` (set up
    for one run, one step)."""
    small = dataclasses.replace(plan, n_steps=1)
    return make_setup(small, np.array([0])).variant


# --- the driver: chunks of steps through the one time loop ------------------------------------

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


def _run(setup: BatchSetup, rec: Recorder, backend: str) -> np.ndarray:
    """Every step of the batch through :func:`insalign.filter.loop.advance`, CHUNK_STEPS at a time:
    draw the chunk's IMU samples and measurements, advance the lanes, record. Returns the final
    P (B, N, N)."""
    plan, B, lay = setup.plan, setup.n_runs, setup.layout
    st = _initial_lanes(setup)
    loop = advance(setup.variant, backend)
    raw_rec = Records.allocate(B, CHUNK_STEPS // plan.record_every + 1, lay.n, setup.aiding.m, lay.n_calibration)
    k = 0
    while k < plan.n_steps:
        n = min(CHUNK_STEPS, plan.n_steps - k)
        sens, var = _draw_chunk(setup, k, n)
        loop(setup.ins.mech, setup.model, sens, st, raw_rec, B, k, n)
        _record_chunk(setup, rec, raw_rec, k, n, var, sens.meas)
        k += n
    return from_lanes(st.PX, B)[:, :lay.n].copy()


def _initial_lanes(setup: BatchSetup) -> Lanes:
    """The loop's own state in lanes, advanced in place: the INS at t = 0, [P(0) ; x̂(0)ᵀ], a zero
    calibration and the Q_d lanes (copied: the set-up stays as built)."""
    ins, W, B = setup.ins, setup.width, setup.n_runs
    return Lanes(to_lanes(setup.imu.mean_rate, W), to_lanes(ins.q_ned_from_body, W),
                 to_lanes(ins.C_ned_from_body, W), to_lanes(setup.C_first, W), to_lanes(ins.v_ned, W),
                 to_lanes(setup.PX0, W), np.zeros((-(-B // W), setup.layout.n_calibration, W)),
                 setup.qd.copy(), setup.Q_off.copy())


def _draw_chunk(setup: BatchSetup, k: int, n: int) -> tuple[Sensors, np.ndarray | None]:
    """Steps k + 1 … k + n's IMU samples and measurements (:class:`insalign.filter.loop.Sensors`),
    and the IMU's time-varying error part ``var`` of the chunk (None: constant errors)."""
    plan, imu, aiding, B = setup.plan, setup.imu, setup.aiding, setup.n_runs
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
    if aiding.needs_attitude and plan.moving and setup.has_truth:     # the field turns in the body
        C_true = true_attitude_body_from_ned(plan, imu, np.arange(k + 1, k + n + 1))
    samples = aiding.samples(setup.streams, n, rates, setup.C_first, C_true, k0=k)
    sens = Sensors(raw, np.empty((B, 0, 6)) if sensed_var is None else sensed_var, imu.sigma, float(imu.T),
                   aiding.part_rows, samples, aiding.constants)
    return sens, var


def _record_chunk(setup: BatchSetup, rec: Recorder, raw_rec: Records, k: int, n: int, var, samples) -> None:
    """Hand the chunk's recorded steps to the recorder, with the true sensor errors at each
    recorded step's last sample."""
    plan, imu, re = setup.plan, setup.imu, setup.plan.record_every
    steps = np.arange(k + 1, k + n + 1)
    ks = steps[steps % re == 0]
    r = len(ks)
    if not r:
        return
    reset = (ks % plan.reset_every == 0) if plan.kind == "ekf" else np.zeros(r, bool)
    rows = plan.n_sub * (ks - k) - 1
    sensor = imu.step_sensor_errors(var, rows)
    instability = imu.step_instability(rows) if rec.instability and sensor is not None else None
    head = raw_rec.head(r)
    missing = np.isnan(samples[:, ks - k - 1])          # no measurement there: no innovation
    if missing.any():
        head.nu[missing] = np.nan
        head.S[missing] = np.nan
    rec.write(ks // re, head, reset, sensor, instability)
