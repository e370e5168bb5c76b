"""``align process``: a recorded static IMU log through the Monte Carlo engine's own code path.

The log (:func:`insalign.io.logs.read_log`: the HDF5 layout of ``align imu``,
``docs/imu-model.md`` §5, or a CSV with the header of ``docs/process.md``) becomes an IMU
*source*, :class:`~insalign.io.log_source.RecordedImu`: the engine's IMU kernel computes each
increment as ``(raw·σ + mean + var)·T``, and a recording is exactly ``σ = 0``, ``mean = 0``,
``var`` = the recorded rates ``α/T, Δβ/T``. TRIAD on the first window, the INS and the filter
are then those of :func:`insalign.engine.batch.run_batch` (compiled, or
``INSALIGN_ENGINE=reference``), one run.

The filter never sees a truth: the plan's nominal attitude (where ``qd: from_imu`` evaluates Q_d)
is TRIAD's estimate from the first window, for an HDF5 file with a truth as for a CSV. A truth in
the file (an ``align imu`` export) is used only to record the errors as well.

The data checks (:func:`insalign.io.log_checks.check_log`) raise
:class:`~insalign.io.logs.DataError`; :func:`insalign.core.moved.moved_spans` finds where the
innovations say the vehicle moved (a warning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from insalign.core import units
from insalign.core.moved import correlation_factor, innovation_scale, moved_message, moved_spans
from insalign.core.rotations import C_from_quat, euler_from_C_ned_from_body
from insalign.core.states import PSI
from insalign.engine.batch import engine_id, run_batch
from insalign.engine.health import NoUsableRuns, check_batch
from insalign.io.log_checks import check_log, check_scenario, triad_window_motion
from insalign.io.log_source import RecordedImu
from insalign.io.logs import MODE, ImuLog
from insalign.io.store import ResultsWriter
from insalign.physics.inertial_frame import inertial_frame_alignment
from insalign.physics.triad import triad_from_increments
from insalign.scenario.config import scenario_from_dict
from insalign.scenario.plan import Plan, make_plan


@dataclass
class ProcessResult:
    path: Path
    plan: Plan
    log: ImuLog
    warnings: list[str]


def recorded_plan(log: ImuLog, scenario) -> Plan:
    """The plan of a log: the scenario with one run over the whole log (the samples after the
    TRIAD window, whole 4-sample steps; fewer than 4 left over are not used) and TRIAD's
    attitude of the first window as the nominal attitude. Runs the data checks."""
    base = yaml.safe_load(scenario.to_yaml())
    plan0 = make_plan(scenario_from_dict(base, {"monte_carlo.runs": 1}, source="align process"))
    check_scenario(plan0)
    check_log(log, plan0)
    n_steps = (log.n - plan0.n_coarse) // plan0.n_sub
    coarse = (inertial_frame_alignment if scenario.ins.alignment == "inertial_frame" else triad_from_increments)
    C0 = coarse(log.dtheta_rad[None, :plan0.n_coarse], log.dv_mps[None, :plan0.n_coarse],
                plan0.imu_dt_s, plan0.gravity_ned, plan0.earth_rate_ned_rps)[0]
    roll, pitch, yaw = euler_from_C_ned_from_body(C0) / units.DEG
    over = {"monte_carlo.runs": 1, "duration_s": n_steps * plan0.step_dt_s, "attitude.roll_deg": float(roll),
            "attitude.pitch_deg": float(pitch), "attitude.yaw_deg": float(yaw)}
    return make_plan(scenario_from_dict(base, over, source="align process"))


#: Passes of the R adaptation (each one run of the filter over the log).
ADAPT_PASSES = 4
#: A rocking vehicle's velocity decorrelates within seconds (≥ 0.05 Hz); innovations correlated
#: for longer are a drift the model does not explain (an attitude far off, the vehicle moved), s.
MAX_CORRELATION_S = 3.0
#: Beyond this estimated misalignment the LKF's small-angle error model no longer holds, rad.
SMALL_ANGLE_RAD = 2.0 * units.DEG
#: A vehicle at rest (parked, moored) moves by less than this; an R from the record beyond it
#: (and beyond what the recorded rates and the lever arm give) is itself a verdict, m/s.
MAX_REST_VELOCITY_MPS = 1.0


def _adapted(plan: Plan, sigma_mps: float) -> Plan:
    """The plan with R from the record, linearised at the fixed coarse attitude (see :func:`process`)."""
    base = yaml.safe_load(plan.scenario.to_yaml())
    over = {"filter.velocity_sigma_mps": float(sigma_mps), "filter.jacobian": "first_estimate"}
    return make_plan(scenario_from_dict(base, over, source="align process"))


def log_dt(log: ImuLog) -> float:
    """The log's median sample interval, s."""
    return float(np.median(np.diff(log.time_s))) if log.n > 1 else 0.0


