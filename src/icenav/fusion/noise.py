"""Inlier-driven variances of the dissertation (eq. 48, Tables 24-25) and per-pair covariances.

Pure functions, no GTSAM.  Variances are in m^2 (translation) and rad^2 (rotation), isotropic per
group, as in the dissertation.  ``K = 1 - n / T_inliers`` (eq. 48); the "not below" floors follow
``reference/TABLES.md`` (they are what make Table 25's ranges hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Table 25
SONAR_T_MAX, SONAR_T_MIN = 0.01, 1e-4
SONAR_R_MAX, SONAR_R_MIN = 0.001, 1e-5
CAMERA_T_MAX, CAMERA_T_MIN = 1.0, 1e-4  # camera-only translation, before the geometric mean
CAMERA_R_MAX, CAMERA_R_MIN = 0.001, 1e-5
T_INLIERS = 200


def multiplier(inliers: int, t_inliers: int = T_INLIERS) -> float:
    """Eq. 48: ``K = 1 - n / T`` for 0 <= n < T; 0 from T on."""
    if t_inliers <= 0:
        raise ValueError("t_inliers must be > 0")
    n = max(0, int(inliers))
    return max(0.0, 1.0 - n / t_inliers)


def _linear(inliers: int, vmax: float, vmin: float, t_inliers: int) -> float:
    if inliers <= 0:
        return vmax
    if inliers >= t_inliers:
        return vmin
    return max(vmin, vmax * multiplier(inliers, t_inliers))


@dataclass(frozen=True)
class SonarVariance:
    translation: float
    rotation: float


@dataclass(frozen=True)
class CameraVariance:
    translation_only: float  # the camera's own translation variance (Table 24, before the mean)
    translation: float  # what goes into the graph
    rotation: float


def sonar_variance(inliers: int, t_inliers: int = T_INLIERS) -> SonarVariance:
    """Table 24, sonar rows."""
    return SonarVariance(_linear(inliers, SONAR_T_MAX, SONAR_T_MIN, t_inliers),
                         _linear(inliers, SONAR_R_MAX, SONAR_R_MIN, t_inliers))


def camera_variance(inliers: int, sonar_translation: float | None, t_inliers: int = T_INLIERS) -> CameraVariance:
    """Table 24, camera rows.  With ``sonar_translation`` (the scale came from the sonar, eq. 45-47) the
    graph's translation variance is the geometric mean ``sqrt(sigma2_son,t * sigma2_cam,t)``; with None
    (the camera measured its own metric scale) it is the camera's own."""
    own = _linear(inliers, CAMERA_T_MAX, CAMERA_T_MIN, t_inliers)
    graph = own if sonar_translation is None else math.sqrt(sonar_translation * own)
    return CameraVariance(own, graph, _linear(inliers, CAMERA_R_MAX, CAMERA_R_MIN, t_inliers))


def fused_variance(a: float, b: float) -> float:
    """Eq. 49: two independent measurements of one quantity."""
    return a * b / (a + b)
