"""``align report``: the assignment's report from its results files (thin: the library does the work)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
)
from insalign.core.text import plural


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


def register(app: typer.Typer) -> None:
    app.command()(report)