def _rest_velocity_bound(log: ImuLog, plan: Plan) -> float:
    """The largest velocity σ a vehicle at rest can explain, m/s: :data:`MAX_REST_VELOCITY_MPS`,
    or the recorded RMS rate about the mean times three lever arms when that is larger."""
    rate = log.dtheta_rad / plan.imu_dt_s
    rms = float(np.sqrt(np.mean(np.sum((rate - rate.mean(axis=0)) ** 2, axis=1))))
    arm = float(np.linalg.norm(plan.scenario.motion.lever_arm_m))
    return max(MAX_REST_VELOCITY_MPS, 3.0 * rms * arm)


def _filter_log(log: ImuLog, scenario, engine: str | None, moved: str | None = None):
    """One alignment of the log with ``scenario``'s coarse alignment, R adapted to the record
    when its innovations do not fit (:func:`process`). Returns the plan used, the batch, the
    trust (``consistent`` | ``R from the record`` | ``inconsistent``), the notes, the correlation
    factor. ``moved``: what the data checks saw move in TRIAD's window (the result is then
    ``inconsistent`` whatever the innovations say)."""
    plan = recorded_plan(log, scenario)
    res, trust, notes, corr = None, "consistent", [], 1.0
    sigma0 = plan.velocity_sigma_mps
    for k in range(ADAPT_PASSES + 1):
        res = run_batch(plan, np.array([0]), engine=engine, imu=RecordedImu(log, plan.imu_dt_s, plan.n_coarse))
        scale, hi = innovation_scale(plan.time_s, res.innovation[0], res.innovation_sigma[0])
        if scale <= hi:
            break
        if k == ADAPT_PASSES:
            trust = "inconsistent"
            notes.append(f"{log.path}: the innovations still do not fit after {ADAPT_PASSES} passes of R estimation "
                         f"(median window (ν/σ)² = {scale:.3g}, 99 % bound {hi:.3g}): the σ printed are optimistic; "
                         "the data leave the model (the vehicle moved, or noise above the spec)")
            break
        if k == ADAPT_PASSES - 1:        # last adaptation: carry the correlation too
            corr = correlation_factor(res.innovation[0], res.innovation_sigma[0])
            scale *= corr
        plan = _adapted(plan, plan.velocity_sigma_mps * math.sqrt(scale))
        trust = "R from the record"
    longest = 1.0 + 2.0 * MAX_CORRELATION_S / plan.step_dt_s
    if corr > longest:
        trust = "inconsistent"
        notes.append(f"{log.path}: the innovations stay correlated far longer than a rocking base's ({corr:.3g} × "
                     f"their white level, more than {longest:.3g} = {MAX_CORRELATION_S:g} s of correlation): a drift "
                     "the model does not explain — the coarse attitude is far off (use ins.alignment: "
                     "inertial_frame on a rocking base) or the vehicle moved; the σ printed are optimistic")
    if trust != "consistent":
        notes.insert(0, f"{log.path}: the innovations did not fit filter.velocity_sigma_mps = {sigma0:.3g} m/s (the "
                        f"vehicle rocks, or noise above the spec): R was estimated from the record, σ_v = "
                        f"{plan.velocity_sigma_mps:.3g} m/s, and the filter run again at the fixed coarse attitude "
                        "(filter.jacobian: first_estimate); the attitude σ are from it")
    bound = _rest_velocity_bound(log, plan)
    if plan.velocity_sigma_mps > bound:
        trust = "inconsistent"
        notes.append(f"{log.path}: R from the record has σ_v = {plan.velocity_sigma_mps:.3g} m/s, more than a "
                     f"vehicle at rest can move ({bound:.3g} m/s from the recorded rates and the lever arm): the "
                     "filter's model does not hold (the coarse attitude is far off, or the vehicle moved); "
                     "the σ printed are not the errors")
    if moved is not None and scenario.ins.alignment == "triad":
        trust = "inconsistent"
        notes.append(f"{log.path}: {moved}; TRIAD's result is not trusted (ins.alignment: inertial_frame tracks "
                     "the motion)")
    psi = res.arrays["estimate_post"][0, -1, PSI]
    if plan.kind == "lkf" and float(np.max(np.abs(psi))) > SMALL_ANGLE_RAD:
        notes.append(f"{log.path}: the LKF's estimated misalignment reaches {np.max(np.abs(psi)) / units.DEG:.3g}° "
                     f"(> {SMALL_ANGLE_RAD / units.DEG:g}°), outside its small-angle model: use ins.alignment: "
                     "inertial_frame (a rocking base) or filter.kind: ekf")
        trust = "inconsistent"
    return plan, res, trust, notes, corr


