"""``align observability SCENARIO``: rank and unobservable combinations (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    refuse_poses,
    scenario_option,
)


def observability(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    json_: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
    set_: Annotated[list[str], typer.Option("--set", help="override a key")] = [],  # noqa: B006
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress notice")] = False,
):
    """Observability of the error model: rank, unobservable combinations, per-state degree, multi-position."""
    from insalign.core.notice import slow_notice
    from insalign.engine.observability import analyse, print_report

    scenario = scenario_option(config, list(set_))
    refuse_poses(scenario, "observability")
    with slow_notice("observability: the rank test and the filter's covariance over the horizon …", not quiet):
        rep = analyse(scenario)
    if json_:
        import json

        typer.echo(json.dumps(rep.to_dict(), indent=2, allow_nan=False, default=float))
    else:
        print_report(rep)


def register(app: typer.Typer) -> None:
    app.command()(observability)
