"""``align version`` (thin: the library does the work)."""

from __future__ import annotations

import typer

from insalign import __version__


def version():
    """Print the insalign version."""
    typer.echo(__version__)


def register(app: typer.Typer) -> None:
    app.command()(version)
