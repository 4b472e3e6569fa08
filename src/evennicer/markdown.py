"""Markdown tables, the one formatter of every table the package prints or writes
(``report.md``, the bench tables, the demo). A shared foundation beside ``errors`` and ``runs``:
any layer may import it."""

from __future__ import annotations

from collections.abc import Sequence


def fmt(x: float | None, nd: int = 2) -> str:
    """A number with ``nd`` decimals, ``-`` for None."""
    return "-" if x is None else f"{x:.{nd}f}"


def markdown_table(table: Sequence[Sequence[object]]) -> str:
    """Rows of cells, the first the header, -> a Markdown table (lines joined by newlines, no
    trailing newline)."""
    head, *body = table
    lines = ["| " + " | ".join(map(str, head)) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in body]
    return "\n".join(lines)
