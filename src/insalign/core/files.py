"""Files the commands write: one atomic write and one check of a target path.

* :func:`atomic_write`: the file is written under ``<path><suffix>`` (``.partial``) and renamed
  into place only when the writing finished; on any exception (``KeyboardInterrupt`` too) the
  temporary is removed and the target is left as it was.
* :func:`check_target`: before anything is computed, refuse a target that exists and is not a
  regular file (a directory, a FIFO, a device …) and a regular file without ``--force``.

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

#: The suffix of a file being written.
PARTIAL = ".partial"


class TargetError(ValueError):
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


@contextmanager
def atomic_write(path: str | Path, suffix: str = PARTIAL) -> Iterator[Path]:
    """Yield the temporary path ``<path><suffix>`` to write; on success rename it onto ``path``
    (``os.replace``: atomic on one file system), on any exception remove it and re-raise.

    ::

        with atomic_write(target) as tmp:
            with h5py.File(tmp, "w") as f:
                ...
    """
    tmp = partial_path(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
