"""``align precompile``: compile the time loop of every shipped scenario's variant once per machine
(thin: the work is in engine.precompile)."""

from __future__ import annotations

import sys
import time
from typing import Annotated

import typer


def precompile(
    jobs: Annotated[int | None, typer.Option("--jobs", "-j", min=1, max=64,
                                             help="worker processes (default: the CPUs)")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress line")] = False,
) -> None:
    """Compile the engine for every variant the shipped scenarios run (EKF, magnetometer, sway,
    turntable, …), so that no first run waits for the compiler; cached variants only load."""
    from insalign.core.jit import cache_dir
    from insalign.engine.precompile import precompile as compile_all

    t0 = time.perf_counter()

    tty = sys.stderr.isatty()

    def progress(done: int, total: int, name: str) -> None:
        # one line rewritten on a terminal, a line per variant in a log
        if not quiet:
            print(("\r" if tty else "") + f"precompile: {done}/{total} engine variants ({name}), "
                  f"{time.perf_counter() - t0:.0f} s", end="" if tty and done < total else "\n",
                  file=sys.stderr, flush=True)

    if not quiet:
        print(f"precompile: the engine's variants of the shipped scenarios → {cache_dir()} "
              "(once per machine; cached ones only load)", file=sys.stderr, flush=True)
    n = compile_all(jobs, progress)
    if not quiet:
        typer.echo(f"precompiled: {n} variants in {time.perf_counter() - t0:.1f} s")


def register(app: typer.Typer) -> None:
    app.command("precompile")(precompile)
