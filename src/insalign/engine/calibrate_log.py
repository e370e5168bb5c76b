"""The filter stage of ``align calibrate`` (``docs/calibrate.md``): a turntable or indexed-fixture
log, already compensated with the least-squares calibration, through the Monte Carlo engine's own
code path — :class:`~insalign.io.log_source.RecordedImu` into :func:`insalign.engine.batch.run_batch`,
one run — with the consistent EKF carrying every calibration state (biases, scale factors,
misalignments, k₂ when asked) and the zero-velocity measurement at every step.

The zero velocity holds through the rotations too: a turntable (or an indexed fixture) turns the
IMU about itself, so its velocity over the ground stays zero to the lever arm times the rate
(1 cm × 10 °/s = 1.7 mm/s, within a σ_v of 1 cm/s). It is what ``align imu`` of a
``motion.kind: positions`` scenario produces and what that scenario's Monte Carlo filter uses.

The plan is the scenario's (its site, IMU spec, priors P(0), Q_d, R) with one run over the whole
log after the coarse window, TRIAD's (or the inertial frame's) attitude of the first window as its
first position and the log as the "profile": a one-position turntable profile, so that the loop
takes the turning variant (the mid-attitude Φ) the Monte Carlo of the same sequence takes. The
filter never sees a truth: the log's truth, if any, is not read here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from insalign.core import units
from insalign.core.errors import BadInputError
from insalign.core.rotations import euler_from_C_ned_from_body
from insalign.engine.batch import BatchResult, engine_id, run_batch
from insalign.engine.health import NoUsableRuns, check_batch
from insalign.io.log_checks import RATE_TOLERANCE, check_scenario
from insalign.io.log_source import RecordedImu
from insalign.io.logs import MODE, DataError, ImuLog, to_increments
from insalign.io.store import ResultsWriter
from insalign.physics.inertial_frame import inertial_frame_alignment
from insalign.physics.triad import triad_from_increments
from insalign.scenario.config import ConfigError, scenario_from_dict
from insalign.scenario.plan import Plan, make_plan

#: (filter.p0 key, imu σ key, what) of each prior the filter stage needs, per triad term
PRIORS = (("accel_scale_factor_ppm", "accel_scale_factor_sigma_ppm", "accelerometer scale factors"),
          ("gyro_scale_factor_ppm", "gyro_scale_factor_sigma_ppm", "gyro scale factors"),
          ("accel_misalignment_arcsec", "accel_misalignment_sigma_arcsec", "accelerometer misalignments"),
          ("gyro_misalignment_arcsec", "gyro_misalignment_sigma_arcsec", "gyro misalignments"))
K2_PRIOR = ("accel_k2_ug_per_g2", "accel_k2_sigma_ug_per_g2", "accelerometer k₂")


@dataclass
class FilterStage:
    """The EKF's pass over the compensated log: its plan (one run) and batch; ``estimate`` (n_cal,)
    the accumulated calibration at the end (the layout's ``calibration_states`` order, SI) and
    ``covariance`` (n_cal, n_cal) its final P block."""

    plan: Plan
    result: BatchResult
    estimate: np.ndarray
    covariance: np.ndarray


def check_priors(scenario, k2: bool) -> None:
    """Refuse (one line) a scenario without the priors the filter stage's P(0) needs: the σ of each
    calibration term, from ``filter.p0`` or the ``imu:`` block."""
    p0, imu = scenario.filter.p0, scenario.imu
    for p0_key, imu_key, what in PRIORS + ((K2_PRIOR,) if k2 else ()):
        given = getattr(p0, p0_key, None)
        if given is not None and np.min(given) > 0:
            continue
        sigma = getattr(imu, imu_key, None)
        if sigma is not None and np.min(sigma) > 0:
            continue
        raise BadInputError(f"imu.{imu_key}: the filter stage of align calibrate takes its prior (P(0)) of the "
                            f"{what} from the scenario: set imu.{imu_key} (or filter.p0.{p0_key}) > 0")


def check_log_against(log: ImuLog, scenario) -> float:
    """Refuse (one line) a log recorded at another rate or site (an HDF5 log's ``/site``) than the
    scenario's; returns the sample period, s."""
    for key, tol in (("latitude_deg", 1e-6), ("longitude_deg", 1e-6), ("height_m", 1e-3)):
        mine, theirs = getattr(scenario.site, key), (log.site or {}).get(key)
        if theirs is not None and abs(mine - theirs) > tol:   # the Earth rate and g of another site
            raise DataError(f"{log.path}: site.{key}: the log was recorded at {theirs:g}, the scenario says "
                            f"{mine:g}: set site.{key}: {theirs:g} in the scenario")
    where = str(log.path)
    dt = float(np.median(np.diff(log.time_s)))
    want = scenario.imu.rate_hz
    if abs(1.0 / dt / want - 1.0) > RATE_TOLERANCE:
        raise DataError(f"{where}: sampled at {1 / dt:.6g} Hz, the scenario's imu.rate_hz is {want:g} Hz: set "
                        f"imu.rate_hz: {1 / dt:.6g} and ins.output_rate_hz: {0.25 / dt:.6g} in the scenario")
    return 1.0 / want


def calibration_plan(log: ImuLog, scenario, *, k2: bool, first_pose: tuple[int, int]) -> Plan:
    """The plan of the filter stage (module docstring). ``log`` holds increments (SI, body axes);
    ``first_pose``: the first static pose's first and last + 1 sample, which must hold the coarse
    window from the log's start."""
    check_priors(scenario, k2)
    T = check_log_against(log, scenario)
    base, static = _stage_overrides(scenario, k2)
    plan0 = make_plan(scenario_from_dict(base, static, source="align calibrate"))
    check_scenario(plan0)
    a, b = first_pose
    if a > 0.01 * plan0.n_coarse or b < plan0.n_coarse:
        key = "coarse_window_s" if scenario.ins.alignment == "inertial_frame" else "triad_window_s"
        raise DataError(f"{log.path}: the first static pose spans {a * T:g}–{b * T:g} s; the coarse alignment's "
                        f"window (ins.{key}) needs the log's first {plan0.n_coarse * T:g} s at rest: record the "
                        "first position longer from the start, or shorten the window")
    n_steps = (log.n - plan0.n_coarse) // plan0.n_sub
    if n_steps < 1:
        raise DataError(f"{log.path}: {log.n * T:g} s of data: the coarse window and one filter step need more")
    coarse = (inertial_frame_alignment if scenario.ins.alignment == "inertial_frame" else triad_from_increments)
    C0 = coarse(log.dtheta_rad[None, :plan0.n_coarse], log.dv_mps[None, :plan0.n_coarse],
                plan0.imu_dt_s, plan0.gravity_ned, plan0.earth_rate_ned_rps)[0]
    roll, pitch, yaw = (float(a) for a in euler_from_C_ned_from_body(C0) / units.DEG)
    return stage_plan(scenario, k2=k2, attitude_deg=(roll, pitch, yaw), duration_s=n_steps * plan0.step_dt_s)


def _stage_overrides(scenario, k2: bool) -> tuple[dict, dict]:
    """(the scenario as a dict, the filter stage's overrides of it before the log is seen)."""
    base = yaml.safe_load(scenario.to_yaml())
    base.pop("base", None)
    static = {"monte_carlo.runs": 1, "motion": {"kind": "static", "lever_arm_m": list(scenario.motion.lever_arm_m)},
              "attitude": {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0}, "duration_s": 1.0,
              "filter.kind": "ekf", "filter.estimate_scale_factors": True, "filter.estimate_misalignment": True,
              "filter.estimate_k2": bool(k2)}
    if scenario.filter.jacobian == "first_estimate":
        static["filter.jacobian"] = "current"
    if not k2:                  # the imu block's k₂ simulates a truth; the log brings its own, the filter has none
        static.update({"imu.accel_k2_ug_per_g2": [0.0, 0.0, 0.0], "imu.accel_k2_sigma_ug_per_g2": None})
    return base, static


def stage_plan(scenario, *, k2: bool, attitude_deg: tuple[float, float, float], duration_s: float) -> Plan:
    """The filter stage's plan: the scenario with the stage's overrides (one run of the consistent EKF
    with every calibration state) and the log as a one-position turntable profile.

    Parameters
    ----------
    scenario : Scenario
        The user's scenario (its site, IMU spec and priors).
    k2 : bool
        Estimate the accelerometers' k₂ as well.
    attitude_deg : (float, float, float)
        Roll, pitch, yaw of the first pose (the coarse alignment's), deg.
    duration_s : float
        The navigation time after the coarse window, s (whole filter steps).
    """
    base, static = _stage_overrides(scenario, k2)
    first = dict(zip(("roll_deg", "pitch_deg", "yaw_deg"), (float(a) for a in attitude_deg), strict=True))
    over = {**static, "attitude": first, "duration_s": duration_s,
            "motion": {"kind": "positions", "slew_rate_dps": scenario.motion.slew_rate_dps,
                       "lever_arm_m": list(scenario.motion.lever_arm_m),
                       "positions": [{**first, "dwell_s": duration_s}]}}
    try:
        return make_plan(scenario_from_dict(base, over, source="align calibrate"))
    except ConfigError as err:
        raise ConfigError(f"align calibrate's filter stage: {err}") from None


def filter_stage(log: ImuLog, scenario, *, k2: bool, first_pose: tuple[int, int],
                 engine: str | None = None) -> FilterStage:
    """Run the EKF over ``log`` (compensated already; rates or increments): :func:`calibration_plan`,
    :class:`RecordedImu` without its truth, :func:`run_batch`. Refuses a run whose filter failed
    (:class:`~insalign.engine.health.NoUsableRuns`)."""
    T = 1.0 / scenario.imu.rate_hz
    to_increments(log, T)
    plan = calibration_plan(log, scenario, k2=k2, first_pose=first_pose)
    truth, log.truth = log.truth, None          # the filter sees no truth; the file records estimates
    try:
        imu = RecordedImu(log, plan.imu_dt_s, plan.n_coarse)
    finally:
        log.truth = truth
    res = run_batch(plan, np.array([0]), engine=engine, imu=imu)
    failures = check_batch(res, plan.record_steps, plan.step_dt_s, plan.layout.names)
    if failures:
        raise NoUsableRuns(Path(str(log.path)), 1, failures[0].where())
    cal = list(plan.layout.calibration_states)
    x = res.arrays["estimate_post"][0, -1, cal].copy()
    P = res.arrays["P_post_final"][0][np.ix_(cal, cal)].copy()
    return FilterStage(plan, res, x, P)


def write_stage(stage: FilterStage, log: ImuLog, target, header: dict, engine: str | None = None) -> Path:
    """The results file of the filter stage (``mode = "recorded"``, the schema of ``align process``;
    ``header``: the attributes the command adds, e.g. the least-squares part)."""
    plan = stage.plan
    t0 = float(log.time_s[plan.n_coarse - 1])
    head = {"input_path": str(log.path), "input_format": log.kind, "input_columns": log.columns,
            "input_sha256": log.sha256(), "input_samples": log.n,
            "samples_used": plan.n_coarse + plan.n_sub * plan.n_steps, "has_truth": False, "warnings": "",
            "log_time_offset_s": t0,
            "nominal_attitude": f"the {plan.scenario.ins.alignment} estimate of the first window (config_yaml: "
                                "attitude)",
            "attitude_trust": "consistent", "velocity_sigma_used_mps": float(plan.velocity_sigma_mps),
            "innovation_correlation_factor": 1.0, **header}
    with ResultsWriter(target, plan, engine=engine_id(engine), mode=MODE, truth=False, header=head) as w:
        try:
            w.write_batch(stage.result)
            return w.commit()
        except BaseException:
            w.discard()
            raise


def slew_check(rate: np.ndarray, dt: float, where: str, *, noisy: bool = True,
               max_step_rad: float = 2.0 * units.DEG, saturated_samples: int = 3) -> None:
    """Refuse a log whose rotations the strapdown cannot follow (one line): a turn of more than
    ``max_step_rad`` in one sample (the 4-sample coning correction's error grows as the cube of it),
    or a gyro channel held at its largest |value| for ``saturated_samples`` or more samples while it
    turns (clipped: the rotation is lost) — only for gyros with white noise (``noisy``: a noise-free
    simulation repeats its value through a constant-rate slew)."""
    step = np.linalg.norm(rate, axis=1) * dt
    j = int(np.argmax(step))
    if step[j] > max_step_rad:
        raise BadInputError(f"{where}: rotations too fast for the sample rate: {step[j] / dt / units.DEG:.4g} °/s at "
                            f"sample {j} turns {math.degrees(step[j]):.3g}° in one sample (at most "
                            f"{math.degrees(max_step_rad):g}°: {math.degrees(max_step_rad) / dt:g} °/s at "
                            f"{1 / dt:g} Hz); slew slower or record faster")
    for c in range(3 if noisy else 0):
        x = rate[:, c]
        peak = float(np.max(np.abs(x)))
        if peak < 1.0 * units.DEG:              # a still channel repeats no clipped value
            continue
        at = np.abs(np.abs(x) - peak) <= 1e-12 * peak
        run = best = 0
        for v in at:
            run = run + 1 if v else 0
            best = max(best, run)
        if best >= saturated_samples:
            k = int(np.flatnonzero(at)[0])
            raise BadInputError(f"{where}: gyro {'xyz'[c]} saturated: {best} consecutive samples at "
                                f"{x[k] / units.DEG:+.6g} °/s (from sample {k}), its largest |value|: the slew "
                                "exceeds the gyro's range and the rotation is lost; slew slower")
