"""Reading a results file: the one check every reader goes through (:func:`open_results`).

A file that cannot be read as a results file is refused in one line that names it and says
what is wrong (:class:`ResultsError`, ``<file>: <why>``): missing, a directory or a FIFO, not
HDF5, truncated, another program's HDF5 file, a newer format, or one with the format
attribute but not the content every reader relies on (:func:`check_results`). The writer is
:mod:`insalign.io.store` (which re-exports these names).
"""

from __future__ import annotations

import re
import stat as _stat
from pathlib import Path

import h5py
import numpy as np

from insalign.core.errors import BadInputError
from insalign.core.files import file_kind
from insalign.core.states import layout_from_names

FORMAT = "insalign-results"
FORMAT_VERSION = 1


class ResultsError(BadInputError):
    """A file that is not a readable insalign results file (one-line message)."""


#: The ``mode`` attribute of each kind of results file (absent: ``monte_carlo``).
MODES = ("monte_carlo", "recorded", "covariance")


def _path_problem(path: Path) -> str | None:
    """Why ``path`` cannot be a results file before it is opened (missing, a directory, a FIFO …)."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as err:
        return err.strerror or str(err)
    if _stat.S_ISDIR(mode):
        return "is a directory, expected a results file"
    if not _stat.S_ISREG(mode):              # h5py would block on a FIFO
        return f"is {file_kind(mode)}, expected a results file (only regular files are read)"
    return None


def _open_problem(err: OSError) -> str:
    """What h5py's refusal to open a file means, in words (h5py's text names no file)."""
    text = str(err)
    if "truncated file" in text:
        m = re.search(r"eof = (\d+).*stored_eof = (\d+)", text)
        cut = f": {int(m[1])} of its {int(m[2])} bytes" if m else ""
        return f"truncated HDF5 file{cut} (copied or written only in part?)"
    if "signature not found" in text:
        return "not an HDF5 file"
    if isinstance(err, PermissionError):
        return "permission denied"
    return "unreadable HDF5 file (corrupt?)"


def check_results(f: h5py.File, path: str | Path) -> None:
    """Refuse, raising :class:`ResultsError` ``<path>: <why>`` (one line), an open HDF5 file that
    is not a complete, readable insalign results file: the format attributes, then what every
    reader relies on — the ``state_names`` layout, ``time_s``, and by ``mode`` the ``runs/`` flags
    and σ (Monte Carlo, recorded) or ``stats/`` σ (covariance), with consistent shapes. The one
    check of every reader (:func:`open_results`: ``align summary``, ``plot``, ``export``, ``report``,
    ``insalign.open_results``).
    """
    if f.attrs.get("format") != FORMAT:
        raise ResultsError(f"{path}: not an insalign results file (no format='{FORMAT}' attribute)")
    try:
        v = int(f.attrs.get("format_version", 0))
    except (TypeError, ValueError):
        raise ResultsError(f"{path}: format_version {f.attrs.get('format_version')!r} is not a number") from None
    if v > FORMAT_VERSION:
        raise ResultsError(f"{path}: results format {v} is newer than this insalign reads ({FORMAT_VERSION})")

    def incomplete(what: str) -> ResultsError:
        return ResultsError(f"{path}: incomplete results file: {what} (written by another program, or cut short?)")

    if "state_names" not in f.attrs:
        raise incomplete("no state_names attribute")
    try:
        n = layout_from_names(np.atleast_1d(np.asarray(f.attrs["state_names"])).tolist()).n
    except (KeyError, ValueError, TypeError) as err:
        raise incomplete(f"state_names: {err.args[0] if err.args else err}") from None
    mode = f.attrs.get("mode", "monte_carlo")
    mode = mode.decode() if isinstance(mode, bytes) else str(mode)
    if mode not in MODES:
        raise incomplete(f"mode {mode!r} (expected one of {', '.join(MODES)})")

    def dataset(name: str, ndim: int) -> h5py.Dataset:
        try:
            ds = f.get(name)
        except (KeyError, OSError):
            ds = None
        if not isinstance(ds, h5py.Dataset):
            raise incomplete(f"no {name} dataset")
        if ds.ndim != ndim:
            raise incomplete(f"{name} has {ds.ndim} axes, expected {ndim}")
        return ds

    try:
        K = dataset("time_s", 1)[...].shape[0]
        if mode == "covariance":
            shapes = {"stats/sigma_post_mean": (K, n)}
        else:
            N = dataset("runs/done", 1)[...].shape[0]
            shapes = {"runs/sigma_post": (N, K, n)}
        for name, want in shapes.items():
            got = dataset(name, len(want)).shape
            if got != want:
                raise incomplete(f"{name} is {got}, expected {want} from time_s, state_names"
                                 + ("" if mode == "covariance" else " and runs/done"))
    except OSError:
        raise ResultsError(f"{path}: cannot read time_s or runs/done (file truncated or corrupt)") from None


def open_results(path: str | Path) -> h5py.File:
    """Open an insalign results file read-only, checked by :func:`check_results`; :class:`ResultsError`
    (``<path>: <why>``, one line) if it is missing, not a regular file, not HDF5, truncated, not
    a results file, newer than this version, or incomplete."""
    path = Path(path)
    problem = _path_problem(path)
    if problem is not None:
        raise ResultsError(f"{path}: {problem}")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise ResultsError(f"{path}: {_open_problem(err)}") from None
    try:
        check_results(f, path)
    except BaseException:
        f.close()
        raise
    return f


def aiding_names(f: h5py.File) -> tuple[str, ...]:
    """The aiding measurements of an open results file, in stacking order (``velocity``,
    ``magnetometer``, …): the stems of its ``runs/meas`` labels (``velocity_N`` → ``velocity``);
    a file without that coordinate (written before the dimension scales, or with no runs: a
    covariance-mode file) from its ``magnetometer`` attribute. Readers ask this, not the attribute."""
    if "runs/meas" in f:
        out: list[str] = []
        for label in f["runs/meas"][...]:
            stem = (label.decode() if isinstance(label, bytes) else str(label)).rsplit("_", 1)[0]
            if stem not in out:
                out.append(stem)
        return tuple(out)
    return ("velocity",) + (("magnetometer",) if bool(f.attrs.get("magnetometer", False)) else ())
