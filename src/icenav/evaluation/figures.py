"""Figures people look at instead of reading tables: trajectories against the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.geometry import matrix_to_euler_zyx, se3_inverse
from ..core.types import Trajectory

_STYLE = {"truth": dict(color="k", lw=2.0, ls="-"), "fused": dict(color="tab:red", lw=1.6),
          "sonar": dict(color="tab:blue", lw=1.0, ls="--"), "camera": dict(color="tab:green", lw=1.0, ls="-."),
          "fused covariance": dict(color="tab:purple", lw=1.4)}


def pyplot():
    """matplotlib's pyplot on the Agg backend (no screen needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save through a temporary name (a crash never leaves a half-written PNG) and close the figure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial" + path.suffix)
    fig.savefig(tmp, dpi=dpi)
    pyplot().close(fig)
    tmp.replace(path)
    return path


def _relative(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    T0i = se3_inverse(traj.poses[0])
    rel = [T0i @ T for T in traj.poses]
    xy = np.array([[T[0, 3], T[1, 3]] for T in rel])
    yaw = np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in rel])
    return xy, yaw


def trajectory_figure(trajectories: dict[str, Trajectory], path: str | Path, title: str = "") -> Path:
    """Plan view (north up, east right) and yaw over time, each trajectory relative to its first pose."""
    fig, (ax, ay) = pyplot().subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.2, 1]})
    for name, tr in trajectories.items():
        if tr is None or len(tr) < 2:
            continue
        xy, yaw = _relative(tr)
        st = _STYLE.get(name, _STYLE.get(name.split(" ")[0], {}))
        ax.plot(xy[:, 1], xy[:, 0], label=name, **st)
        ay.plot(tr.stamps - tr.stamps[0], np.degrees(yaw), label=name, **st)
    ax.set_xlabel("east from start (m)")
    ax.set_ylabel("north from start (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ay.set_xlabel("time (s)")
    ay.set_ylabel("yaw from start (deg)")
    ay.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def error_figure(series: dict[str, dict], path: str | Path, title: str = "") -> Path:
    """Position error (evo APE, horizontal) against the distance travelled, one line per trajectory."""
    fig, ax = pyplot().subplots(figsize=(9, 4))
    for name, sr in series.items():
        st = _STYLE.get(name, _STYLE.get(_kind(name), {}))
        ax.plot(sr["distance"], sr["error"], label=name, **{k: v for k, v in st.items() if k != "lw"}, lw=1.2)
    ax.set_xlabel("distance travelled (m, truth)")
    ax.set_ylabel("position error (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def _kind(name: str) -> str:
    return "fused" if name == "fused" else ("sonar" if name.startswith(("fls", "sonar")) else "camera")


def _stretches(flag: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``flag`` is True."""
    d = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def odometry_figure(tables: dict[str, list], path: str | Path) -> Path:
    """Inlier count of each frame pair over time, one panel per odometry table, rejected pairs marked
    (red band) so the stretches where a sensor was blind stand out."""
    n = max(1, len(tables))
    fig, axes = pyplot().subplots(n, 1, figsize=(10, 2.4 * n), sharex=True, squeeze=False)
    t_ref = min((ms[0].t0 for ms in tables.values() if ms), default=0.0)
    for ax, (name, ms) in zip(axes[:, 0], tables.items()):
        if not ms:
            continue
        t = np.array([m.t1 for m in ms]) - t_ref
        inl = np.array([m.inliers for m in ms], float)
        ok = np.array([m.valid for m in ms])
        ax.plot(t[ok], inl[ok], ".", ms=2, color=_STYLE.get(_kind(name), {}).get("color", "k"), label="accepted")
        ax.plot(t[~ok], inl[~ok], "x", ms=3, color="tab:red", label=f"rejected ({(~ok).sum()})")
        t0 = np.array([m.t0 for m in ms]) - t_ref
        for a, b in _stretches(~ok):
            ax.axvspan(t0[a], t[b - 1], color="tab:red", alpha=0.15, lw=0)
        ax.set_ylabel(f"{name}\ninliers")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    return save_figure(fig, path)