def _inertial_frame_instead(scenario, log: ImuLog):
    """The scenario with the inertial-frame alignment in place of TRIAD (P(0) from its model when
    it was TRIAD's), or None when the log is too short for its window."""
    data = yaml.safe_load(scenario.to_yaml())
    over = {"ins.alignment": "inertial_frame"}
    if scenario.filter.p0.from_ == "triad":
        over["filter.p0.from"] = "coarse"
    s = scenario_from_dict(data, over, source="align process")
    need = int(round(s.ins.coarse_window_s * s.imu.rate_hz)) + 4 * int(round(s.imu.rate_hz / s.ins.output_rate_hz))
    return s if log.n >= need else None


def final_true_attitude(log: ImuLog, plan: Plan) -> np.ndarray:
    """True roll, pitch, yaw (3,) rad at the last record of ``plan`` (what the final estimate is
    compared with): the truth's attitude on a still base, the stored history's on a moving one
    (:meth:`RecordedImu.true_motion`, the engine's own truth)."""
    moving = RecordedImu(log, plan.imu_dt_s, plan.n_coarse).true_motion(plan.time_s[-1:])
    if moving is None:
        return np.asarray(log.truth.euler_rad, float)
    return euler_from_C_ned_from_body(C_from_quat(moving[0][0, 0]))


