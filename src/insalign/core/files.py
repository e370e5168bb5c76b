"""Files the commands write: one atomic write and one check of a target path.

* :func:`atomic_write`: the file is written under ``<path><suffix>`` (``.partial``) and renamed
  into place only when the writing finished; on any exception (``KeyboardInterrupt`` too) the
  temporary is removed and the target is left as it was.
* :func:`write_together`: the atomic writes inside the block are renamed into place together
  when the block ends without an exception (with SIGINT/SIGTERM held off for the renames), or all
  removed: the several outputs of one command appear all or none.
* :func:`check_target`: before anything is computed, refuse a target that exists and is not a
  regular file (a directory, a FIFO, a device …) and a regular file without ``--force``.
* :func:`check_distinct`: before anything is computed, refuse an output that is one of the
  command's inputs or another of its outputs (same resolved path, or the same inode through a
  hard link), with or without ``--force``.

The results store (:mod:`insalign.io.store`) keeps its own ``<target>.partial`` under a
``<target>.lock``: a partial results file survives an interruption for ``--resume``, so it does
not use :func:`atomic_write` (only :func:`partial_path`).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from insalign.core.errors import BadInputError
from insalign.core.interrupts import raise_if_interrupted, signals_deferred

#: The suffix of a file being written.
PARTIAL = ".partial"


class TargetError(BadInputError):
    """A target the command will not write: one line ``<path>: <why>`` (exit 2)."""


def file_kind(mode: int) -> str:
    """What a non-regular file is, for the message."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def partial_path(target: str | Path, suffix: str = PARTIAL) -> Path:
    """``<target><suffix>``: where ``target`` is written before it is renamed into place."""
    target = Path(target)
    return target.with_name(target.name + suffix)


#: The (temporary, target) pairs of the innermost :func:`write_together` block, or None.
_GROUP: list[tuple[Path, Path]] | None = None


@contextmanager
def atomic_write(path: str | Path, suffix: str = PARTIAL) -> Iterator[Path]:
    """Yield the temporary path ``<path><suffix>`` to write; on success rename it onto ``path``
    (``os.replace``: atomic on one file system), on any exception remove it and re-raise. A
    missing parent directory is created. Inside :func:`write_together` the rename waits for
    the end of that block. After SIGINT/SIGTERM (even one swallowed on the way) nothing is
    renamed: ``KeyboardInterrupt``.

    ::

        with atomic_write(target) as tmp:
            with h5py.File(tmp, "w") as f:
                ...
    """
    path = Path(path)
    tmp = partial_path(path, suffix)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        if _GROUP is not None:
            _GROUP.append((tmp, path))
            return
        raise_if_interrupted()
        os.replace(tmp, path)
    except BaseException:
        with signals_deferred():
            tmp.unlink(missing_ok=True)
        raise


@contextmanager
def write_together() -> Iterator[None]:
    """The :func:`atomic_write` calls in the block are committed together at its end (all renamed,
    signals held off meanwhile) or, on any exception or interrupt, all removed."""
    global _GROUP
    outer, _GROUP = _GROUP, []
    group = _GROUP
    try:
        yield
        raise_if_interrupted()
        with signals_deferred():
            for tmp, path in group:
                os.replace(tmp, path)
            group.clear()
    finally:
        _GROUP = outer
        with signals_deferred():
            for tmp, _ in group:
                tmp.unlink(missing_ok=True)


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one file: the same resolved path, or the same inode (a hard link)."""
    a, b = Path(a), Path(b)
    try:
        if a.resolve() == b.resolve():
            return True
    except (OSError, RuntimeError):          # a symlink loop: compare as written
        if os.path.abspath(a) == os.path.abspath(b):
            return True
    try:
        return os.path.samefile(a, b)
    except OSError:                          # one of them does not exist (yet)
        return False


def check_distinct(inputs: list[tuple[str, Path]], outputs: list[tuple[str, Path]]) -> None:
    """Refuse, raising :class:`TargetError`, an output that names the same file as an input or as
    an earlier output (``(label, path)`` pairs, e.g. ``("--out", path)``, ``("the scenario", cfg)``):
    ``<path>: <label> is also <other label>; nothing was written, choose another name``."""
    seen = list(inputs)
    for label, path in outputs:
        for other, q in seen:
            if same_file(path, q):
                raise TargetError(f"{path}: {label} is also {other} (the same file); nothing was written, "
                                  "choose another name" + ("" if q == path else f" ({q})"))
        seen.append((label, path))


def check_target(path: Path, force: bool, what: str, *, directory: str | None = None,
                 replaced_on_success: bool = False,
                 busy: Callable[[Path], BaseException | None] | None = None) -> None:
    """Refuse a target path, raising :class:`TargetError`:

    * a directory, if ``directory`` is given: ``<path>: is a directory, <directory>``;
    * anything else that exists and is not a regular file: ``<path>: exists and is <kind>; <what>``;
    * then ``busy(path)``: an exception it returns is raised (another run holds the target);
    * a file that exists without ``force``: ``<path>: exists; pass --force to overwrite it``, with
      `` (it is replaced only on success)`` when ``replaced_on_success``.
    """
    if directory is not None and path.exists() and path.is_dir():
        raise TargetError(f"{path}: is a directory, {directory}")
    if path.exists() and not path.is_file():
        raise TargetError(f"{path}: exists and is {file_kind(path.stat().st_mode)}; {what}")
    if busy is not None:
        err = busy(path)
        if err is not None:
            raise err
    if path.exists() and not force:
        raise TargetError(f"{path}: exists; pass --force to overwrite it"
                          + (" (it is replaced only on success)" if replaced_on_success else ""))


def check_stdout_distinct(outputs: list[tuple[str, Path]], stream=None) -> None:
    """Refuse, raising :class:`TargetError`, an output that is the file the standard output is
    redirected into (``align design --json --plot F --force > F``: the figure would replace the
    printed JSON, or the JSON the figure). Compared by inode (``st_dev``, ``st_ino``) when the
    standard output (``stream``, default ``sys.stdout``) is a regular file; a terminal or a pipe
    is never an output. ``outputs`` are ``(label, path)`` pairs, as for :func:`check_distinct`."""
    import sys

    stream = sys.stdout if stream is None else stream
    try:
        st = os.fstat(stream.fileno())
    except (AttributeError, OSError, ValueError):   # no file descriptor (captured, closed): nothing to lose
        return
    if not stat.S_ISREG(st.st_mode):
        return
    for label, path in outputs:
        try:
            other = os.stat(path)
        except OSError:                           # not there yet: the redirection made none of it
            continue
        if (other.st_dev, other.st_ino) == (st.st_dev, st.st_ino):
            raise TargetError(f"{path}: {label} is also the standard output (redirected into it); what is printed "
                              "would be lost, nothing was written: choose another name or redirect elsewhere")
