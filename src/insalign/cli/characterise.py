"""``align characterise LOG…``: the noise terms of a real IMU from long static logs (thin: options,
messages; the work is in io.log_chunks, analysis.allan and report.characterise)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import BadInput
from insalign.core.files import check_distinct, check_target

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


class _Bars:
    """Progress on stderr (rich): rows read of each log, then channels fitted; silent with -q.
    Shown from :data:`AFTER_S` on only, so that a log refused at once says its one line alone."""

    AFTER_S = 2.0

    def __init__(self, enabled: bool) -> None:
        import time

        self.enabled = enabled
        self._p = None
        self._t0 = time.perf_counter()

    def __enter__(self):
        return self

    def _progress(self):
        import time

        if self._p is None and self.enabled and time.perf_counter() - self._t0 >= self.AFTER_S:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self._p = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f} %"),
                               TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                               console=Console(stderr=True), transient=False)
            self._p.__enter__()
        return self._p

    def stage(self, text: str, total: float | None):
        task = []

        def update(done, expected=None):
            p = self._progress()
            if p is None:
                return
            if not task:
                task.append(p.add_task(text, total=expected if expected is not None else total))
            if expected is not None:
                p.update(task[0], total=max(expected, done))
            p.update(task[0], completed=done)
        return update

    def __exit__(self, *exc):
        if self._p is not None:
            if exc[0] is not None:            # an error says its one line without a bar above it
                self._p.live.transient = True
            self._p.__exit__(*exc)
        return False


def characterise(
    logs: Annotated[list[Path], typer.Argument(help="static IMU log(s): HDF5 of align imu or CSV (docs/process.md); "
                                                    "several files: each is fitted, and their spread shown")],
    *,
    scenario_path: Annotated[Path | None, typer.Option("--scenario", help="scenario YAML: the datasheet to compare "
                                                                          "with, its site and its imu keys")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="HDF5: Allan deviations and terms")] = None,
    spec_out: Annotated[Path | None, typer.Option("--spec-out", help="YAML: the imu: block align run accepts")] = None,
    kalibr_out: Annotated[Path | None, typer.Option("--kalibr-out", help="YAML: Kalibr imu.yaml")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="figure of the Allan deviations (png, pdf, svg)")] = None,
    trim_s: Annotated[float, typer.Option("--trim-s", help="drop the first seconds (turn-on transient), s")] = 0.0,
    detrend: Annotated[bool, typer.Option("--detrend", help="take a straight line out of each channel first "
                                                            "(temperature drift; no ramp term then)")] = False,
    gyro_unit: Annotated[str | None, typer.Option("--gyro-unit", help="unit of bare CSV gyro columns")] = None,
    accel_unit: Annotated[str | None, typer.Option("--accel-unit", help="unit of bare CSV accel columns")] = None,
    force: Annotated[bool, typer.Option("--force", help="overwrite existing files")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress and no table")] = False,
):
    """Characterise an IMU from static logs: Allan deviation with intervals, fitted N, B, τc, K (Q, R)."""
    import math

    if not (trim_s >= 0 and math.isfinite(trim_s)):
        raise BadInput(f"--trim-s {trim_s:g}: expected a number of seconds ≥ 0")
    if plot is not None and plot.suffix.lower() not in FIGURE_SUFFIXES:
        raise BadInput(f"--plot {plot}: expected a .png, .pdf or .svg file name")
    for label, p in (("--spec-out", spec_out), ("--kalibr-out", kalibr_out)):
        if p is not None and p.suffix.lower() not in (".yaml", ".yml"):
            raise BadInput(f"{label} {p}: expected a .yaml file name")
    scenario = None
    inputs = [(f"the log {p}" if len(logs) > 1 else "the IMU log", p) for p in logs]
    if scenario_path is not None:
        from insalign.scenario.config import load_scenario, scenario_files

        scenario = load_scenario(scenario_path)
        files = scenario_files(scenario_path)
        inputs += [("the scenario", files[0])] + [("the scenario's base file", f) for f in files[1:]]
    outputs = [(label, p) for label, p in (("--out", out), ("--spec-out", spec_out), ("--kalibr-out", kalibr_out),
                                           ("--plot", plot)) if p is not None]
    check_distinct(inputs, outputs)
    for p in logs:                           # a FIFO would block the reader: regular files only
        if p.is_dir():
            raise BadInput(f"{p}: is a directory, expected an IMU log (HDF5 or CSV)")
        if p.exists() and not p.is_file():
            from insalign.core.files import file_kind

            raise BadInput(f"{p}: is {file_kind(p.stat().st_mode)}, expected an IMU log (only regular files are read)")
    for _label, p in outputs:
        check_target(p, force, "expected a file name", directory="expected a file name")

    from insalign.analysis.allan import characterise as fit_all
    from insalign.analysis.allan import transient_warnings
    from insalign.io.log_chunks import read_static_log

    results = []
    with _Bars(enabled=not quiet) as bars:
        for p in logs:
            rec = read_static_log(p, gyro_unit=gyro_unit, accel_unit=accel_unit, trim_s=trim_s,
                                  progress=bars.stage(f"read {p.name}", None))
            fits = fit_all(rec, detrend=detrend, progress=bars.stage(f"fit {p.name}", 6))
            results.append((p, rec, fits))
    for p, rec, fits in results:
        for w in transient_warnings(rec, fits, trimmed=trim_s > 0):
            typer.echo(f"warning: {p}: {w}", err=True)
        for name, (lo, hi) in rec.ignored.items():
            typer.echo(f"note: {p}: column {name} not used (from {lo:.4g} to {hi:.4g})", err=True)
    _write(results, scenario, out=out, spec_out=spec_out, kalibr_out=kalibr_out, plot=plot, quiet=quiet)


def _write(results, scenario, *, out, spec_out, kalibr_out, plot, quiet) -> None:
    """The outputs from the longest log (the others give the spread), then the table."""
    from insalign.core.files import write_together
    from insalign.report import characterise as rc

    path, rec, fits = max(results, key=lambda r: r[1].n)
    rate = 1.0 / rec.dt_s
    source = path.name
    datasheet = base = None
    if scenario is not None:
        from insalign.physics.imu_spec import spec_from_config

        datasheet = spec_from_config(scenario.imu, rec.dt_s)
        base = scenario.imu.model_dump()
    info = {"log": str(path), "rate_hz": rate, "n_samples": rec.n, "duration_s": rec.duration_s,
            "trimmed_samples": rec.trimmed, "logs": ", ".join(str(r[0]) for r in results)}
    site = rec.site or (scenario.site.model_dump() if scenario is not None else None)
    constants = None
    if site is not None:
        from insalign.analysis.allan import constant_errors

        constants = constant_errors(rec, site["latitude_deg"], site["height_m"])
        info.update(constants)
    written = []
    with write_together():
        if out is not None:
            written.append(("characterisation", rc.write_h5(out, fits, info)))
        if spec_out is not None:
            written.append(("imu block", rc.write_text(spec_out, rc.spec_text(fits, rate, source, base))))
        if kalibr_out is not None:
            written.append(("kalibr", rc.write_text(kalibr_out, rc.kalibr_text(fits, rate, source))))
        if plot is not None:
            title = f"{source}: {rec.duration_s / 3600:.3g} h at {rate:.6g} Hz"
            written.append(("figure", rc.figure(plot, fits, title, datasheet)))
    if not quiet:
        typer.echo(f"{source}: {rec.n} samples, {rec.duration_s:.6g} s at {rate:.6g} Hz"
                   + (f", first {rec.trimmed} dropped" if rec.trimmed else "")
                   + "; estimate [95 % interval], or < the 95 % upper bound of a term not resolved")
        typer.echo(f"{'':34s} {'x':28s}   {'y':28s}   z")
        for line in rc.summary_lines(fits):
            typer.echo(line)
        if constants is not None:
            typer.echo(f"at the site ({site['latitude_deg']:g}°): "
                       + ", ".join(f"{k} {v:+.4g}" for k, v in constants.items()))
        if len(results) > 1:
            typer.echo(f"spread over {len(results)} logs (mean ± standard deviation of the estimates):")
            for line in rc.spread_lines([r[2] for r in results]):
                typer.echo("  " + line)
    for what, p in written:
        typer.echo(f"{what}: {p}")


def register(app: typer.Typer) -> None:
    app.command("characterise")(characterise)
