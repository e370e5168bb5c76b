"""The errors a user can cause: one hierarchy, each class carrying the console script's exit code.

Every library module raises a subclass of :class:`InsalignError` for what the user can fix (a
scenario, an option, a file, a log); the CLI prints its message as one line, ``error: <what>:
<why>``, and exits with its :attr:`~InsalignError.exit_code`. Anything else is a bug and keeps
its traceback. The classes subclass ``ValueError`` too, as their owners' errors always did.
"""

from __future__ import annotations


class InsalignError(Exception):
    """An error the user can act on: its message is one line ``<what>: <why>``."""

    #: exit code of the ``align`` console script
    exit_code: int = 2


class BadInputError(InsalignError, ValueError):
    """Bad input — a scenario, an option, a path, a file's content — that the command refuses
    before touching any existing file (exit 2)."""


class NoUsableRunError(InsalignError):
    """A run finished but every realisation failed numerically: nothing was written (exit 3)."""

    exit_code = 3
