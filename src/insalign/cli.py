"""Command-line interface (thin: parsing, messages, exit codes). The library does the work.

Exit codes: 0 success, 2 bad input (one line on stderr naming the field or file), 130 interrupted.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from . import __version__
from .states import STATE_NAMES

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="insalign: Monte Carlo alignment and calibration of a stationary strapdown INS.")


class BadInput(Exception):
    """Raised inside commands for an input problem; printed as one line, exit 2."""


def _fail(msg: str, code: int = 2):
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


def _bad_input_types():
    from .config import ConfigError
    from .store import ResultsError

    types = [ConfigError, ResultsError, BadInput]
    try:
        from .geomag import GeomagError

        types.append(GeomagError)
    except ImportError:  # pragma: no cover
        pass
    return tuple(types)


def _load(config: Path, overrides: list[str]):
    from .config import load_scenario, parse_override

    return load_scenario(config, dict(parse_override(o) for o in overrides))


@app.command()
def run(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="results file (default: output.path)")] = None,
    n_jobs: Annotated[int | None, typer.Option(help="worker processes (-1 = all cores)")] = None,
    batch_size: Annotated[int | None, typer.Option(help="runs per lock-step batch")] = None,
    runs: Annotated[int | None, typer.Option(help="override monte_carlo.runs")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="override a key: --set filter.kind=ekf")] = [],  # noqa: B006
    force: Annotated[bool, typer.Option("--force", help="overwrite an existing results file")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar or summary")] = False,
    explain_p0: Annotated[bool, typer.Option("--explain-p0", help="print P(0)'s σ and correlations; no run")] = False,
    resume: Annotated[bool, typer.Option("--resume", help="continue the partial file of an interrupted run")] = False,
    backend: Annotated[str | None, typer.Option(help="loky (local processes) or dask")] = None,
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address, tcp://HOST:8786")] = None,
):
    """Run the Monte Carlo alignment experiment of a scenario and write an HDF5 results file."""
    from .montecarlo import run_monte_carlo

    overrides = list(set_) + ([f"monte_carlo.runs={runs}"] if runs is not None else [])
    scenario = _load(config, overrides)
    if explain_p0:
        from .plan import make_plan
        from .statistics import print_covariance

        print_covariance(make_plan(scenario).P0, title=f"P(0) of {scenario.name} ({scenario.filter.p0.from_})")
        return
    from .montecarlo import Interrupted
    from .store import partial_path

    if backend not in (None, "loky", "dask"):
        raise BadInput(f"--backend {backend}: must be loky or dask")
    target = out or Path(scenario.output.path)
    if target.exists() and target.is_dir():
        raise BadInput(f"{target}: is a directory, expected a file name for the results")
    if target.exists() and not force:
        raise BadInput(f"{target}: exists; pass --force to overwrite it (it is replaced only on success)")
    partial = partial_path(target)
    if partial.exists() and not resume and not force:
        raise BadInput(f"{partial}: left by an interrupted run; --resume continues it, --force discards it")
    _check_writable(target)
    try:
        rep = run_monte_carlo(scenario, target, n_jobs=n_jobs, batch_size=batch_size, progress=not quiet,
                              resume=resume, backend=backend, scheduler=scheduler)
    except Interrupted as e:
        typer.echo(f"{e}; resume with: align run {config} --resume" + (f" --out {out}" if out else ""), err=True)
        raise typer.Exit(130) from None
    if not quiet:
        from .statistics import print_final_summary

        print_final_summary(rep.path)
    typer.echo(f"results: {rep.path}  ({rep.runs} runs × {rep.realisation_steps // rep.runs} steps, "
               f"{rep.wall_s:.1f} s, {rep.steps_per_s:,.0f} realisation-steps/s, "
               f"{'1 process' if rep.n_jobs == 1 else f'{rep.n_jobs} worker processes'}, batch {rep.batch_size}, "
               f"engine {rep.engine})")


def _check_writable(target: Path) -> None:
    parent = target.parent if str(target.parent) else Path(".")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise BadInput(f"{target}: parent {probe} is not a directory")
    import os

    if not os.access(probe, os.W_OK | os.X_OK):
        raise BadInput(f"{target}: directory {probe} is not writable")


@app.command()
def check(config: Annotated[Path, typer.Argument(help="scenario YAML file")],
          set_: Annotated[list[str], typer.Option("--set")] = []):  # noqa: B006
    """Validate a scenario and print it with every default filled in."""
    typer.echo(_load(config, list(set_)).to_yaml(), nl=False)


@app.command()
def plot(
    results: Annotated[Path, typer.Argument(help="results file written by align run")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="output directory (default: beside the file)")] = None,
    format_: Annotated[str, typer.Option("--format", help="comma-separated: png, pdf, svg")] = "png,pdf",
    runs: Annotated[int, typer.Option("--runs", help="also draw K individual runs as faint lines")] = 0,
    yscale: Annotated[str, typer.Option("--yscale", help="linear or symlog (σ spanning decades)")] = "linear",
    dpi: Annotated[int, typer.Option("--dpi", help="resolution of raster formats")] = 150,
):
    """Figures per state group (mean error, ±3σ prior/posterior, ±3σ/√N) and an ANEES consistency figure."""
    from .plots import PlotError, plot_results

    try:
        paths, an = plot_results(results, out, format_, runs_shown=runs, yscale=yscale, dpi=dpi)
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
):
    """Per-state consistency table: final errors, σ, 3σ containment, ANEES bands, verdict."""
    import json

    from . import statistics as st
    from .store import open_results

    with open_results(results) as f:
        if f.attrs.get("mode") == "covariance":
            from .covariance import print_final_sigma

            if json_:
                typer.echo(json.dumps({"mode": "covariance", "time_s": float(f["time_s"][-1]),
                                       "sigma_post_final_si": dict(zip(STATE_NAMES, map(float,
                                                                   f["stats/sigma_post_mean"][-1]), strict=True))},
                                      indent=2))
            else:
                print_final_sigma(f)
            return
        an = st.analyse(f)
    s = st.summarize(an)
    if json_:
        typer.echo(json.dumps(s, indent=2, ensure_ascii=False))
    else:
        st.print_summary(s)
    if write:
        st.write_summary(results, an, s)
        typer.echo(f"wrote stats/consistency to {results}", err=True)


@app.command()
def version():
    """Print the insalign version."""
    typer.echo(__version__)


@app.command()
def observability(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    json_: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
    set_: Annotated[list[str], typer.Option("--set", help="override a key")] = [],  # noqa: B006
):
    """Observability of the error model: rank, unobservable combinations, per-state degree, multi-position."""
    from .observability import analyse, print_report

    rep = analyse(_load(config, list(set_)))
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
):
    """Riccati recursion alone (no simulation): σ histories in the results layout, mode=covariance."""
    from .covariance import plan_cases, print_table, run_cases

    cases = plan_cases(_load(config, list(set_)), out, sweep)
    for c in cases:
        if c.path.exists() and c.path.is_dir():
            raise BadInput(f"{c.path}: is a directory, expected a file name for the results")
        if c.path.exists() and not force:
            raise BadInput(f"{c.path}: exists; pass --force to overwrite it")
        _check_writable(c.path)
    run_cases(cases)
    print_table(cases)
    for c in cases:
        typer.echo(f"covariance: {c.path}" + (f"  ({c.label})" if c.label else ""))


@app.command()
def report(
    results_dir: Annotated[Path, typer.Argument(help="directory of the assignment results (make assignment)")],
    configs: Annotated[Path | None, typer.Option("--configs", help="scenario sources, e.g. configs/assignment")]
    = None,
    dpi: Annotated[int, typer.Option("--dpi", help="resolution of the figures")] = 110,
):
    """Assignment report DIR/report.md + report.html (figures in DIR/figures) from the sweep's results."""
    from .report import ReportError, build_report

    if dpi < 20 or dpi > 1200:
        raise BadInput(f"--dpi {dpi}: expected 20…1200")
    try:
        res = build_report(results_dir, configs, dpi=dpi)
    except ReportError as e:
        raise BadInput(str(e)) from None
    for w in res.warnings:
        typer.echo(f"warning: {w}", err=True)
    typer.echo(f"report: {res.markdown}  {res.html}  ({len(res.figures)} figures in {res.markdown.parent / 'figures'})")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``align`` console script."""
    try:
        rv = app(args=argv, standalone_mode=False)
        if isinstance(rv, int):            # click returns typer.Exit's code in non-standalone mode
            return rv
    except typer.Exit as e:
        return e.exit_code
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    except _bad_input_types() as e:
        typer.echo(f"error: {e}", err=True)
        return 2
    except Exception as e:  # click usage errors
        import click

        if isinstance(e, click.exceptions.ClickException):
            e.show()
            return 2
        if isinstance(e, click.exceptions.Abort):
            return 130
        raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
