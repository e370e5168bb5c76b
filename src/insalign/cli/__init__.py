"""Command-line interface (thin: parsing, messages, exit codes). The library does the work.

Long because: one typer command per verb (run, check, plot, summary, observability, covariance,
design, report, imu, process, export, examples, version), each its options with their help text; no physics lives here.

Exit codes: 0 success; 2 bad input — a usage error, a scenario or option that breaks a rule, a
file that cannot be read or written (one line on stderr, ``error: <what>: <why>``, nothing
touched); 3 the run finished but every run failed numerically (one line naming the first
failure, nothing written); 130 interrupted. ``align --debug …`` adds the traceback; any other
exception is a bug and shows its traceback (exit 1).
"""

from __future__ import annotations

import importlib
import os
import stat
import sys
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperCommand, TyperGroup

from insalign import __version__
from insalign.core.errors import BadInputError, InsalignError
from insalign.core.files import check_distinct, check_target, file_kind, partial_path
from insalign.core.states import layout_from_names
from insalign.core.text import plural


def _no_flag_type(params) -> None:
    """A flag takes no value: an empty metavar makes typer's help show no ``<bool>`` after it
    (typer 0.29 shows the value type of every option, flags and ``--help`` included)."""
    for p in params:
        if getattr(p, "is_flag", False) and p.metavar is None:
            p.metavar = ""


class _Command(TyperCommand):
    """A command whose flags show no value type in ``--help``."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _no_flag_type(self.params)

    def get_help_option(self, ctx):
        option = super().get_help_option(ctx)
        _no_flag_type([option] if option is not None else [])
        return option


class _Group(TyperGroup):
    """``align`` itself: its ``--help`` and ``--debug`` show no value type either."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _no_flag_type(self.params)

    def get_help_option(self, ctx):
        option = super().get_help_option(ctx)
        _no_flag_type([option] if option is not None else [])
        return option


class _App(typer.Typer):
    """``typer.Typer`` whose commands are :class:`_Command` (typer's ``cls`` hook, no patching)."""

    def command(self, *args, cls=None, **kwargs):
        return super().command(*args, cls=cls or _Command, **kwargs)


app = _App(cls=_Group, add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
           help="insalign: Monte Carlo alignment and calibration of a stationary strapdown INS.")


#: What an interrupted command says when it kept nothing: every writer goes through
#: ``core.files.atomic_write`` (``align run``'s partial file says so itself).
INTERRUPTED_NOTHING_KEPT = "interrupted: nothing written; every existing file is as it was"



class Stopped(Exception):
    """A command stopped by SIGINT/SIGTERM that says itself what it kept: the one line, exit 130.
    (A bare ``KeyboardInterrupt`` in a command becomes typer's silent exit 130: the console
    script then says that nothing was written.)"""


class BadInput(BadInputError):
    """Raised inside commands for an input problem; printed as one line, exit 2."""


@app.callback()
def _options(debug: Annotated[bool, typer.Option("--debug", help="show the traceback of an error")] = False):
    """insalign: Monte Carlo alignment and calibration of a stationary strapdown INS."""


def _usage_error_types():
    """The exceptions of a command line that does not parse. The installed typer (0.29) raises
    its bundled copy of click's (``typer._click.exceptions.UsageError`` …, all subclasses of the
    public ``typer.TyperException``), not ``click.ClickException``; an older typer raises click's
    own, so both are caught."""
    types = [getattr(typer, "TyperException", None)]
    try:
        import click

        types.append(click.exceptions.ClickException)
    except ImportError:  # pragma: no cover
        pass
    return tuple(t for t in types if t is not None)


def _load(config: Path, overrides: list[str], **options):
    """The validated scenario with ``--set`` overrides and options given as ``key=(label, value)``
    (value None = not given); a bad override names its option, not the file."""
    from insalign.core.interrupts import signals_deferred

    # pydantic builds the scenario's validators on import: an interrupt raised inside that build comes
    # out as a SchemaError with a traceback; held until the import is done, it stops the command cleanly
    with signals_deferred():
        from insalign.scenario.config import load_scenario, parse_override

    values, origins = {}, {}
    for text in overrides:
        key, value = parse_override(text)
        values[key], origins[key] = value, f"--set {text}"
    for key, (label, value) in options.items():
        if value is not None:
            values[key], origins[key] = value, f"{label} {value}"
    return load_scenario(config, values, origins)


