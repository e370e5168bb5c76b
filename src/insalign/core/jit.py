"""The compiler settings of every kernel, and where compiled code is cached.

Each physics module holds its readable numpy form and, beside it, the small compiled per-lane
step it is tested against; all of them are decorated with :func:`kernel`. A *lane* is one run:
kernels take arrays whose LAST axis is a block of W runs and loop over it innermost, so LLVM
vectorises across runs while every run's arithmetic stays the same IEEE sequence whatever its
lane (no fast-math, no FMA contraction: ``fastmath=False``).

Cache: numba keys a cached function on its own source file only, so a kernel calling a changed
kernel of another module would load stale code. The cache therefore lives in a folder named
after a hash of the kernel modules' sources, those of the modules they import, and the numba version
(``$NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/insalign/numba-<hash>`` or
``~/.cache/...``): only the first run on a machine compiles, and an edited source compiles anew.
The folder is set for insalign's own kernels only (numba's global setting is left alone). The
optimisation level is global in numba: ``NUMBA_OPT`` defaults to 2 once insalign is imported.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

# LLVM -O2: the kernels run as fast as at numba's default -O3 (measured, docs/performance.md)
# and compile in two thirds of the time. A user's NUMBA_OPT wins.
os.environ.setdefault("NUMBA_OPT", "2")

import numba  # noqa: E402
from numba import njit  # noqa: E402
from numba.core import config as _numba_config  # noqa: E402

#: The engine that produced a results file (root attribute ``engine``).
ENGINE_ID = f"numba-{numba.__version__}"

#: The packages whose modules a kernel may read at compile time (their globals are frozen into
#: the compiled code): the import closure of the kernel modules is followed inside these only.
KERNEL_LAYERS = ("core", "physics", "filter", "io")

OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy", "boundscheck": False}

_IMPORT = re.compile(r"^\s*(?:from|import)\s+insalign\.([a-z_.]+)", re.M)


def kernel_modules(root: Path | None = None) -> list[str]:
    """The modules whose sources key the cache: every module that defines a kernel (``@kernel``),
    the loop that binds them, and everything they import inside :data:`KERNEL_LAYERS`, transitively.

    numba keys a cached function on its own file only; a kernel reading a constant of
    ``core/states.py`` or calling a kernel of another module would otherwise load stale code
    after that module changed. Paths are ``package/module`` relative to the package root.
    """
    root = root or Path(__file__).resolve().parent.parent          # the package root
    todo = [p.relative_to(root).with_suffix("").as_posix()
            for layer in KERNEL_LAYERS for p in sorted((root / layer).glob("*.py"))
            if "@kernel" in p.read_text(encoding="utf-8")]
    todo += ["core/jit", "filter/loop", "filter/kernels"]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = root / f"{name}.py"
        if not path.is_file():
            if (root / name / "__init__.py").is_file():
                path, name = root / name / "__init__.py", f"{name}/__init__"
            else:
                continue
        seen.add(name)
        for dotted in _IMPORT.findall(path.read_text(encoding="utf-8")):
            mod = dotted.replace(".", "/")
            if mod.split("/")[0] in KERNEL_LAYERS:
                todo.append(mod)
    return sorted(seen)


def source_hash() -> str:
    """Hash of the kernel modules' sources (:func:`kernel_modules`) and the numba version (names
    the cache folder)."""
    h = hashlib.sha1(numba.__version__.encode())
    here = Path(__file__).resolve().parent.parent          # the package root
    for name in kernel_modules(here):
        h.update(name.encode())
        h.update((here / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """The folder numba caches this build's kernels in."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "insalign" / f"numba-{source_hash()}"


def _set_opt_level() -> None:
    if str(_numba_config.OPT) != os.environ["NUMBA_OPT"]:     # numba was imported before us
        _numba_config.OPT = type(_numba_config.OPT)(int(os.environ["NUMBA_OPT"]))


def _our_cache_dir() -> str | None:
    """The cache folder for insalign's kernels, created if need be (None: numba's own choice)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None                                     # the user's choice, read by numba at import
    d = cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None                                     # numba falls back to its own locations
    return str(d)


_set_opt_level()
_CACHE_DIR = _our_cache_dir()


def kernel(fn):
    """Compile ``fn`` with the house options (cached, no fast-math, numpy error model).

    numba picks a function's cache folder when it is decorated, from its global ``CACHE_DIR``:
    it is pointed at insalign's folder for this decoration only, so numba code of the user's
    own, in the same process, keeps its cache where it was.
    """
    if _CACHE_DIR is None:
        return njit(**OPTIONS)(fn)
    saved, _numba_config.CACHE_DIR = _numba_config.CACHE_DIR, _CACHE_DIR
    try:
        return njit(**OPTIONS)(fn)
    finally:
        _numba_config.CACHE_DIR = saved
