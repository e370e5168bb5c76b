"""``align process LOG``: align a recorded static log (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    check_writable,
    regular_file,
    scenario_inputs,
    scenario_option,
)
from insalign.core.files import check_distinct, check_target


def process(
    data: Annotated[Path, typer.Argument(help="IMU log: the HDF5 of align imu, or a CSV (docs/process.md)")],
    scenario_path: Annotated[Path, typer.Option("--scenario", help="scenario YAML: site, IMU spec, filter")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="results file (default: DATA.aligned.h5)")] = None,
    gyro_unit: Annotated[str | None, typer.Option("--gyro-unit", help="unit of bare CSV gyro columns")] = None,
    accel_unit: Annotated[str | None, typer.Option("--accel-unit", help="unit of bare CSV accel columns")] = None,
    calibration: Annotated[Path | None, typer.Option("--calibration", help="calibration file of align calibrate: "
                                                                           "the log is compensated first")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a scenario key")] = [],  # noqa: B006
    force: Annotated[bool, typer.Option("--force", help="overwrite an existing results file")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no summary table")] = False,
):
    """Align and calibrate from a recorded static IMU log: TRIAD, INS and filter as in align run, one run."""
    from insalign.io.logs import read_log

    scenario = scenario_option(scenario_path, list(set_))
    regular_file(data, "an IMU log (HDF5 or CSV)")
    target = out or data.with_name(data.stem + ".aligned.h5")
    cal_input = [("the calibration file", calibration)] if calibration is not None else []
    check_distinct([("the IMU log", data), *scenario_inputs(scenario_path), *cal_input],
                   [("the results file", target)])
    check_writable(target)
    check_target(target, force, "results go to a regular file", replaced_on_success=True)
    cal = None
    if calibration is not None:                  # docs/calibrate.md: compensated before the data checks
        from insalign.analysis.static_poses import compensate_log, read_calibration

        regular_file(calibration, "a calibration file (YAML)")
        cal = read_calibration(calibration)
    log = read_log(data, gyro_unit=gyro_unit, accel_unit=accel_unit)
    if cal is not None:
        compensate_log(log, cal)
    # the store (and with it numba, ≈ 60 MB) only for a log that reads: a bad one is refused lean
    from insalign.io.store import held_by, open_results

    check_target(target, force, "results go to a regular file", replaced_on_success=True, busy=held_by)
    from insalign.analysis.innovations import recorded_summary
    from insalign.core.notice import announce_compiles, slow_notice
    from insalign.engine.process import process, recorded_plan  # the filter's kernels: only for a log that reads
    from insalign.report.recorded_text import print_recorded_summary

    recorded_plan(log, scenario)             # the data checks: a bad log fails here, before any notice
    announce_compiles(not quiet)
    with slow_notice(f"process: {log.n} samples through the coarse alignment, the INS and the filter …",
                     not quiet):
        res = process(log, scenario, target)        # every run failed: NoUsableRuns, exit 3 (main)
    for w in res.warnings:
        typer.echo(f"warning: {w}", err=True)
    if not quiet:
        with open_results(res.path) as f:
            print_recorded_summary(recorded_summary(f))
    compensated = f", compensated with {calibration}" if cal is not None else ""
    typer.echo(f"results: {res.path}  ({log.n} samples, {log.kind}{compensated}; align summary / align plot read it)")


def register(app: typer.Typer) -> None:
    app.command()(process)
