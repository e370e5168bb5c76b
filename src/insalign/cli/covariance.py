"""``align covariance SCENARIO``: σ over time without a Monte Carlo (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    Stopped,
    check_writable,
    refuse_poses,
    scenario_inputs,
    scenario_option,
)
from insalign.core.files import check_distinct, check_target
from insalign.core.text import plural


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

    scenario = scenario_option(config, list(set_))
    refuse_poses(scenario, "covariance")
    cases = plan_cases(scenario, out, sweep)
    check_distinct(scenario_inputs(config), [("a covariance file", c.path) for c in cases])
    for c in cases:
        check_writable(c.path)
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


def register(app: typer.Typer) -> None:
    app.command()(covariance)
