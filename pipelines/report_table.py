"""The report's tables: the :class:`Table` the templates lay out, and :func:`fmt` for its cells
(used by :mod:`pipelines.report` and :mod:`pipelines.report_measured`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def fmt(v, kind: str = "g") -> str:
    """A number for a table (blank for NaN/None)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, str):
        return v
    if kind == "int":
        return f"{int(v)}"
    if kind == "s":
        return f"{v:.3g} s"
    return f"{v:.4g}"



@dataclass
class Table:
    """A table for the templates: header, rows of cell strings, text (left aligned) columns, and
    a note on rows left out."""

    header: list[str]
    rows: list[list[str]]
    text_cols: set[int] = field(default_factory=set)
    more: str = ""

    def head(self, n: int, where: str) -> Table:
        if len(self.rows) <= n:
            return self
        return Table(self.header, self.rows[:n], self.text_cols,
                     f"... {len(self.rows) - n} more rows in {where}.")
