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

#: The public API: name → (module, attribute). Imported on first use, so that ``import insalign``
#: stays light (every layer imports it for ``__version__``) and xarray stays an optional extra.
#: Each function carries a numpydoc docstring with units and frames.
PUBLIC_API = {
    "load_scenario": ("insalign.scenario.config", "load_scenario"),     # YAML file → validated Scenario
    "scenario_from_dict": ("insalign.scenario.config", "scenario_from_dict"),
    "make_plan": ("insalign.scenario.plan", "make_plan"),               # Scenario → Plan (SI, built once)
    "run": ("insalign.engine.montecarlo", "run_monte_carlo"),           # Monte Carlo → results file
    "run_batch": ("insalign.engine.batch", "run_batch"),                # a batch of runs in memory
    "open_results": ("insalign.analysis.dataset", "open_results"),      # results file → xarray.Dataset
}

__all__ = ["STATE_NAMES", "__version__", *PUBLIC_API]


def __getattr__(name: str):
    """The public API (:data:`PUBLIC_API`), imported on first use."""
    if name in PUBLIC_API:
        # by name, not an import statement: `insalign` itself is imported by every layer, and these
        # attributes are the top of the stack, used only by a caller
        import importlib

        module, attr = PUBLIC_API[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'insalign' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(PUBLIC_API))
