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
