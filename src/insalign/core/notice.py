"""What a command says on stderr while it is busy for longer than a moment.

* :func:`slow_notice`: a block still running after ``after_s`` seconds shows a line — a spinner
  on a terminal, one plain line otherwise (a log or a pipe) — until it ends.
* :func:`announce_compiles`: the first time numba compiles a filter loop in this process (a cache
  miss: a new variant, a new machine or environment, an edited kernel) one line says so and for
  how long, instead of 10–60 s of silence. Loading a cached kernel says nothing.

Both write to stderr only; the commands switch them off with ``-q``.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

#: Seconds a block may take before :func:`slow_notice` shows its line.
AFTER_S = 2.0
#: The kernel whose compilation is announced: the one time loop of a variant (filter/loop.py).
LOOP_KERNEL = "advance"


@contextmanager
def slow_notice(text: str, enabled: bool = True, after_s: float = AFTER_S) -> Iterator[None]:
    """Show ``text`` on stderr if the block is still running after ``after_s`` s (a spinner on a
    terminal, cleared at the end; one line otherwise)."""
    if not enabled:
        yield
        return
    lock = threading.Lock()
    state: dict = {"done": False, "status": None}

    def show() -> None:
        with lock:
            if state["done"]:
                return
            if sys.stderr.isatty():
                from rich.console import Console

                state["status"] = Console(stderr=True).status(text)
                state["status"].start()
            else:
                print(text, file=sys.stderr, flush=True)

    timer = threading.Timer(after_s, show)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        with lock:
            state["done"] = True
            if state["status"] is not None:
                state["status"].stop()


_ANNOUNCED = {"listener": None}


def announce_compiles(enabled: bool = True) -> None:
    """From now on in this process, say once on stderr when a filter loop is compiled (not loaded
    from the cache). Idempotent; ``enabled=False`` does nothing."""
    if not enabled or _ANNOUNCED["listener"] is not None:
        return
    from numba.core import event

    from insalign.core.jit import cache_dir  # start-up: numba (0.3 s, 100 MB), only when a command compiles

    class _Notice(event.Listener):
        said = False

        def on_start(self, ev) -> None:
            fn = getattr((ev.data or {}).get("dispatcher"), "py_func", None)
            if not self.said and getattr(fn, "__name__", "") == LOOP_KERNEL:
                self.said = True
                print(f"compiling the filter kernels of this variant once (≈ 10–60 s; cached in {cache_dir()}, "
                      "later runs load them at once)", file=sys.stderr, flush=True)

        def on_end(self, ev) -> None:
            pass

    _ANNOUNCED["listener"] = _Notice()
    event.register("numba:compile", _ANNOUNCED["listener"])
