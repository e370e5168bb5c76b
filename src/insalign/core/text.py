"""Small text helpers shared by every layer (no I/O, no formatting of physical values)."""

from __future__ import annotations


def plural(n, word: str, words: str | None = None) -> str:
    """``1 run``, ``6 runs``; ``words`` for another plural (``worker processes``).

    ``n`` is shown with ``str`` and compared with 1, so a traced number of the report
    (:class:`insalign.report.render.Num`, whose ``str`` registers the value shown) works too.
    """
    return f"{n} {word if n == 1 else (words or word + 's')}"