def process(log: ImuLog, scenario, target: str | Path, engine: str | None = None) -> ProcessResult:
    """Align and calibrate from a log (:func:`recorded_plan`), write ``target`` (``mode = "recorded"``).

    Honest σ: when the innovations do not fit the filter's R over the whole record (the median over
    10 s windows of the mean ``(ν/σ)²`` above one window's 99 % band: a rocking vehicle, noise above
    the spec — a brief push is a "moved" warning instead), R is estimated from the record — scaled
    by that median until they fit (at most :data:`ADAPT_PASSES` passes), then by the innovations'
    correlation factor ``1 + 2 Σρ_k`` (a rocking velocity is not white at the step rate) — and the
    filter run again; the file and the summary say so (``attitude_trust``). Those passes linearise
    at the fixed coarse attitude (``filter.jacobian: first_estimate``): on a rocking base with an
    unknown lever arm the IMU's velocity about the centre (∝ the rocking rate θ̇) has the shape of
    the rocking's modulation of an accelerometer bias in NED (∝ ∫θ), and a Φ that follows the
    rocking turns it into a bias and tilt error of several σ (0.03° of pitch on a simulated parked
    vehicle); at the fixed attitude that modulation (θ ∇ ≈ 1e-6 m/s²) is left out instead.

    When TRIAD's result is inconsistent (the rocking was in its window) and the log is long enough,
    the log is aligned again with the inertial-frame method; its result is kept, with a warning
    saying so, unless it is inconsistent too."""
    moved = triad_window_motion(log, recorded_plan(log, scenario)) if scenario.ins.alignment == "triad" else None
    chosen = []
    if moved is not None and scenario.ins.alignment_auto:   # ins.alignment: auto: the record decides
        other = _inertial_frame_instead(scenario, log)
        if other is not None:
            chosen = [f"{log.path}: ins.alignment: auto: {moved}; aligned with the inertial-frame method over the "
                      f"first {other.ins.coarse_window_s:g} s (ins.coarse_window_s)"]
            scenario, moved = other, None
        else:
            chosen = [f"{log.path}: ins.alignment: auto: the log ({log.n * log_dt(log):g} s) is shorter than the "
                      f"inertial-frame window ({scenario.ins.coarse_window_s:g} s, ins.coarse_window_s) and one "
                      "filter step: TRIAD's result is kept and marked inconsistent"]
    plan, res, trust, notes, corr = _filter_log(log, scenario, engine, moved)
    notes = chosen + notes
    if trust == "inconsistent" and scenario.ins.alignment == "triad":
        other = _inertial_frame_instead(scenario, log)
        if other is not None:
            plan2, res2, trust2, notes2, corr2 = _filter_log(log, other, engine)
            if trust2 != "inconsistent":
                notes = [f"{log.path}: TRIAD's result did not fit the data (the base rocks in its window): aligned "
                         f"again with ins.alignment: inertial_frame over the first {other.ins.coarse_window_s:g} s "
                         "(ins.coarse_window_s), whose result follows; set it in the scenario to skip the TRIAD "
                         "pass"] + notes2
                plan, res, trust, corr, scenario = plan2, res2, trust2, corr2, other
    failures = check_batch(res, plan.record_steps, plan.step_dt_s, plan.layout.names)
    if failures:
        raise NoUsableRuns(target, 1, failures[0].where())
    t0 = float(log.time_s[plan.n_coarse - 1])             # the log's time stamp of the plan's t = 0
    warnings = notes + [moved_message(log.path, a + t0, b + t0, c, d) for a, b, c, d in
                        moved_spans(plan.time_s, res.innovation[0], res.innovation_sigma[0])]
    header = {"input_path": str(log.path), "input_format": log.kind, "input_columns": log.columns,
              "input_sha256": log.sha256(), "input_samples": log.n,
              "samples_used": plan.n_coarse + plan.n_sub * plan.n_steps,
              "has_truth": log.truth is not None, "warnings": "\n".join(warnings), "log_time_offset_s": t0,
              "nominal_attitude": f"the {scenario.ins.alignment} estimate of the first window (config_yaml: attitude)",
              "attitude_trust": trust, "velocity_sigma_used_mps": float(plan.velocity_sigma_mps),
              "innovation_correlation_factor": float(corr)}
    if log.truth is not None:
        true_rpy = final_true_attitude(log, plan)          # at the last record (a moving base's history)
        header.update({f"true_{k}_deg": float(v / units.DEG) for k, v in zip(("roll", "pitch", "yaw"), true_rpy,
                                                                            strict=True)})
        if log.truth.q_history is not None:
            header["true_attitude_time_s"] = float(plan.time_s[-1])
    with ResultsWriter(target, plan, engine=engine_id(engine), mode=MODE, truth=log.truth is not None,
                       header=header) as w:
        try:
            w.write_batch(res)
            path = w.commit()
        except BaseException:                # one run, no --resume: a partial file is of no use
            w.discard()
            raise
    return ProcessResult(path, plan, log, warnings)
