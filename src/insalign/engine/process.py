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
:class:`~insalign.io.logs.DataError`; :func:`insalign.engine.moved.moved_spans` finds where the
innovations say the vehicle moved (a warning).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from insalign.core import units
from insalign.core.rotations import euler_from_C_ned_from_body
from insalign.engine.batch import engine_id, run_batch
from insalign.engine.health import NoUsableRuns, check_batch
from insalign.engine.moved import moved_message, moved_spans
from insalign.io.log_checks import check_log, check_scenario
from insalign.io.log_source import RecordedImu
from insalign.io.logs import MODE, ImuLog
from insalign.io.store import ResultsWriter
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
    n_steps = (log.n - plan0.n_triad) // plan0.n_sub
    C0 = triad_from_increments(log.dtheta_rad[None, :plan0.n_triad], log.dv_mps[None, :plan0.n_triad],
                               plan0.imu_dt_s, plan0.gravity_ned, plan0.earth_rate_ned_rps)[0]
    roll, pitch, yaw = euler_from_C_ned_from_body(C0) / units.DEG
    over = {"monte_carlo.runs": 1, "duration_s": n_steps * plan0.step_dt_s, "attitude.roll_deg": float(roll),
            "attitude.pitch_deg": float(pitch), "attitude.yaw_deg": float(yaw)}
    return make_plan(scenario_from_dict(base, over, source="align process"))


def process(log: ImuLog, scenario, target: str | Path, engine: str | None = None,
            plan: Plan | None = None) -> ProcessResult:
    """Align and calibrate from a log (:func:`recorded_plan`, unless its ``plan`` is given: the
    checks already passed), write ``target`` (``mode = "recorded"``)."""
    plan = recorded_plan(log, scenario) if plan is None else plan
    imu = RecordedImu(log, plan.imu_dt_s)
    res = run_batch(plan, np.array([0]), engine=engine, imu=imu)
    failures = check_batch(res, plan.record_steps, plan.step_dt_s, plan.layout.names)
    if failures:
        raise NoUsableRuns(target, 1, failures[0].where())
    t0 = float(log.time_s[plan.n_triad - 1])             # the log's time stamp of the plan's t = 0
    warnings = [moved_message(log.path, a + t0, b + t0, c, d) for a, b, c, d in
                moved_spans(plan.time_s, res.innovation[0], res.innovation_sigma[0])]
    header = {"input_path": str(log.path), "input_format": log.kind, "input_columns": log.columns,
              "input_sha256": log.sha256(), "input_samples": log.n,
              "samples_used": plan.n_triad + plan.n_sub * plan.n_steps,
              "has_truth": log.truth is not None, "warnings": "\n".join(warnings), "log_time_offset_s": t0,
              "nominal_attitude": "TRIAD's estimate of the first window (attitude in config_yaml)"}
    if log.truth is not None:
        header.update({f"true_{k}_deg": float(v / units.DEG) for k, v in zip(("roll", "pitch", "yaw"),
                                                                            log.truth.euler_rad, strict=True)})
    with ResultsWriter(target, plan, engine=engine_id(engine), mode=MODE, truth=log.truth is not None,
                       header=header) as w:
        try:
            w.write_batch(res)
            path = w.commit()
        except BaseException:                # one run, no --resume: a partial file is of no use
            w.discard()
            raise
    return ProcessResult(path, plan, log, warnings)