def _scenario_inputs(config: Path, label: str = "the scenario") -> list[tuple[str, Path]]:
    """The scenario file and its ``base:`` files, labelled for :func:`check_distinct`."""
    from insalign.scenario.config import scenario_files

    files = scenario_files(config)
    return [(label, files[0])] + [(f"{label}'s base file", f) for f in files[1:]]


def _regular_file(path: Path, what: str) -> None:
    """Refuse a path that exists but is not a regular file (FIFO, device, directory): h5py would
    block on a FIFO. A missing file is left to the reader ("no such file")."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return
    except OSError as err:
        raise BadInput(f"{path}: {err.strerror or err}") from None
    if stat.S_ISDIR(mode):
        raise BadInput(f"{path}: is a directory, expected {what}")
    if not stat.S_ISREG(mode):
        raise BadInput(f"{path}: is {file_kind(mode)}, expected {what} (only regular files are read)")


@app.command()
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
):
    """Run the Monte Carlo alignment experiment of a scenario and write an HDF5 results file."""
    from insalign.scenario.config import run_options

    # the options obey the rules of their monte_carlo keys, checked before any file is opened
    opts = run_options(None, {"n_jobs": f"--n-jobs {n_jobs}", "batch_size": f"--batch-size {batch_size}",
                              "backend": f"--backend {backend}", "scheduler": f"--scheduler {scheduler}"},
                       n_jobs=n_jobs, batch_size=batch_size, backend=backend, scheduler=scheduler)
    scenario = _load(config, list(set_), **{"monte_carlo.runs": ("--runs", runs)})
    if explain_p0:
        from insalign.report.summary_text import print_covariance
        from insalign.scenario.plan import make_plan

        print_covariance(make_plan(scenario).P0, title=f"P(0) of {scenario.name} ({scenario.filter.p0.from_})")
        return
    from insalign.io.store import held_by

    target = out or Path(scenario.output.path)
    check_distinct(_scenario_inputs(config), [("the results file", target)])
    _check_writable(target)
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


def _check_writable(target: Path) -> None:
    """Refuse a results path that cannot be created, before anything is computed: a name too
    long for the file system (with ``.partial`` appended), a parent that is a file, a directory
    that refuses new files (read-only, a pseudo-file system such as /proc, no permission)."""
    import tempfile

    def exists(p: Path) -> bool:
        try:
            return p.exists()
        except OSError:                     # e.g. a component longer than the file system allows
            return False

    probe = target.parent if str(target.parent) else Path(".")
    while not exists(probe) and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise BadInput(f"{target}: parent {probe} is not a directory")
    try:
        name_max = os.pathconf(probe, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    below = target.relative_to(probe).parts if target.is_relative_to(probe) else (target.name,)
    for i, part in enumerate(below):
        last = i == len(below) - 1
        n = len(os.fsencode(part + (".partial" if last else "")))
        if n > name_max:
            short = Path(*(q if len(q) <= 40 else f"{q[:20]}…{q[-8:]}" for q in target.parts))
            raise BadInput(f"{short}: a name of {n} bytes{' with .partial appended' if last else ''}; "
                           f"the file system allows {name_max}")
    try:                                    # the only reliable test (root passes os.access)
        with tempfile.TemporaryFile(dir=probe, prefix=".insalign-probe-"):
            pass
    except OSError as err:
        raise BadInput(f"{target}: cannot create files in {probe} ({err.strerror or err})") from None


@app.command()
def check(config: Annotated[Path, typer.Argument(help="scenario YAML file")],
          set_: Annotated[list[str], typer.Option("--set", help="override a key: --set filter.kind=ekf")] = [],  # noqa: B006
          json_: Annotated[bool, typer.Option("--json", help="print the resolved scenario as JSON")] = False,
          key: Annotated[str | None, typer.Option("--key", help="print one resolved value (after base: and "
                                                                "defaults), e.g. --key motion.kind")] = None):
    """Validate a scenario and print it with every default filled in.

    YAML; ``--json``; or one value with ``--key`` (what a Makefile or script asks instead of
    reading the YAML itself)."""
    import json

    scenario = _load(config, list(set_))
    if key is not None:
        from insalign.scenario.config import resolved_value

        value = resolved_value(scenario, key)
        typer.echo(value if isinstance(value, str) else json.dumps(value))
    elif json_:
        typer.echo(json.dumps(scenario.model_dump(mode="json", by_alias=True), indent=1))
    else:
        typer.echo(scenario.to_yaml(), nl=False)


@app.command()
def plot(
    results: Annotated[Path, typer.Argument(help="results file written by align run")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="output directory (default: beside the file)")] = None,
    format_: Annotated[str, typer.Option("--format", help="comma-separated: png, pdf, svg")] = "png,pdf",
    runs: Annotated[int, typer.Option("--runs", help="also draw K individual runs as faint lines")] = 0,
    yscale: Annotated[str, typer.Option("--yscale", help="linear or symlog (σ spanning decades)")] = "linear",
    dpi: Annotated[int, typer.Option("--dpi", help="resolution of raster formats")] = 150,
    force: Annotated[bool, typer.Option("--force", help="overwrite existing figures")] = False,
):
    """Figures per state group (mean error, ±3σ prior/posterior, ±3σ/√N) and an ANEES consistency figure."""
    from insalign.report.plots import PlotError, plot_results

    _regular_file(results, "a results file")
    try:
        paths, an = plot_results(results, out, format_, runs_shown=runs, yscale=yscale, dpi=dpi, force=force)
    except PlotError as e:
        raise BadInput(str(e)) from None
    if an is not None and an.partial:
        typer.echo(f"note: {an.n_runs} of {an.runs_planned} planned runs finished; plotting the finished runs",
                   err=True)
    for p in paths:
        typer.echo(str(p))


@app.command()
def summary(
    results: Annotated[Path, typer.Argument(help="results file written by align run")],
    json_: Annotated[bool, typer.Option("--json", help="machine-readable JSON (SI units)")] = False,
    write: Annotated[bool, typer.Option("--write", help="store the statistics in stats/consistency")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress notice")] = False,
):
    """Per-state consistency table: final errors, σ, 3σ containment, ANEES bands, verdict."""
    import json

    from insalign.analysis.results import analyse
    from insalign.analysis.summary import consistency_datasets, summarize
    from insalign.io.store import open_results
    from insalign.io.summary_store import write_summary
    from insalign.report.summary_text import print_summary

    _regular_file(results, "a results file")
    with open_results(results) as f:
        if f.attrs.get("mode") == "recorded":
            from insalign.analysis.innovations import recorded_summary
            from insalign.report.recorded_text import print_recorded_summary

            rs = recorded_summary(f)
            if json_:
                typer.echo(json.dumps(rs, indent=2, ensure_ascii=False))
            else:
                print_recorded_summary(rs)
            return
        if f.attrs.get("mode") == "covariance":
            from insalign.engine.covariance import print_final_sigma

            if json_:
                typer.echo(json.dumps({"mode": "covariance", "time_s": float(f["time_s"][-1]),
                                       "sigma_post_final_si": dict(zip(layout_from_names(f.attrs["state_names"]).names,
                                                                       map(float, f["stats/sigma_post_mean"][-1]),
                                                                       strict=True))},
                                      indent=2))
            else:
                print_final_sigma(f)
            return
        from insalign.core.notice import slow_notice

        with slow_notice(f"summary: reading the runs of {results} …", not quiet):
            an = analyse(f)
    s = summarize(an)
    _require_finite_anees(results, s)
    if json_:
        typer.echo(json.dumps(s, indent=2, ensure_ascii=False))
    else:
        print_summary(s)
    if write:
        write_summary(results, s, an.n_runs, consistency_datasets(an))
        typer.echo(f"wrote stats/consistency to {results}", err=True)


def _require_finite_anees(results: Path, s: dict) -> None:
    """Finished, healthy runs give finite ANEES: a non-finite one means values were altered
    after the writer checked them (runs/failed_record would have marked a failed run)."""
    groups = {"all states": s["anees"], **s["groups"]}
    for name, a in groups.items():
        if any(a.get(k) is None for k in ("final", "mean", "fraction_in_band")):
            raise BadInput(f"{results}: NaN or ∞ in runs not marked as failed (ANEES of {name} is not finite); "
                           "the file was altered or is corrupt")


@app.command()
def version():
    """Print the insalign version."""
    typer.echo(__version__)


@app.command()
def observability(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    json_: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
    set_: Annotated[list[str], typer.Option("--set", help="override a key")] = [],  # noqa: B006
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress notice")] = False,
):
    """Observability of the error model: rank, unobservable combinations, per-state degree, multi-position."""
    from insalign.core.notice import slow_notice
    from insalign.engine.observability import analyse, print_report

    scenario = _load(config, list(set_))
    with slow_notice("observability: the rank test and the filter's covariance over the horizon …", not quiet):
        rep = analyse(scenario)
    if json_:
        import json

        typer.echo(json.dumps(rep.to_dict(), indent=2, allow_nan=False, default=float))
    else:
        print_report(rep)


@app.command()
def covariance(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="file (default: output.path with .cov)")] = None,
    sweep: Annotated[str | None, typer.Option(help="one file per value: --sweep filter.p0.misalignment_deg=0.1,1,5")]
    = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a key")] = [],  # noqa: B006
    force: Annotated[bool, typer.Option("--force", help="overwrite existing files")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="print nothing but errors (no progress, table or "
                                                               "file lines)")] = False,
):
    """Riccati recursion alone (no simulation): σ histories in the results layout, mode=covariance."""
    from insalign.engine.covariance import plan_cases, print_table, run_cases

    cases = plan_cases(_load(config, list(set_)), out, sweep)
    check_distinct(_scenario_inputs(config), [("a covariance file", c.path) for c in cases])
    for c in cases:
        _check_writable(c.path)
        check_target(c.path, force, "results go to a regular file", directory="expected a file name for the results")
    from insalign.core.notice import slow_notice

    written: list[Path] = []
    try:
        with slow_notice(f"covariance: the Riccati recursion of {plural(len(cases), 'case')} …", not quiet):
            run_cases(cases, written)
    except KeyboardInterrupt:
        if not written:
            raise
        rest = [str(c.path) for c in cases if Path(c.path) not in written]
        raise Stopped(f"interrupted: written {', '.join(map(str, written))}; not written (each as it was) "
                      f"{', '.join(rest)}") from None
    if quiet:
        return
    print_table(cases)
    for c in cases:
        typer.echo(f"covariance: {c.path}" + (f"  ({c.label})" if c.label else ""))


@app.command()
def design(
    target: Annotated[list[str], typer.Option("--target", help="a σ to reach: heading_deg=0.1, tilt_arcmin=1 "
                                                              "(also heading_arcmin, tilt_deg, *_mrad)")] = [],  # noqa: B006
    imu: Annotated[list[str], typer.Option("--imu", help="IMUs, comma-separated: preset:<name> or an IMU YAML file "
                                                        "(default: the scenario's)")] = [],  # noqa: B006
    latitude_deg: Annotated[list[str], typer.Option("--latitude-deg", help="latitudes, comma-separated "
                                                                          "(default: the scenario's)")] = [],  # noqa: B006
    procedure: Annotated[list[str], typer.Option("--procedure", help="static, two-position, magnetometer "
                                                                    "(comma-separated; default static)")] = [],  # noqa: B006
    max_time_s: Annotated[float | None, typer.Option("--max-time-s", help="time budget after the TRIAD "
                                                                         "window (default: the scenario's "
                                                                         "duration_s)")] = None,
    switch_s: Annotated[list[str], typer.Option("--switch-s", help="two-position: time in the first position, s "
                                                                  "(comma-separated: one case each)")] = ["60"],  # noqa: B006
    turn_deg: Annotated[float, typer.Option("--turn-deg", help="two-position: yaw turn to the second")] = 90.0,
    scenario: Annotated[Path | None, typer.Option("--scenario", help="scenario YAML giving the defaults (site, "
                                                                    "attitude, IMU, filter)")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a key of the scenario")] = [],  # noqa: B006
    json_: Annotated[bool, typer.Option("--json", help="print every number and its inputs as JSON")] = False,
    plot_: Annotated[Path | None, typer.Option("--plot", help="figure file (.png, .pdf, .svg)")] = None,
    strict: Annotated[bool, typer.Option("--strict", help="exit 2 when no case meets a target")] = False,
    force: Annotated[bool, typer.Option("--force", help="overwrite an existing --plot file")] = False,
    n_jobs: Annotated[int, typer.Option("--n-jobs", help="threads (-1: one per CPU)")] = -1,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress")] = False,
):
    """Which IMU, how long, which procedure for a target σ: time to target per IMU × latitude × procedure."""
    from insalign.engine.design import run_design, unreachable
    from insalign.engine.design_space import make_space

    if scenario is not None:
        base = _load(scenario, list(set_))
    else:
        from insalign.scenario.config import parse_override, scenario_from_dict

        values, origins = {}, {}
        for text in set_:
            key, value = parse_override(text)
            values[key], origins[key] = value, f"--set {text}"
        base = scenario_from_dict({}, values, source="the default scenario", origins=origins)
    space = make_space(base, targets=target, imus=imu, latitudes=latitude_deg, procedures=procedure,
                       max_time_s=max_time_s, switch_s=switch_s, turn_deg=turn_deg)
    if n_jobs == 0 or n_jobs < -1:
        raise BadInput(f"--n-jobs {n_jobs}: expected -1 or a count ≥ 1")
    if plot_ is not None:
        from insalign.core.files import check_stdout_distinct

        if plot_.suffix.lower() not in (".png", ".pdf", ".svg"):
            raise BadInput(f"--plot {plot_}: expected a .png, .pdf or .svg file name")
        check_distinct(_scenario_inputs(scenario) if scenario is not None else [], [("--plot", plot_)])
        check_stdout_distinct([("--plot", plot_)])
        _check_writable(plot_)
        check_target(plot_, force, "the figure goes to a regular file", directory="expected a file name for the figure")
    with _CaseProgress(space.n_cases, enabled=not quiet) as bar:
        res = run_design(base, space, scenario_path=str(scenario) if scenario else "<defaults>", n_jobs=n_jobs,
                         progress=bar.update)
    missing = unreachable(res)
    if strict and missing:
        raise BadInput(f"--strict: {', '.join(t.text for t in missing)}: met by no case within "
                       f"{space.max_time_s:g} s ({plural(space.n_cases, 'case')})")
    if plot_ is not None:
        from insalign.report.design import design_figure

        design_figure(res, plot_)
    if json_:
        import json

        typer.echo(json.dumps(res.to_dict(), indent=2, allow_nan=False, default=float))
    else:
        from insalign.report.design import print_design

        print_design(res)
    if plot_ is not None and not json_:
        typer.echo(f"figure: {plot_}")


class _CaseProgress:
    """The search's progress, a rich bar on stderr (scenarios planned, then cases computed),
    started at the first count — after every case's scenario is validated, so that a bad input
    prints its one line alone; silent when disabled."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self._p = None

    def __enter__(self):
        return self

    def update(self, done: int, total: int, what: str = "cases") -> None:
        if not self.enabled:
            return
        if self._p is None:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._p = Progress(TextColumn("design: {task.description:8}"), BarColumn(), MofNCompleteColumn(),
                               TimeElapsedColumn(), console=Console(stderr=True), transient=False)
            self._p.__enter__()
            self._task = self._p.add_task(what, total=total)
        self._p.update(self._task, completed=done, total=total, description=what)

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.__exit__(*exc)
        return False


