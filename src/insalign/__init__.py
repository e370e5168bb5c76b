"""insalign — Monte Carlo initial alignment and calibration of a stationary strapdown INS.

Frames, units and the error-state order are defined once in ``docs/conventions.md``.
"""

from importlib.metadata import PackageNotFoundError, version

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
