"""Figures people look at instead of reading tables: trajectories against the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.geometry import matrix_to_euler_zyx, se3_inverse
from ..core.types import Trajectory

_STYLE = {"truth": dict(color="k", lw=2.0, ls="-"), "fused": dict(color="tab:red", lw=1.6),
          "sonar": dict(color="tab:blue", lw=1.0, ls="--"), "camera": dict(color="tab:green", lw=1.0, ls="-."),
          "fused covariance": dict(color="tab:purple", lw=1.4)}


def _relative(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    T0i = se3_inverse(traj.poses[0])
    rel = [T0i @ T for T in traj.poses]
    xy = np.array([[T[0, 3], T[1, 3]] for T in rel])
    yaw = np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in rel])
    return xy, yaw


def trajectory_figure(trajectories: dict[str, Trajectory], path: str | Path, title: str = "") -> Path:
    """Plan view (north up, east right) and yaw over time, each trajectory relative to its first pose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ay) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.2, 1]})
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
