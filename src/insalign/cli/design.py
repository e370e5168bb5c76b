"""``align design``: time to a target σ per IMU × latitude × procedure (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
    check_writable,
    refuse_poses,
    scenario_inputs,
    scenario_option,
)
from insalign.core.files import check_distinct, check_target
from insalign.core.text import plural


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
        base = scenario_option(scenario, list(set_))
        refuse_poses(base, "design")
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
        check_distinct(scenario_inputs(scenario) if scenario is not None else [], [("--plot", plot_)])
        check_stdout_distinct([("--plot", plot_)])
        check_writable(plot_)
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


def register(app: typer.Typer) -> None:
    app.command()(design)
