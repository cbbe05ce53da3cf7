"""The text of REPORT.md's tables: numbers as the report prints them, and Markdown tables."""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd


def num(value: object) -> str:
    if isinstance(value, float):
        if pd.isna(value):
            return ""
        if value.is_integer():
            return str(int(value))
        return f"{value:.4g}"
    return str(value)


def ms(value: float) -> str:
    return "" if pd.isna(value) else f"{value:.4g}"


def markdown_table(header: Sequence[str], body: Sequence[Sequence[object]]) -> str:
    """A Markdown table; a cell's own ``|`` (a device called "A|B") is escaped, so it stays
    one cell, and a line break in it becomes a space."""

    def cell(v: object) -> str:
        text = num(v) if not isinstance(v, str) else v
        return text.replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in body]
    return "\n".join(lines)
