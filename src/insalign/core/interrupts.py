"""SIGINT and SIGTERM: every command stops, cleans up its temporaries and never exits 0.

* :func:`stop_on_signals` (the console script wraps every command in it): both signals set
  :data:`INTERRUPTED` and raise ``KeyboardInterrupt`` in the main thread, so SIGTERM unwinds the
  ``finally`` blocks (temporaries removed, locks released) as Ctrl-C does, instead of killing the
  process where it stands. An interrupt that lands in a place that swallows it (a weakref
  callback or finaliser: "Exception ignored in …") is still recorded in the flag.
* :func:`raise_if_interrupted`: the writers call it before a file is renamed into place, and the
  console script after a command returns, so a swallowed interrupt still stops the command
  (exit 130) and nothing appears under a final name after it.
* :func:`hold_until_main` / :func:`release_held`: from the package's import by the console
  script until ``main`` runs, a stop signal is only recorded (``main`` then stops at once, exit
  130, one line) instead of a ``KeyboardInterrupt`` traceback out of some import.
* :func:`signals_deferred`: the few statements that must not be cut in the middle (renaming a
  group of files into place, removing temporaries) run with both signals blocked; a signal that
  arrives meanwhile is delivered when the block ends.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

#: Set by SIGINT or SIGTERM while :func:`stop_on_signals` or :func:`hold_until_main` is active.
INTERRUPTED = threading.Event()
#: The signals that stop a command.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


#: The handlers :func:`hold_until_main` replaced, to put back.
_HELD: dict = {}


def _hold(signum, frame):
    INTERRUPTED.set()


def hold_until_main() -> None:
    """The console script's start-up (imports, before ``main`` runs): a stop signal only sets
    :data:`INTERRUPTED`; a ``KeyboardInterrupt`` out of an import would be a traceback."""
    for sig in STOP_SIGNALS:
        old = signal.getsignal(sig)
        if old is not signal.SIG_IGN and sig not in _HELD:
            _HELD[sig] = old
            signal.signal(sig, _hold)


def release_held() -> bool:
    """Put back what :func:`hold_until_main` replaced; True if a stop signal came meanwhile."""
    for sig, old in _HELD.items():
        signal.signal(sig, old)
    _HELD.clear()
    return INTERRUPTED.is_set()


def raise_if_interrupted() -> None:
    """Raise ``KeyboardInterrupt`` if a stop signal arrived (even one swallowed on the way)."""
    if INTERRUPTED.is_set():
        raise KeyboardInterrupt


def _handler(signum, frame):
    INTERRUPTED.set()
    raise KeyboardInterrupt


def _quiet_unraisable(u, default=sys.unraisablehook):
    # an interrupt swallowed by a finaliser is recorded in INTERRUPTED: no "Exception ignored" text
    if not isinstance(u.exc_value, KeyboardInterrupt):
        default(u)


@contextmanager
def stop_on_signals(also: threading.Event | None = None) -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM set :data:`INTERRUPTED` (and ``also``, a caller's own
    flag that survives an interrupt swallowed on the way) and raise ``KeyboardInterrupt`` (main
    thread only; elsewhere the block changes nothing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if also is not None:
            also.set()
        _handler(signum, frame)

    # a signal the parent set to be ignored (``nohup``, a background job of a script) stays ignored
    old = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS if signal.getsignal(sig) is not signal.SIG_IGN}
    old_hook, sys.unraisablehook = sys.unraisablehook, _quiet_unraisable
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        for sig, h in old.items():
            signal.signal(sig, h)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM for the block (main thread); one that arrives is raised again after it.

    Held by a Python-level handler, not by the thread's signal mask: the kernel delivers a signal
    sent to the process to any thread that does not block it (OpenBLAS, a notice thread), and
    Python then runs the handler in the main thread wherever it is — inside pydantic's schema build
    that surfaced as a SchemaError with a traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = {sig: signal.signal(sig, lambda signum, frame: got.append(signum))
           for sig in STOP_SIGNALS if signal.getsignal(sig) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if got:
            signal.raise_signal(got[0])         # to the handler the block held it from
