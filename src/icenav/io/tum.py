"""TUM trajectory files: ``t tx ty tz qx qy qz qw``, single spaces, one pose per line.

Stamps are written with 9 decimals (evo reads files strictly: 8 fields, single spaces, no trailing
space).  Reading is as strict, and every problem names the file and the line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import FileFormatError
from ..core.types import Trajectory
from .files import atomic_write_text


def format_tum(traj: Trajectory) -> str:
    rows = traj.to_tum_array()
    return "".join(
        f"{r[0]:.9f} {r[1]:.9f} {r[2]:.9f} {r[3]:.9f} {r[4]:.9f} {r[5]:.9f} {r[6]:.9f} {r[7]:.9f}\n" for r in rows
    )


def write_tum(path: str | Path, traj: Trajectory) -> None:
    atomic_write_text(path, format_tum(traj))


def read_tum(path: str | Path, require_increasing: bool = True) -> Trajectory:
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "missing file")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split(" ")
        if len(fields) != 8:
            raise FileFormatError(path, f"line {n}: expected 8 space-separated fields, got {len(line.split())}")
        try:
            vals = [float(v) for v in fields]
        except ValueError:
            raise FileFormatError(path, f"line {n}: not a number") from None
        if not np.all(np.isfinite(vals)):
            raise FileFormatError(path, f"line {n}: NaN or infinite value")
        q = np.array(vals[4:8])
        if abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise FileFormatError(path, f"line {n}: quaternion is not unit length ({np.linalg.norm(q):.6f})")
        rows.append(vals)
    if not rows:
        raise FileFormatError(path, "no poses")
    arr = np.array(rows)
    if require_increasing:
        bad = np.flatnonzero(np.diff(arr[:, 0]) <= 0)
        if bad.size:
            raise FileFormatError(path, f"timestamps not increasing at pose {bad[0] + 2}")
    return Trajectory.from_tum_array(arr)
