"""``align plot RESULTS``: the figures of a results file (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
    regular_file,
)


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

    regular_file(results, "a results file")
    try:
        paths, an = plot_results(results, out, format_, runs_shown=runs, yscale=yscale, dpi=dpi, force=force)
    except PlotError as e:
        raise BadInput(str(e)) from None
    if an is not None and an.partial:
        typer.echo(f"note: {an.n_runs} of {an.runs_planned} planned runs finished; plotting the finished runs",
                   err=True)
    for p in paths:
        typer.echo(str(p))


def register(app: typer.Typer) -> None:
    app.command()(plot)
