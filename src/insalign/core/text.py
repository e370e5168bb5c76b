"""Small text helpers shared by every layer (no I/O, no formatting of physical values): plurals,
tables, byte counts."""

from __future__ import annotations


def plural(n, word: str, words: str | None = None) -> str:
    """``1 run``, ``6 runs``; ``words`` for another plural (``worker processes``).

    ``n`` is shown with ``str`` and compared with 1, so a traced number of the report
    (:class:`insalign.report.render.Num`, whose ``str`` registers the value shown) works too.
    """
    return f"{n} {word if n == 1 else (words or word + 's')}"


def print_table(table, console=None) -> None:
    """Print a rich table at its natural width when the console is narrower (a pipe is 80
    columns): rich would otherwise cut a number to ``7.87e-…`` or wrap a title mid-phrase."""
    from rich.console import Console

    console = console or Console()
    width = console.measure(table).maximum
    if width > console.width:
        console = Console(width=width, file=console.file)
    title = table.title
    if isinstance(title, str) and len(title) > min(width, console.width):   # a line of its own, not wrapped
        table.title = None
        console.print(title, style="italic", markup=False, highlight=False, soft_wrap=True)
    console.print(table)


def human_bytes(n: float) -> str:
    """``n`` bytes as ``12.3 MB`` (decimal units, as ``df -H``)."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError  # pragma: no cover
