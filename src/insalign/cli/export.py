"""``align export RESULTS``: Parquet, CSV, NetCDF (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
    Stopped,
    check_writable,
    regular_file,
)
from insalign.core.files import check_target


def export(
    results: Annotated[Path, typer.Argument(help="results file (align run, covariance or process)")],
    to: Annotated[str, typer.Option("--to", help="parquet, csv or netcdf")],
    what: Annotated[str | None, typer.Option("--what", help="table: history (default: run × record × state), "
                                                            "final (last record) or stats")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="file (default: beside RESULTS, "
                                                                  "RUN.<what>.parquet / .csv, RUN.nc)")] = None,
    force: Annotated[bool, typer.Option("--force", help="overwrite an existing file")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress")] = False,
):
    """A results file as a tidy table (one row per run × state × record) or netCDF, for pandas/MATLAB/Julia."""
    from insalign.analysis.export import check_options, check_suffix, default_path, export_results
    from insalign.core.files import check_stdout_distinct, same_file

    check_options(to, what)
    regular_file(results, "a results file")
    if not results.exists():
        raise BadInput(f"{results}: no such file")
    target = out or default_path(results, to, what)
    if same_file(target, results):           # the same path, a symlink or a hard link (one inode)
        raise BadInput(f"{target}: is the results file itself"
                       + ("" if target.resolve() == results.resolve() else " (a hard link to it)")
                       + "; choose another --out")
    check_stdout_distinct([("--out", target)])
    check_writable(target)
    check_target(target, force, "expected a file name", replaced_on_success=True)
    if out is not None:
        check_suffix(out, to)
    def step(text: str) -> None:
        if not quiet:
            typer.echo(f"export: {text}", err=True)

    before = _file_state(target)
    try:
        path, what_line = export_results(results, target, to, what, progress=step)
        _completed()                          # in place: a signal from now on changes nothing
        typer.echo(f"export: {path}  ({what_line})")
    except KeyboardInterrupt:                 # in place already (the signal came after the rename): say so
        if _file_state(target) != before:
            raise Stopped(f"interrupted: {target} was written in full (the export had finished); "
                          "nothing else was changed") from None
        raise


def _file_state(path: Path) -> tuple | None:
    """What identifies a file's content for "was it replaced?": (inode, size, mtime), or None."""
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _completed() -> None:
    """The command's outputs are in place and its success line is next: a stop signal from now on
    changes nothing, so it is ignored (exit 0, not 130 or 143). Ignored for the rest of the command and,
    as ``main`` puts the default handlers back on its way out, again at exit, for the interpreter's
    teardown (numba, h5py, pandas) where a default SIGTERM would kill the process (143)."""
    import atexit
    import signal

    from insalign.core.interrupts import STOP_SIGNALS

    def ignore() -> None:
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    # only under main's handlers (stop_on_signals): a command run in-process (a test) keeps its caller's
    if any(signal.getsignal(sig) not in (signal.SIG_DFL, signal.SIG_IGN, signal.default_int_handler, None)
           for sig in STOP_SIGNALS):
        ignore()
        atexit.register(ignore)


def register(app: typer.Typer) -> None:
    app.command()(export)