@app.command()
def report(
    results_dir: Annotated[Path, typer.Argument(help="directory of the assignment results (make assignment)")],
    configs: Annotated[Path | None, typer.Option("--configs", help="the sweep's scenario folder (the experiments: "
                                                    "every *.yaml but base.yaml), e.g. configs/assignment")] = None,
    dpi: Annotated[int, typer.Option("--dpi", help="resolution of the figures")] = 110,
    self_contained: Annotated[bool, typer.Option("--self-contained", help="embed the figures in report.html "
                                                                           "(base64; a larger file)")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress")] = False,
):
    """Assignment report DIR/report.md + report.html + values.json (figures in DIR/figures) from the sweep's results."""
    from insalign.report.report import ReportError, build_report

    if dpi < 20 or dpi > 1200:
        raise BadInput(f"--dpi {dpi}: expected 20…1200")
    with _ReportProgress(enabled=not quiet) as bar:
        try:
            res = build_report(results_dir, configs, dpi=dpi, self_contained=self_contained, progress=bar.step)
        except ReportError as e:
            raise BadInput(str(e)) from None
    for w in res.warnings:
        typer.echo(f"warning: {w}", err=True)
    size = res.html.stat().st_size
    typer.echo(f"report: {res.markdown} ({res.lines} lines)  {res.html} ({size / 1e6:.2f} MB"
               f"{', figures embedded' if self_contained else ''})  {res.values_path.name}  "
               f"({plural(len(res.figures), 'figure')} in {res.markdown.parent / 'figures'})")


class _ReportProgress:
    """The step ``align report`` is at, on stderr: a spinner line on a terminal, one line per
    file read otherwise (figures are counted, not listed)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._status = None
        self._t0 = 0.0

    def __enter__(self):
        import time

        self._t0 = time.perf_counter()
        if self.enabled and sys.stderr.isatty():
            from rich.console import Console

            self._status = Console(stderr=True).status("report")
            self._status.__enter__()
        return self

    def step(self, text: str) -> None:
        import time

        if not self.enabled:
            return
        line = f"report: {text}  [{time.perf_counter() - self._t0:.0f} s]"
        if self._status is not None:
            self._status.update(line)
        elif not text.startswith("figure ") or text.startswith("figure 1/"):
            typer.echo(line if not text.startswith("figure 1/") else
                       f"report: drawing {text.split('/', 1)[1].split(':')[0]} figures  "
                       f"[{time.perf_counter() - self._t0:.0f} s]", err=True)

    def __exit__(self, *exc):
        if self._status is not None:
            self._status.__exit__(*exc)
        return False


@app.command()
def imu(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    duration_s: Annotated[float, typer.Option("--duration-s", help="length of the recording from power-on, s")],
    out: Annotated[Path, typer.Option("--out", "-o", help="HDF5 file of the increments")],
    csv: Annotated[bool, typer.Option("--csv", help="also write OUT with .csv: time and increments")] = False,
    allan: Annotated[Path | None, typer.Option("--allan", help="Allan-deviation figure (png, pdf, svg)")] = None,
    run_: Annotated[int, typer.Option("--run", help="which run of the scenario's seed")] = 0,
    set_: Annotated[list[str], typer.Option("--set", help="override a key")] = [],  # noqa: B006
    force: Annotated[bool, typer.Option("--force", help="overwrite existing files")] = False,
):
    """One run's raw 100 Hz increments (docs/imu-model.md layout) and their Allan deviation."""
    from insalign.core.files import write_together
    from insalign.io import imu_export as ie
    from insalign.scenario.plan import make_plan

    scenario = _load(config, list(set_))
    n = duration_s * scenario.imu.rate_hz
    if not (duration_s > 0 and duration_s <= ie.MAX_DURATION_S):
        raise BadInput(f"--duration-s {duration_s:g}: expected 0 < T ≤ {ie.MAX_DURATION_S:g} s")
    if n < 2 or abs(n - round(n)) > 1e-6 * n:
        raise BadInput(f"--duration-s {duration_s:g}: must be a whole number (≥ 2) of samples at "
                       f"{scenario.imu.rate_hz:g} Hz")
    if run_ < 0:
        raise BadInput(f"--run {run_}: expected a run index ≥ 0")
    targets = [("--out", out)] + ([("the --csv file", out.with_suffix(".csv"))] if csv else []) \
        + ([("--allan", allan)] if allan else [])
    if allan is not None and allan.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise BadInput(f"--allan {allan}: expected a .png, .pdf or .svg file name")
    if allan is not None and round(n) < ie.ALLAN_MIN_SAMPLES:
        rate = scenario.imu.rate_hz
        raise BadInput(f"--allan {allan}: an Allan deviation needs at least {ie.ALLAN_MIN_SAMPLES} samples "
                       f"(--duration-s {ie.ALLAN_MIN_SAMPLES / rate:g} at {rate:g} Hz); "
                       f"--duration-s {duration_s:g} gives {round(n)}")
    check_distinct(_scenario_inputs(config), targets)
    for _label, t in targets:                 # every output before anything is written
        _check_writable(t)
        check_target(t, force, "expected a file name")
    rec = ie.simulate_recording(make_plan(scenario), float(round(n)) / scenario.imu.rate_hz, run=run_)
    with write_together():                    # all the outputs or none (an interrupt keeps none)
        written = ie.write_recording(out, rec, csv=csv)
        if allan is not None:
            written.append(ie.allan_figure(rec, allan))
    for p in written:
        typer.echo(f"{'allan' if p == allan else 'imu'}: {p}")


@app.command()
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

    scenario = _load(scenario_path, list(set_))
    _regular_file(data, "an IMU log (HDF5 or CSV)")
    target = out or data.with_name(data.stem + ".aligned.h5")
    cal_input = [("the calibration file", calibration)] if calibration is not None else []
    check_distinct([("the IMU log", data), *_scenario_inputs(scenario_path), *cal_input],
                   [("the results file", target)])
    _check_writable(target)
    check_target(target, force, "results go to a regular file", replaced_on_success=True)
    cal = None
    if calibration is not None:                  # docs/calibrate.md: compensated before the data checks
        from insalign.analysis.static_poses import compensate_log, read_calibration

        _regular_file(calibration, "a calibration file (YAML)")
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


def _file_state(path: Path) -> tuple | None:
    """What identifies a file's content for "was it replaced?": (inode, size, mtime), or None."""
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _completed() -> None:
    """The command's outputs are in place and its success line is next: a stop signal from now on
    changes nothing, so it is ignored (exit 0, not 130 or 143). Ignored for the rest of the command and,
    as ``main`` puts the default handlers back on its way out, again at exit, for the interpreter's
    teardown (numba, h5py, pandas) where a default SIGTERM would kill the process (143)."""
    import atexit
    import signal

    from insalign.core.interrupts import STOP_SIGNALS

    def ignore() -> None:
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    # only under main's handlers (stop_on_signals): a command run in-process (a test) keeps its caller's
    if any(signal.getsignal(sig) not in (signal.SIG_DFL, signal.SIG_IGN, signal.default_int_handler, None)
           for sig in STOP_SIGNALS):
        ignore()
        atexit.register(ignore)


@app.command()
def export(
    results: Annotated[Path, typer.Argument(help="results file (align run, covariance or process)")],
    to: Annotated[str, typer.Option("--to", help="parquet, csv or netcdf")],
    what: Annotated[str | None, typer.Option("--what", help="table: history (default: run × record × state), "
                                                            "final (last record) or stats")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="file (default: beside RESULTS, "
                                                                  "RUN.<what>.parquet / .csv, RUN.nc)")] = None,
    force: Annotated[bool, typer.Option("--force", help="overwrite an existing file")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress")] = False,
):
    """A results file as a tidy table (one row per run × state × record) or netCDF, for pandas/MATLAB/Julia."""
    from insalign.analysis.export import check_options, check_suffix, default_path, export_results
    from insalign.core.files import check_stdout_distinct, same_file

    check_options(to, what)
    _regular_file(results, "a results file")
    if not results.exists():
        raise BadInput(f"{results}: no such file")
    target = out or default_path(results, to, what)
    if same_file(target, results):           # the same path, a symlink or a hard link (one inode)
        raise BadInput(f"{target}: is the results file itself"
                       + ("" if target.resolve() == results.resolve() else " (a hard link to it)")
                       + "; choose another --out")
    check_stdout_distinct([("--out", target)])
    _check_writable(target)
    check_target(target, force, "expected a file name", replaced_on_success=True)
    if out is not None:
        check_suffix(out, to)
    def step(text: str) -> None:
        if not quiet:
            typer.echo(f"export: {text}", err=True)

    before = _file_state(target)
    try:
        path, what_line = export_results(results, target, to, what, progress=step)
        _completed()                          # in place: a signal from now on changes nothing
        typer.echo(f"export: {path}  ({what_line})")
    except KeyboardInterrupt:                 # in place already (the signal came after the rename): say so
        if _file_state(target) != before:
            raise Stopped(f"interrupted: {target} was written in full (the export had finished); "
                          "nothing else was changed") from None
        raise


@app.command()
def examples(
    dest: Annotated[Path, typer.Argument(help="folder to copy the scenario files into (created if missing)")],
    force: Annotated[bool, typer.Option("--force", help="overwrite files of the same name")] = False,
):
    """Copy the shipped scenarios (default.yaml, the IMU presets imu/, the assignment sweep assignment/) out."""
    from insalign.io.examples import copy_examples

    if dest.exists() and not dest.is_dir():
        raise BadInput(f"{dest}: not a directory (expected a folder to copy the examples into)")
    _check_writable(dest / "default.yaml")
    paths = copy_examples(dest, force)
    if not paths:
        raise BadInput("this installation ships no example scenarios (insalign/configs is missing)")
    typer.echo(f"examples: {plural(len(paths), 'scenario file')} in {dest} (default.yaml, imu/, assignment/); "
               f"try: align run {dest / 'default.yaml'}")


#: Commands that live in a module of their own (``insalign.cli.<name>``, each with ``register(app)``
#: adding its typer command); the verbs above move there one by one (one module per command).
COMMAND_MODULES: tuple[str, ...] = ("calibrate", "characterise", "precompile")
for _name in COMMAND_MODULES:
    importlib.import_module(f"{__name__}.{_name}").register(app)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _usage_message(e) -> str:
    """``<command>: <what is wrong> (see <command> --help)`` from a click-style exception."""
    ctx = getattr(e, "ctx", None)
    why = _one_line(e.format_message()).rstrip(".")
    if ctx is None:
        return why
    path = ctx.command_path
    return f"{path}: {why} (see {path} --help)"


def _os_message(e: OSError) -> str:
    if isinstance(e, BlockingIOError):       # HDF5's file lock: another process has the file open
        return f"{_one_line(e)}: the file is in use by another process (another align run on the same target?)"
    return f"{e.filename}: {e.strerror}" if e.filename and e.strerror else _one_line(e)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``align`` console script: every error is one line on stderr (exit 2,
    or 3 for a run without a usable run); ``--debug`` anywhere on the line adds the traceback."""
    import traceback

    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    if debug:                                # accepted anywhere: it belongs to the group, in front
        args = ["--debug", *[a for a in args if a != "--debug"]]

    def fail(msg: str, code: int = 2) -> int:
        if debug:
            traceback.print_exc()
        typer.echo(f"error: {msg}", err=True)
        return code

    from insalign.core.interrupts import INTERRUPTED, raise_if_interrupted, release_held, stop_on_signals

    if release_held():                     # a stop signal while the console script started
        typer.echo(INTERRUPTED_NOTHING_KEPT, err=True)
        return 130
    INTERRUPTED.clear()
    try:
        with stop_on_signals():            # SIGTERM unwinds like Ctrl-C: temporaries removed, locks released
            rv = app(args=args, prog_name="align", standalone_mode=False)
            if not rv:                     # an interrupt swallowed on the way still stops (never exit 0)
                raise_if_interrupted()
        if rv == 130:                      # typer turns a KeyboardInterrupt in a command into a silent 130
            raise KeyboardInterrupt
        if isinstance(rv, int):            # click returns typer.Exit's code in non-standalone mode
            return rv
    except typer.Exit as e:
        return e.exit_code
    except Stopped as e:
        typer.echo(_one_line(e), err=True)
        return 130
    except (KeyboardInterrupt, typer.Abort):
        typer.echo(INTERRUPTED_NOTHING_KEPT, err=True)
        return 130
    except InsalignError as e:              # what the user can fix: one line, the error's own exit code
        return fail(_one_line(e), e.exit_code)
    except _usage_error_types() as e:
        if type(e).__name__ == "NoArgsIsHelpError":   # bare `align`: the help, then the one line
            typer.echo(e.format_message())
            return fail("align: a command is required (listed above)")
        return fail(_usage_message(e))
    except OSError as e:                      # the file system said no (after our own checks)
        return fail(_os_message(e))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
