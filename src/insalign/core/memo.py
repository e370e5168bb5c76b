"""A result computed once per machine: a pure function's arrays kept on disk beside the compiled kernels.

Some plan-time models are deterministic functions of a few numbers that cost seconds to compute
(the inertial-frame alignment's linearised error model integrates a 300-s window sample by
sample for ~80 perturbed lanes: ≈ 4 s per process on 2 cores), and every command that builds
the plan of such a scenario — ``run``, ``check``, ``report``, ``process``, each test's subprocess —
would pay them again. :func:`memoised` keeps the arrays under
``$XDG_CACHE_HOME/insalign/memo/`` (or ``~/.cache/…``), keyed by the function's name, its inputs and
the sources of the modules it depends on (an edited module computes anew), the way numba keys its
cache: the loaded arrays are the computed ones bit for bit. A folder that cannot be written
leaves the function computed every time; a damaged entry is computed again and replaced.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parent.parent          # the package root


def memo_dir() -> Path:
    """The folder of the memoised results."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "insalign" / "memo"


def _key(name: str, sources: tuple[str, ...], inputs: bytes) -> str:
    h = hashlib.sha1(name.encode())
    h.update(np.__version__.encode())
    for mod in sources:
        h.update(mod.encode())
        h.update((_ROOT / f"{mod}.py").read_bytes())
    h.update(inputs)
    return h.hexdigest()


def memoised(name: str, sources: tuple[str, ...], inputs: bytes,
             compute: Callable[[], tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    """``compute()``'s arrays, from the disk when this machine computed them before.

    Parameters
    ----------
    name : str
        The function's name (a namespace of the keys).
    sources : tuple of str
        The modules (``package/module`` relative to the package root) whose code decides the
        result: their sources are part of the key.
    inputs : bytes
        Every input of the function, as bytes (e.g. ``np.ndarray.tobytes`` of the float inputs).
    compute : callable
        The pure function of those inputs, returning a tuple of arrays.

    Returns
    -------
    tuple of numpy.ndarray
        Bit-identical to ``compute()``.
    """
    path = memo_dir() / f"{name}-{_key(name, sources, inputs)}.npz"
    try:
        with np.load(path) as z:
            return tuple(z[f"a{i}"] for i in range(len(z.files)))
    except (OSError, ValueError, KeyError, EOFError):
        pass                                            # absent or damaged: compute it
    out = tuple(np.asarray(a) for a in compute())
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **{f"a{i}": a for i, a in enumerate(out)})
            os.replace(tmp, path)                       # whole or not at all (parallel writers agree)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        pass                                            # a read-only home: computed every time
    return out
