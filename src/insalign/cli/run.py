"""``align run SCENARIO``: the Monte Carlo → a results file (thin: the library does the work)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
    Stopped,
    check_writable,
    refuse_poses,
    regular_file,
    scenario_inputs,
    scenario_option,
)
from insalign.core.files import check_distinct, check_target, partial_path
from insalign.core.text import plural


def run(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="results file (default: output.path)")] = None,
    n_jobs: Annotated[int | None, typer.Option(help="worker processes (-1 = all cores)")] = None,
    batch_size: Annotated[int | None, typer.Option(help="runs per lock-step batch")] = None,
    runs: Annotated[int | None, typer.Option(help="override monte_carlo.runs")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a key: --set filter.kind=ekf")] = [],  # noqa: B006
    force: Annotated[bool, typer.Option("--force", help="overwrite an existing results file")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="print nothing but errors (no progress, summary or "
                                                                 "results line)")] = False,
    explain_p0: Annotated[bool, typer.Option("--explain-p0", help="print P(0)'s σ and correlations; no run")] = False,
    resume: Annotated[bool, typer.Option("--resume", help="continue the partial file of an interrupted run")] = False,
    backend: Annotated[str | None, typer.Option(help="loky (local processes) or dask")] = None,
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address, tcp://HOST:8786")] = None,
    yes: Annotated[bool, typer.Option("--yes", help="run even if the file may not fit on the disk")] = False,
    calibration: Annotated[Path | None, typer.Option("--calibration", help="calibration file of align calibrate: "
                                                     "the simulated IMU keeps the errors it leaves")] = None,
):
    """Run the Monte Carlo alignment experiment of a scenario and write an HDF5 results file."""
    from insalign.scenario.config import run_options

    # the options obey the rules of their monte_carlo keys, checked before any file is opened
    opts = run_options(None, {"n_jobs": f"--n-jobs {n_jobs}", "batch_size": f"--batch-size {batch_size}",
                              "backend": f"--backend {backend}", "scheduler": f"--scheduler {scheduler}"},
                       n_jobs=n_jobs, batch_size=batch_size, backend=backend, scheduler=scheduler)
    scenario = scenario_option(config, list(set_), **{"monte_carlo.runs": ("--runs", runs)})
    refuse_poses(scenario, "run")
    if calibration is not None:               # docs/calibrate.md: what a calibration file means in a simulation
        from insalign.analysis.static_poses import read_calibration
        from insalign.scenario.calibrated import calibrated_scenario

        regular_file(calibration, "a calibration file (YAML)")
        scenario = calibrated_scenario(scenario, read_calibration(calibration), str(calibration))
    if explain_p0:
        from insalign.report.summary_text import print_covariance
        from insalign.scenario.plan import make_plan

        print_covariance(make_plan(scenario).P0, title=f"P(0) of {scenario.name} ({scenario.filter.p0.from_})")
        return
    from insalign.io.store import held_by

    target = out or Path(scenario.output.path)
    cal_input = [("the calibration file", calibration)] if calibration is not None else []
    check_distinct(scenario_inputs(config) + cal_input, [("the results file", target)])
    check_writable(target)
    # busy first: a running run's partial file is not "left by an interrupted run", and --force
    # would not help
    check_target(target, force, "results go to a regular file (--force replaces only those)",
                 directory="expected a file name for the results", replaced_on_success=True, busy=held_by)
    partial = partial_path(target)
    if partial.exists() and not resume and not force:
        raise BadInput(f"{partial}: left by an interrupted run; --resume continues it, --force discards it")
    cpus = os.cpu_count() or 1
    wanted = opts.n_jobs if n_jobs is not None else scenario.monte_carlo.n_jobs
    if wanted > cpus and (backend or scenario.monte_carlo.backend) == "loky":
        typer.echo(f"note: n_jobs {wanted}: this machine has {plural(cpus, 'CPU')}; using "
                   f"{plural(cpus, 'worker process', 'worker processes')}", err=True)
    from insalign.core.notice import announce_compiles
    from insalign.engine.montecarlo import Interrupted, run_monte_carlo  # numba: only once the input is known good

    announce_compiles(not quiet)
    # the command that continues this run: every option that shapes the scenario or the batches again
    again = _resume_command(config, out, runs=runs, set_=set_, n_jobs=n_jobs, batch_size=batch_size,
                            backend=backend, scheduler=scheduler, quiet=quiet, yes=yes, force=force)
    try:
        rep = run_monte_carlo(scenario, target, n_jobs=n_jobs, batch_size=batch_size, progress=not quiet,
                              resume=resume, backend=backend, scheduler=scheduler, check_space=not yes)
    except Interrupted as e:
        if e.done == 0:       # the writer removed the empty partial file: nothing to resume
            raise Stopped(f"interrupted before the first batch finished; nothing kept, {target} unchanged") from None
        raise Stopped(f"{e}; resume with: {again}") from None
    except KeyboardInterrupt:                 # outside the batch loop (compiling, committing)
        if not partial.exists():
            raise
        raise Stopped(f"interrupted: the finished runs are kept in {partial}; resume with: {again}") from None
    if quiet:
        return
    from insalign.report.summary_text import print_final_summary

    print_final_summary(rep.path)
    runs_line = f"{plural(rep.computed, 'run')} × {rep.n_steps} steps"
    if rep.computed != rep.runs:           # after --resume: this call's share, then the file's
        runs_line += f" computed now, {plural(rep.runs, 'run')} in the file"
    typer.echo(f"results: {rep.path}  ({runs_line}, "
               f"{rep.wall_s:.1f} s, {rep.steps_per_s:,.0f} realisation-steps/s, "
               f"{'1 process' if rep.n_jobs == 1 else f'{rep.n_jobs} worker processes'}, batch {rep.batch_size}, "
               f"engine {rep.engine})")
    typer.echo(_size_line(rep.path, scenario))


def _resume_command(config: Path, out: Path | None, *, runs, set_, n_jobs, batch_size, backend, scheduler,
                    quiet: bool, yes: bool, force: bool) -> str:
    """``align run … --resume`` with the options of this call, quoted for a POSIX shell: run as
    printed it continues the partial file (the stored scenario includes ``--runs`` and ``--set``)."""
    import shlex

    argv = ["align", "run", str(config)]
    if out is not None:
        argv += ["--out", str(out)]
    for label, value in (("--runs", runs), ("--n-jobs", n_jobs), ("--batch-size", batch_size),
                         ("--backend", backend), ("--scheduler", scheduler)):
        if value is not None:
            argv += [label, str(value)]
    for text in set_:
        argv += ["--set", text]
    # --force again when it was given: the target it was to replace is still there
    argv += ["--resume"] + (["--force"] if force else []) + (["-q"] if quiet else []) + (["--yes"] if yes else [])
    return shlex.join(argv)


def _size_line(path: Path, scenario) -> str:
    """What makes the file as large as it is (the stored records) and how to make it smaller."""
    from insalign.core.text import human_bytes

    size = path.stat().st_size
    rec = scenario.output.record_every
    rate = scenario.ins.output_rate_hz / rec
    n_rec = int(round(scenario.duration_s * scenario.ins.output_rate_hz)) // rec + 1
    line = (f"file: {human_bytes(size)} — {n_rec} records per run ({rate:g} Hz: every {'' if rec == 1 else f'{rec}th '}"
            f"{scenario.ins.output_rate_hz:g} Hz step, output.record_every {rec})")
    if n_rec > 200:
        line += (f"; --set output.record_every={rec * 5} stores {rate / 5:g} Hz, a file about 5× smaller "
                 "(coarser histories)")
    return line


def register(app: typer.Typer) -> None:
    app.command()(run)
