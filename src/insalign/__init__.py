"""insalign — Monte Carlo initial alignment and calibration of a stationary strapdown INS.

Frames, units and the error-state order are defined once in ``docs/conventions.md``.
"""

import sys as _sys

if _sys.argv and _sys.argv[0].replace("\\", "/").rsplit("/", 1)[-1] == "align":
    # the console script: from here until cli.main runs, SIGINT/SIGTERM are recorded, not raised
    # inside an import (a traceback); main then stops at once (core/interrupts.py)
    from insalign.core.interrupts import hold_until_main as _hold_until_main

    _hold_until_main()

from importlib.metadata import PackageNotFoundError, version  # noqa: E402

try:
    __version__ = version("insalign")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

from insalign.core.states import STATE_NAMES as STATE_NAMES  # noqa: E402  (owner: insalign.core.states)


def __getattr__(name: str):
    """``insalign.open_results``: imported on first use (xarray is an optional extra)."""
    if name == "open_results":
        # by name, not an import statement: `insalign` itself is imported by every layer (for
        # __version__), and this attribute is the top of the stack, used only by a caller
        import importlib

        return importlib.import_module("insalign.analysis.dataset").open_results
    raise AttributeError(f"module 'insalign' has no attribute {name!r}")
