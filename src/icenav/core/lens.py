"""Camera intrinsics and lens distortion (numpy, the per-point loops compiled by numba).

Two models, as OpenCV defines them (dissertation eq. 5-8 for the first):

- ``radtan``: pinhole with radial (k1, k2, k3) and tangential (p1, p2) distortion, coefficients in
  OpenCV's order ``(k1, k2, p1, p2, k3)``.
- ``fisheye``: equidistant Kannala-Brandt ``theta_d = theta (1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8)``,
  coefficients ``(k1, k2, k3, k4)`` (OpenCV's ``cv2.fisheye``), for dome ports.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

MODELS = ("radtan", "fisheye")


@dataclass
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "radtan"
    dist: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"unknown distortion model {self.model!r}; expected one of {MODELS}")
        n = 5 if self.model == "radtan" else 4
        d = tuple(float(v) for v in self.dist)
        self.dist = (d + (0.0,) * n)[:n]

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, model: str = "radtan", dist=None) -> "CameraIntrinsics":
        fx = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
        return cls(width, height, fx, fx, (width - 1) / 2, (height - 1) / 2, model,
                   tuple(dist) if dist is not None else (0.0,) * 5)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    # --- distortion of normalised coordinates ---------------------------------------------------
    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        xd, yd = _distort(np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel(), self._coefficients, self.model == "fisheye")
        return xd.reshape(x.shape), yd.reshape(y.shape)

    def undistort(self, xd: np.ndarray, yd: np.ndarray, iterations: int = 30, tol: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`distort` by fixed-point iteration (Newton-free, as OpenCV does), stopped
        early once no point moves by more than ``tol`` (> 0; normalised units) in an iteration.  Each
        iteration gains a factor ~5 on the simulator's lens; 1e-15 stops after ~20."""
        xd, yd = np.broadcast_arrays(np.asarray(xd, float), np.asarray(yd, float))
        x, y = _undistort(np.ascontiguousarray(xd).ravel(), np.ascontiguousarray(yd).ravel(), self._coefficients,
                          self.model == "fisheye", int(iterations), float(tol))
        return x.reshape(xd.shape), y.reshape(yd.shape)

    @property
    def _coefficients(self) -> np.ndarray:
        return np.array(self.dist, float)

    # --- pixels ---------------------------------------------------------------------------------
    def project(self, P: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixel coordinates of (N, 3) points in the camera frame (z > 0)."""
        P = np.asarray(P, dtype=float).reshape(-1, 3)
        x, y = P[:, 0] / P[:, 2], P[:, 1] / P[:, 2]
        xd, yd = self.distort(x, y)
        return np.column_stack([self.fx * xd + self.cx, self.fy * yd + self.cy])

    def pixel_rays(self, u: np.ndarray | None = None, v: np.ndarray | None = None) -> np.ndarray:
        """Unit rays (..., 3) in the camera frame through distorted pixel coordinates (default: every
        pixel centre, shape (H, W, 3))."""
        if u is None:
            v, u = np.mgrid[0:self.height, 0:self.width].astype(float)
        xd = (np.asarray(u, float) - self.cx) / self.fx
        yd = (np.asarray(v, float) - self.cy) / self.fy
        x, y = self.undistort(xd, yd)
        r = np.stack([x, y, np.ones_like(x)], axis=-1)
        return r / np.linalg.norm(r, axis=-1, keepdims=True)

    def to_dict(self) -> dict:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K": [[float(v) for v in row] for row in self.K],
            "distortion_model": self.model,
            "distortion": [float(v) for v in self.dist],
        }

    @classmethod
    def from_dict(cls, d: dict) -> "CameraIntrinsics":
        K = np.asarray(d["K"], dtype=float).reshape(3, 3)
        return cls(int(d["width"]), int(d["height"]), K[0, 0], K[1, 1], K[0, 2], K[1, 2],
                   d.get("distortion_model", "radtan"), tuple(d.get("distortion", ())))


# --- compiled kernels (numba: one formula per model, a loop over the points, no temporaries) -------
@njit(cache=True, nogil=True)
def _distort_point(x, y, c, fisheye):
    if not fisheye:
        k1, k2, p1, p2, k3 = c[0], c[1], c[2], c[3], c[4]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    k1, k2, k3, k4 = c[0], c[1], c[2], c[3]
    r = np.hypot(x, y)
    th = np.arctan(r)
    t2 = th * th
    thd = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    s = thd / max(r, 1e-12) if r > 1e-12 else 1.0
    return x * s, y * s


@njit(cache=True, nogil=True)
def _distort(x, y, c, fisheye):
    xd, yd = np.empty_like(x), np.empty_like(y)
    for i in range(x.size):
        xd[i], yd[i] = _distort_point(x[i], y[i], c, fisheye)
    return xd, yd


@njit(cache=True, nogil=True)
def _undistort(xd, yd, c, fisheye, iterations, tol):
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        worst = 0.0
        for i in range(x.size):
            dx, dy = _distort_point(x[i], y[i], c, fisheye)
            ux, uy = xd[i] - dx, yd[i] - dy
            x[i] += ux
            y[i] += uy
            worst = max(worst, abs(ux), abs(uy))
        if tol > 0 and x.size and worst <= tol:
            break
    return x, y
