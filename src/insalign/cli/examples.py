"""``align examples DIR``: copy the shipped scenarios out (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
    check_writable,
)
from insalign.core.text import plural


def examples(
    dest: Annotated[Path, typer.Argument(help="folder to copy the scenario files into (created if missing)")],
    force: Annotated[bool, typer.Option("--force", help="overwrite files of the same name")] = False,
):
    """Copy the shipped scenarios (default.yaml, the IMU presets imu/, the assignment sweep assignment/) out."""
    from insalign.io.examples import copy_examples

    if dest.exists() and not dest.is_dir():
        raise BadInput(f"{dest}: not a directory (expected a folder to copy the examples into)")
    check_writable(dest / "default.yaml")
    paths = copy_examples(dest, force)
    if not paths:
        raise BadInput("this installation ships no example scenarios (insalign/configs is missing)")
    typer.echo(f"examples: {plural(len(paths), 'scenario file')} in {dest} (default.yaml, imu/, assignment/); "
               f"try: align run {dest / 'default.yaml'}")


def register(app: typer.Typer) -> None:
    app.command()(examples)
