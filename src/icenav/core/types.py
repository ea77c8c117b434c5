"""Shared data types: Frame, Motion, Trajectory.

Plain containers over numpy arrays, no I/O.  Poses are ``T_world_body`` 4x4 matrices (NED/FRD).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import matrix_to_quat, quat_to_matrix, se3_inverse

#: Axis order of a Motion's mask and covariance: translation then rotation (about body x, y, z).
MOTION_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
#: x, y and yaw: what a forward-looking sonar measures, and a camera's whole-frame alignment on faint ice
PLANAR_AXES = np.array([True, True, False, False, False, True])
SONAR_AXES = PLANAR_AXES
ALL_AXES = np.ones(6, dtype=bool)


@dataclass
class Frame:
    """One sensor sample: an image (camera BGR/gray or sonar polar) and its timestamp."""

    sensor: str
    index: int
    t: float
    image: np.ndarray | None = None


@dataclass
class Motion:
    """Relative motion from the body at ``t0`` to the body at ``t1``, expressed in the body at ``t0``.

    ``T`` is ``T_body0_body1``.  ``axes`` says which of (x, y, z, roll, pitch, yaw) were measured;
    ``covariance`` is 6x6 in that order.  A rejected estimate keeps ``valid=False`` and a ``reason``.
    """

    t0: float
    t1: float
    T: np.ndarray = field(default_factory=lambda: np.eye(4))
    axes: np.ndarray = field(default_factory=lambda: ALL_AXES.copy())
    scale_known: bool = True
    inliers: int = 0
    covariance: np.ndarray | None = None
    valid: bool = True
    reason: str = ""
    #: estimator-specific diagnostics (tracked features, residual, chosen model, ...)
    extra: dict = field(default_factory=dict)

    @classmethod
    def rejected(cls, t0: float, t1: float, reason: str, **kw) -> "Motion":
        return cls(t0=t0, t1=t1, valid=False, reason=reason, **kw)


class Trajectory:
    """Timestamped poses ``T_world_body``: ``stamps`` (N,) float64 and ``poses`` (N, 4, 4)."""

    def __init__(self, stamps, poses):
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(stamps) != len(poses):
            raise ValueError(f"{len(stamps)} stamps but {len(poses)} poses")
        self.stamps = stamps
        self.poses = poses

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    @property
    def quaternions(self) -> np.ndarray:
        """(N, 4) quaternions (qx, qy, qz, qw)."""
        return np.array([matrix_to_quat(T[:3, :3]) for T in self.poses]).reshape(-1, 4)

    @classmethod
    def from_tum_array(cls, rows: np.ndarray) -> "Trajectory":
        rows = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
        poses = np.repeat(np.eye(4)[None], len(rows), axis=0)
        for i, r in enumerate(rows):
            poses[i, :3, :3] = quat_to_matrix(r[4:8])
            poses[i, :3, 3] = r[1:4]
        return cls(rows[:, 0], poses)

    def to_tum_array(self) -> np.ndarray:
        return np.column_stack([self.stamps, self.positions, self.quaternions])

    def path_length(self) -> float:
        """Distance travelled (sum of the position increments), metres."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def relative(self, i: int, j: int) -> np.ndarray:
        """``T_body_i_body_j``."""
        return se3_inverse(self.poses[i]) @ self.poses[j]

    def at(self, t: float, max_gap: float = np.inf) -> np.ndarray | None:
        """Pose at time ``t``: positions linear, rotations by slerp between the neighbouring poses.
        None outside the stamps or where the neighbours are more than ``max_gap`` s apart."""
        s = self.stamps
        if len(s) == 0 or t < s[0] or t > s[-1]:
            return None
        j = int(np.searchsorted(s, t))
        if j < len(s) and s[j] == t:
            return self.poses[j].copy()
        i = j - 1
        if s[j] - s[i] > max_gap:
            return None
        a = (t - s[i]) / (s[j] - s[i])
        q0, q1 = matrix_to_quat(self.poses[i][:3, :3]), matrix_to_quat(self.poses[j][:3, :3])
        if q0 @ q1 < 0:
            q1 = -q1
        d = float(np.clip(q0 @ q1, -1.0, 1.0))
        th = np.arccos(d)
        q = (1 - a) * q0 + a * q1 if th < 1e-6 else (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(q)
        T[:3, 3] = (1 - a) * self.poses[i][:3, 3] + a * self.poses[j][:3, 3]
        return T


@dataclass
class Detection:
    """A candidate anomaly in one camera frame, in pixels.

    ``bbox`` is ``(x, y, w, h)``; ``outline`` an (N, 2) pixel polygon around it (the component's convex
    hull, or the box); ``area`` the pixels it covers; ``evidence`` which cues found it (``hue``,
    ``bright``, ``dark``, ``features``) for the fused detector.
    """

    detector: str
    bbox: tuple[int, int, int, int]
    centroid: tuple[float, float]
    area: float
    outline: np.ndarray
    score: float = 1.0
    evidence: tuple[str, ...] = ()
