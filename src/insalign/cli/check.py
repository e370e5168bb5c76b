"""``align check SCENARIO``: validate, print the resolved scenario or one key (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    scenario_option,
)


def check(config: Annotated[Path, typer.Argument(help="scenario YAML file")],
          set_: Annotated[list[str], typer.Option("--set", help="override a key: --set filter.kind=ekf")] = [],  # noqa: B006
          json_: Annotated[bool, typer.Option("--json", help="print the resolved scenario as JSON")] = False,
          key: Annotated[str | None, typer.Option("--key", help="print one resolved value (after base: and "
                                                                "defaults), e.g. --key motion.kind")] = None):
    """Validate a scenario and print it with every default filled in.

    YAML; ``--json``; or one value with ``--key`` (what a Makefile or script asks instead of
    reading the YAML itself). The plan-level rule of an inertial-frame window on a moving base
    (:func:`insalign.scenario.motion_window.check_coarse_window`) is checked too."""
    import json

    scenario = scenario_option(config, list(set_))
    if scenario.ins.alignment == "inertial_frame" and scenario.motion.base_moves:
        from insalign.scenario.motion_window import check_coarse_window  # the motion's physics: only here

        check_coarse_window(scenario)
    if key is not None:
        from insalign.scenario.config import resolved_value

        value = resolved_value(scenario, key)
        typer.echo(value if isinstance(value, str) else json.dumps(value))
    elif json_:
        typer.echo(json.dumps(scenario.model_dump(mode="json", by_alias=True), indent=1))
    else:
        typer.echo(scenario.to_yaml(), nl=False)


def register(app: typer.Typer) -> None:
    app.command()(check)
