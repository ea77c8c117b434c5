"""CSV tables with a header row: writing, and strict reading of numeric time series."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..core.errors import FileFormatError
from .files import atomic_write_text


def format_value(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.9f}".rstrip("0").rstrip(".") if np.isfinite(v) else str(float(v))
    if isinstance(v, (list, tuple)):
        return " ".join(format_value(x) for x in v)
    return str(v)


def number_or_dash(v, nd: int = 3) -> str:
    """``v`` with ``nd`` decimals for a table a person reads; "-" for None or a non-finite number."""
    return "-" if v is None or (isinstance(v, (float, np.floating)) and not np.isfinite(v)) else f"{v:.{nd}f}"


def write_csv(path: str | Path, header: list[str], rows) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([format_value(v) for v in r])
    atomic_write_text(path, buf.getvalue())


def read_csv(path: str | Path) -> tuple[list[str], list[list[str]]]:
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "missing file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"unreadable ({e})") from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise FileFormatError(path, "empty file (expected a header row)")
    return [h.strip() for h in rows[0]], rows[1:]


def read_series(path: str | Path, columns: list[str], time_column: str = "t") -> dict[str, np.ndarray]:
    """Numeric columns of a CSV; the time column must be strictly increasing; no NaN anywhere."""
    path = Path(path)
    header, rows = read_csv(path)
    missing = [c for c in columns if c not in header]
    if missing:
        raise FileFormatError(path, f"missing column(s) {', '.join(missing)} (header: {','.join(header)})")
    idx = [header.index(c) for c in columns]
    data = np.empty((len(rows), len(columns)))
    for n, r in enumerate(rows):
        if len(r) != len(header):
            raise FileFormatError(path, f"row {n + 2}: {len(r)} fields, header has {len(header)}")
        try:
            data[n] = [float(r[i]) for i in idx]
        except ValueError:
            raise FileFormatError(path, f"row {n + 2}: not a number") from None
    if not np.all(np.isfinite(data)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(data), axis=1))[0])
        raise FileFormatError(path, f"row {bad + 2}: NaN or infinite value")
    out = {c: data[:, k] for k, c in enumerate(columns)}
    if time_column in out and len(rows) > 1:
        bad = np.flatnonzero(np.diff(out[time_column]) <= 0)
        if bad.size:
            raise FileFormatError(path, f"row {bad[0] + 3}: timestamps not increasing")
    return out
