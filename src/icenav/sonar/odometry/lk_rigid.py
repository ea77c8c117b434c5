"""``lk-rigid``: the dissertation's sonar odometry (chapter 7, Figure 90), with the gates it lacked.

Gaussian smoothing, up to 1000 Shi-Tomasi features on a masked fan (the fan border, the near-field
ringing and the water without returns attract none), Bouguet's pyramidal Lucas-Kanade with a
forward-backward check, each track mapped to the ice plane with the altitude (this removes the
foreshortening of slant ranges, Figure 90's last step), then a weighted least-squares rigid motion
solved by SVD (eq. 28-37) inside RANSAC.  The pair is rejected, with the reason, when too few
features or inliers remain or the inliers' residual spread is high (section 7.3.5 used the spread
of the flow for this).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from ...core.types import SONAR_AXES, Motion
from ..geometry import SonarGeometry, polar_to_ground
from ..rigid import ransac_rigid
from .base import body_motion, register


@dataclass
class LKRigidParams:
    blur_sigma: float = 0.5  # light: speckle is the texture LK tracks (swept: 0.5-0.8 best, 2.0 doubles the yaw error)
    flatten_sigma: float = 6.0  # px; 0 keeps the raw brightness envelope
    max_features: int = 1000
    quality: float = 0.005
    min_distance: int = 4
    block_size: int = 7
    win: int = 15
    levels: int = 3
    fb_max: float = 0.7  # px, forward-backward disagreement allowed
    near_skip: float = 0.6  # m beyond the first bin where near-field ringing lives
    edge_beams: int = 4  # beams at each fan border left out
    signal_min: float = 4.0  # counts: features only where the ice returns
    ransac_threshold: float = 0.04  # m on the ice plane
    ransac_iterations: int = 300
    min_features: int = 30
    min_inliers: int = 20
    min_inlier_ratio: float = 0.25
    max_residual: float = 0.025  # m, weighted rms of the inliers


@register("lk-rigid")
class LKRigid:
    name = "lk-rigid"

    def __init__(self, geometry: SonarGeometry, **params):
        self.g = geometry
        self.p = LKRigidParams(**params)
        g, p = geometry, self.p
        static = np.zeros((g.n_bins, g.n_beams), np.uint8)
        # near-field ringing: the first metres, or a tenth of a short window
        first = int(np.searchsorted(g.ranges, g.ranges[0] + min(p.near_skip, 0.1 * (g.ranges[-1] - g.ranges[0]))))
        static[first:, p.edge_beams:g.n_beams - p.edge_beams] = 255
        self.static_mask = static
        self._cache: OrderedDict = OrderedDict()
        self._rng = np.random.default_rng(0)

    def _prep(self, img: np.ndarray, t: float):
        # cache by time stamp and a sample of the pixels: each frame is prepared once in a sequence
        key = (t, img.shape, hash(img[::13, ::7].tobytes()))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.dtype != np.uint8:
            img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
        blur = cv2.GaussianBlur(img, (0, 0), self.p.blur_sigma)
        signal = (blur >= self.p.signal_min).astype(np.uint8) * 255
        if self.p.flatten_sigma > 0:
            # divide out the sensor-fixed brightness envelope (elevation beam pattern, incidence, TVG):
            # it does not move with the ice and would pull the tracks toward zero motion
            f = blur.astype(np.float32)
            env = cv2.GaussianBlur(f, (0, 0), self.p.flatten_sigma) + 2.0
            blur = cv2.convertScaleAbs(f / env, alpha=80.0)
        mask = cv2.erode(cv2.bitwise_and(signal, self.static_mask), np.ones((5, 5), np.uint8))
        pts = cv2.goodFeaturesToTrack(blur, self.p.max_features, self.p.quality, self.p.min_distance,
                                      mask=mask, blockSize=self.p.block_size)
        pts = np.empty((0, 1, 2), np.float32) if pts is None else pts.astype(np.float32)
        out = (blur, mask, pts)
        self._cache[key] = out
        while len(self._cache) > 3:
            self._cache.popitem(last=False)
        return out

    def estimate(self, img0, img1, t0: float, t1: float, altitude: float) -> Motion:
        p, g = self.p, self.g
        rej = lambda why, n=0: Motion.rejected(t0, t1, why, axes=SONAR_AXES.copy(), inliers=n)  # noqa: E731
        if img0 is None or img1 is None or img0.shape != img1.shape or img0.shape[:2] != (g.n_bins, g.n_beams):
            return rej("frame missing or of the wrong size")
        if not np.isfinite(altitude) or altitude <= 0:
            return rej("no altitude to the ice")
        b0, m0, pts0 = self._prep(img0, t0)
        b1, m1, _ = self._prep(img1, t1)
        if len(pts0) < p.min_features:
            return rej(f"too few features ({len(pts0)}): no ice returns in view?", len(pts0))
        lk = dict(winSize=(p.win, p.win), maxLevel=p.levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        pts1, st1, err = cv2.calcOpticalFlowPyrLK(b0, b1, pts0, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(b1, b0, pts1, pts0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        a0, a1 = pts0.reshape(-1, 2), pts1.reshape(-1, 2)
        fb = np.linalg.norm(back.reshape(-1, 2) - a0, axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < p.fb_max)
        inside = (a1[:, 0] >= 0) & (a1[:, 0] <= g.n_beams - 1) & (a1[:, 1] >= 0) & (a1[:, 1] <= g.n_bins - 1)
        ok &= inside
        if ok.any():
            c, r = np.round(a1[ok, 0]).astype(int), np.round(a1[ok, 1]).astype(int)
            ok[np.flatnonzero(ok)] = m1[r, c] > 0  # tracked onto ice returns of the second frame
        n_tracked = int(ok.sum())
        if n_tracked < p.min_features:
            return rej(f"too few tracks ({n_tracked} of {len(a0)})", n_tracked)
        q0, v0 = polar_to_ground(g, a0[ok, 1], a0[ok, 0], altitude)
        q1, v1 = polar_to_ground(g, a1[ok, 1], a1[ok, 0], altitude)
        good = v0 & v1
        q0, q1 = q0[good], q1[good]
        w = 1.0 / (1.0 + (fb[ok][good] / 0.3) ** 2) / (1.0 + (err.ravel()[ok][good] / 12.0) ** 2)
        if len(q0) < p.min_inliers:
            return rej(f"too few tracks on the ice plane ({len(q0)})", len(q0))
        R, t, inl = ransac_rigid(q0, q1, p.ransac_threshold, p.ransac_iterations, self._rng, w)
        n_in = int(inl.sum())
        if n_in < p.min_inliers:
            return rej(f"too few inliers ({n_in} of {len(q0)})", n_in)
        if n_in < p.min_inlier_ratio * len(q0):
            return rej(f"inconsistent tracks: {n_in} of {len(q0)} agree", n_in)
        wi = w[inl]
        res = q0[inl] @ R.T + t - q1[inl]
        sigma2 = float((wi * (res * res).sum(1)).sum() / wi.sum() / 2)
        rms = np.sqrt(sigma2)
        if rms > p.max_residual:
            return rej(f"residual spread {rms * 100:.1f} cm above {p.max_residual * 100:.1f} cm", n_in)
        # covariance of a weighted 2-D rigid fit: translation sigma^2 / n_eff, rotation sigma^2 / spread
        n_eff = wi.sum() ** 2 / (wi * wi).sum()
        centred = q0[inl] - (wi[:, None] * q0[inl]).sum(0) / wi.sum()
        spread = float((wi * (centred * centred).sum(1)).sum() / wi.sum()) * n_eff
        var = (max(sigma2 / n_eff, 1e-8), max(sigma2 / n_eff, 1e-8), max(sigma2 / max(spread, 1e-6), 1e-10))
        m = body_motion(g, R, t, t0, t1, var, n_in)
        m.extra = {"tracked": n_tracked, "residual": rms}
        return m
