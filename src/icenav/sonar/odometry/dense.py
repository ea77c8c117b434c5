"""The section 7.3 alternatives the dissertation compared sparse LK with, on the same metric back end.

- ``farneback``: Farneback dense optical flow on the prepared polar frames; the flow at a grid of
  points on the ice is fitted by the shared rigid back end.  The mean and the mode of the flow (the
  dissertation's two dense statistics, Table 21) are kept in ``Motion.extra``.
- ``ecc``: least-squares image alignment (enhanced correlation coefficient, a Euclidean warp of the
  polar image, coarse to fine), the warp applied to a grid of points and fitted by the same back end.
"""

from __future__ import annotations

from dataclasses import asdict

import cv2
import numpy as np

from ...core.types import Motion
from ..geometry import SonarGeometry
from .base import register
from .tracks import FitParams, PrepParams, PreparedCache, check_pair, motion_from_tracks, pair_rng, prepare, reject, static_mask

GRID = 6  # px between the points handed to the back end


def _grid(mask: np.ndarray, step: int = GRID) -> np.ndarray:
    r, c = np.mgrid[step // 2:mask.shape[0]:step, step // 2:mask.shape[1]:step]
    keep = mask[r, c] > 0
    return np.column_stack([c[keep], r[keep]]).astype(np.float32)


class _Dense:
    min_points = 40
    prep_defaults: dict = {}  # PrepParams this method changes by default

    def __init__(self, geometry: SonarGeometry, **params):
        prep = {k: params.pop(k) for k in list(params) if k in PrepParams.__dataclass_fields__}
        fit = {k: params.pop(k) for k in list(params) if k in FitParams.__dataclass_fields__}
        if params:
            raise TypeError(f"unknown parameter(s) {', '.join(params)}")
        self.g, self.prep, self.fit = geometry, PrepParams(**{**self.prep_defaults, **prep}), FitParams(**fit)
        self.static_mask = static_mask(geometry, self.prep)
        self._cache = PreparedCache()

    def parameters(self) -> dict:
        """Every parameter this estimator runs with."""
        return {"prep": asdict(self.prep), "fit": asdict(self.fit)}

    def _prepared(self, img, t):
        return self._cache.get(img, t, lambda im: prepare(im, self.prep, self.static_mask))

    def estimate(self, img0, img1, t0: float, t1: float, altitude: float) -> Motion:
        bad = check_pair(self.g, img0, img1, t0, t1, altitude)
        if bad is not None:
            return bad
        f0, m0 = self._prepared(img0, t0)
        f1, m1 = self._prepared(img1, t1)
        a0 = _grid(m0)
        if len(a0) < self.min_points:
            return reject(t0, t1, f"too little ice in view ({len(a0)} grid points)", len(a0))
        a1, w, extra, why = self._correspond(f0, f1, m0, a0)
        if why:
            return reject(t0, t1, why)
        g = self.g
        ok = (a1[:, 0] >= 0) & (a1[:, 0] <= g.n_beams - 1) & (a1[:, 1] >= 0) & (a1[:, 1] <= g.n_bins - 1)
        if ok.any():
            c, r = np.round(a1[ok, 0]).astype(int), np.round(a1[ok, 1]).astype(int)
            ok[np.flatnonzero(ok)] = m1[r, c] > 0
        if ok.sum() < self.min_points:
            return reject(t0, t1, f"too few points land on ice returns ({int(ok.sum())})", int(ok.sum()))
        extra["tracked"] = int(ok.sum())
        return motion_from_tracks(g, a0[ok], a1[ok], w[ok], altitude, self.fit, pair_rng(t0, t1), t0, t1, extra)


@register("farneback")
class Farneback(_Dense):
    name = "farneback"

    def _correspond(self, f0, f1, m0, a0):
        flow = cv2.calcOpticalFlowFarneback(f0, f1, None, 0.5, 3, 15, 3, 5, 1.1, 0)
        c, r = a0[:, 0].astype(int), a0[:, 1].astype(int)
        d = flow[r, c]
        q = np.round(d * 2) / 2  # mode on a half-pixel lattice
        vals, counts = np.unique(q, axis=0, return_counts=True)
        extra = {"flow_mean": [float(v) for v in d.mean(0)], "flow_mode": [float(v) for v in vals[np.argmax(counts)]],
                 "flow_std": float(np.linalg.norm(d.std(0)))}
        return a0 + d, np.ones(len(a0)), extra, ""


@register("ecc")
class ECC(_Dense):
    name = "ecc"
    #: the whole-image alignment did not converge on any of 60 surge pairs with the range rows divided by
    #: their mean (benchmarks/bench_sonar_odometry.py: the dim far-range rows, raised to the mean level,
    #: weigh as much as the ice), 60/60 without
    prep_defaults = {"range_profile": False}

    def _correspond(self, f0, f1, m0, a0):
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-5)
        W = np.eye(2, 3, dtype=np.float32)
        try:
            for scale in (0.25, 0.5, 1.0):  # coarse to fine
                s0 = cv2.resize(f0, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                s1 = cv2.resize(f1, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                sm = cv2.resize(m0, (s0.shape[1], s0.shape[0]), interpolation=cv2.INTER_NEAREST)
                Ws = W.copy()
                Ws[:, 2] *= scale
                cc, Ws = cv2.findTransformECC(s0, s1, Ws, cv2.MOTION_EUCLIDEAN, crit, sm, 3)
                W = Ws.copy()
                W[:, 2] /= scale
        except cv2.error:
            return None, None, {}, "image alignment did not converge (images uncorrelated or too far apart)"
        a1 = a0 @ W[:, :2].T + W[:, 2]
        return a1.astype(np.float32), np.ones(len(a0)), {"ecc": float(cc)}, ""
