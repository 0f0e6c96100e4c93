"""Numeric tables as CSV: the one writer of the core's tables (NDFs, masking curves, G2).

Every value is written with ``repr(float(v))``, so a table reads back to the same floats.
"""

from __future__ import annotations

import csv
import io
import os
from typing import Iterable, Sequence


def write_csv(columns: Sequence[str], rows: Iterable[Sequence[float]], path_or_buf=None) -> str | None:
    """Write ``columns`` then ``rows`` to ``path_or_buf`` (a path or a text stream); return the text
    when ``path_or_buf`` is None."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([repr(float(v)) for v in row])
    if path_or_buf is None:
        return buf.getvalue()
    if isinstance(path_or_buf, (str, os.PathLike)):
        with open(path_or_buf, "w", encoding="utf-8") as f:
            f.write(buf.getvalue())
    else:
        path_or_buf.write(buf.getvalue())
    return None
