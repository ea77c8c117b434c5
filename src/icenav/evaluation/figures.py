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


def altitude_figure(series: dict[str, tuple[np.ndarray, np.ndarray]], path: str | Path, title: str = "") -> Path:
    """The altitude to the ice over the dive: one line per source, the first (the one the odometry
    used) drawn on top of the others (the altimeter's, when there is one, in grey)."""
    fig, ax = pyplot().subplots(figsize=(9, 3.2))
    t0 = min(float(np.min(t)) for t, _ in series.values() if len(t) > 1) if any(len(t) > 1 for t, _ in series.values()) else 0.0
    for k, (name, (t, v)) in enumerate(series.items()):
        t, v = np.asarray(t, float), np.asarray(v, float)
        style = dict(lw=1.4, zorder=3, color="C0") if k == 0 else dict(lw=0.8, zorder=2, color="0.6")
        if len(t) == 1:  # a fixed altitude
            ax.axhline(v[0], label=name, ls="--", **style)
        else:
            ax.plot(t - t0, v, label=name, **style)
    ax.set_xlabel("time (s from the start)")
    ax.set_ylabel("altitude below the ice (m)")
    ax.invert_yaxis()  # the ice on top
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=len(series), fontsize=8, frameon=False)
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


def loops_figure(trajectory: Trajectory, loops: list, path: str | Path, title: str = "",
                 truth: Trajectory | None = None) -> Path:
    """Plan view of ``trajectory`` (relative to its first pose) with each loop closure drawn between
    the places of its two frames (valid ones solid, rejected ones dashed grey; ``loops`` are Motions),
    beside the same zoomed on the loops' ends (a revisit is metres apart on a mission of hundreds).
    A loop whose ends fall outside the trajectory is left out."""
    fig, axes = pyplot().subplots(1, 2, figsize=(12, 5.5))
    xy, _ = _relative(trajectory)
    txy = _relative(truth)[0] if truth is not None and len(truth) >= 2 else None
    T0i = se3_inverse(trajectory.poses[0])
    ends = []
    for m in sorted(loops, key=lambda m: m.t1):
        P0, P1 = trajectory.at(m.t0), trajectory.at(m.t1)
        if P0 is not None and P1 is not None:
            ends.append(((T0i @ P0)[:2, 3], (T0i @ P1)[:2, 3], bool(m.valid)))
    for ax in axes:
        if txy is not None:
            ax.plot(txy[:, 1], txy[:, 0], label="truth", **_STYLE["truth"], alpha=0.5)
        ax.plot(xy[:, 1], xy[:, 0], label="trajectory", color="tab:red", lw=1.2)
        labelled = set()
        for k, (a, b, ok) in enumerate(ends):
            style = (dict(color="tab:green", lw=2.0, marker="o", ms=5) if ok
                     else dict(color="0.5", lw=1.0, ls="--", marker="x", ms=5))
            name = "loop" if ok else "rejected candidate"
            ax.plot([a[1], b[1]], [a[0], b[0]], label=None if name in labelled else name, **style)
            labelled.add(name)
            ax.annotate(str(k + 1), (b[1], b[0]), textcoords="offset points", xytext=(4, 4), fontsize=7)
        ax.set_xlabel("east from start (m)")
        ax.set_ylabel("north from start (m)")
        ax.grid(alpha=0.3)
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].legend(loc="best", fontsize=8)
    if ends:
        pts = np.array([p for a, b, _ in ends for p in (a, b)])
        lo, hi = pts.min(axis=0) - 3.0, pts.max(axis=0) + 3.0
        c, half = (lo + hi) / 2, max(hi - lo) / 2
        axes[1].set_xlim(c[1] - half, c[1] + half)
        axes[1].set_ylim(c[0] - half, c[0] + half)
        axes[1].set_aspect("equal", adjustable="box")
        axes[1].set_title("zoomed on the loops' ends", fontsize=9)
    n_ok = sum(ok for *_, ok in ends)
    fig.suptitle(title or f"loop closures: {n_ok} valid, {len(ends) - n_ok} rejected", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)
