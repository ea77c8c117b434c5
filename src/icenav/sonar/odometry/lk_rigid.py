"""``lk-rigid``: the dissertation's sonar odometry (chapter 7, Figure 90), with the gates it lacked.

Gaussian smoothing, up to 1000 Shi-Tomasi features on a masked fan (the fan border, the near-field
ringing and the water without returns attract none), Bouguet's pyramidal Lucas-Kanade with a
forward-backward check, and the shared metric back end (:mod:`.tracks`): tracks mapped to the ice
plane with the altitude, weighted SVD rigid fit inside RANSAC, rejection with a reason.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from ...core.types import Motion
from ..altitude import EDGE_BIAS, frame_edge_height
from ..geometry import SonarGeometry
from .base import register
from .tracks import (FitParams, PrepParams, PreparedCache, check_pair, motion_from_tracks, pair_rng, predicted_tracks, prepare,
                     reject, static_mask)


@dataclass
class LKRigidParams:
    max_features: int = 1000
    quality: float = 0.005
    min_distance: int = 4
    block_size: int = 7
    #: LK window and pyramid levels; None picks by fan width: on a wide fan (>= 30 deg) 11 px and 2
    #: levels run 45 pairs/s at the precision of 15 px / 3 levels (25 pairs/s); a narrow fan (ARIS
    #: telephoto, 13.5 deg) cannot tell sway from yaw well and needs the quieter tracks of the larger window
    win: int | None = None
    levels: int | None = None
    fb_max: float = 0.7  # px, forward-backward disagreement allowed
    min_features: int = 30
    #: > 1: each track is refined by one more LK pass at full resolution on frames upsampled this many
    #: times across the beams (bicubic), from where the pyramid put it (:func:`refine_across_beams`).
    #: OpenCV's LK interpolates bilinearly, which reads a fractional shift with an error that depends
    #: on the fraction: rendered first-year turns of 0.8 / 0.88 / 0.96 / 1.6 deg per pair read 0.9970 /
    #: 1.0021 / 0.9980 / 0.9999 of the turn over the same 192 deg of ice; with 2, 0.8 / 0.88 read 0.9996 /
    #: 1.0001 (4: 1.0005 / 0.9995).  Not the default: on the reference missions
    #: (benchmarks/sonar_reference.py --param upsample_refine=2), max accumulated %, 1 -> 2: yaw-only
    #: first-year 0.107 -> 0.061, platelet 0.080 -> 0.057, frazil 0.040 -> 0.073, multi-year 0.321 -> 0.322;
    #: s-curve x / y / yaw 0.115 / 0.108 / 0.094 -> 0.111 / 0.106 / 0.100; surge 0.092 / 0.289 -> 0.089 /
    #: 0.334; rectangle 0.262 / 0.098 -> 0.264 / 0.083 (fused: yaw-only 0.057 / 0.231 / 0.041 / 0.065,
    #: s-curve 0.100 / 0.102 / 0.106, surge 0.093 / 0.328, rectangle 0.232 / 0.038): the other biases it
    #: no longer offsets show.  Tracking the whole pyramid on upsampled frames instead lost the rectangle's
    #: sways (1666 of 2399 pairs valid).  About 2 ms a pair.
    upsample_refine: int = 1
    #: turning on the spot, refit a pair at the ice height the fan's near edge shows
    #: (:func:`near_edge_height`, mean of the pair's two frames, plus ``edge_bias``) instead of the given
    #: altitude: the altimeter reads the spot straight above, which may be a keel or an anomaly the fan
    #: does not see, and the tilted fan maps bearing to azimuth through the elevation, so every turn
    #: reads off (yaw-only seeds 1 and 2 of the reference missions put an anomaly 0.18-0.52 m down right
    #: above the spin point: turns read 0.25-2 % short).  Only pairs that turn more than this many deg per
    #: metre the body moves: there the altitude sets the turn and no scale (used on every pair, the
    #: edge's per-frame height made the rectangle's x 0.262 -> 0.447 %).  0: never.  Max accumulated yaw
    #: error % (benchmarks/fusion_reference.py --only NAME@SEED), sonar, 0 -> 20, seeds 0 / 1 / 2:
    #:
    #:   yaw-only first-year   0.107 / 0.793 / 0.789 -> 0.077 / 0.247 / 0.140
    #:   multi-year            0.321 / 1.964 / 1.356 -> 0.376 / 0.927 / 0.930
    #:   platelet              0.080 / 0.604 / 0.669 -> 0.104 / 0.169 / 0.143
    #:   frazil                0.040 / 0.252 / 0.358 -> 0.033 / 0.042 / 0.026
    #:
    #: s-curve, surge, rectangle and the s-curve with dropouts unchanged (none of their pairs turns 20
    #: deg per m).
    edge_min_turn: float = 20.0
    edge_bias: float = EDGE_BIAS  # m the near edge reads short on level ice (the simulator's; calibrate a real sonar)
    prep: PrepParams = field(default_factory=PrepParams)
    fit: FitParams = field(default_factory=FitParams)


def refine_across_beams(img0, img1, pts0, pts1, win: int, factor: int, max_change: float = 0.5) -> np.ndarray:
    """Track ends ``pts1`` ((n, 1, 2) col, row) refined by one LK pass at full resolution on the frames
    upsampled ``factor`` times across the beams (bicubic; along range the speckle is critically sampled
    and cubic interpolation reads sub-bin motion short), started from ``pts1``; a track whose refined
    end fails or moves more than ``max_change`` px keeps ``pts1``."""
    size = (img0.shape[1] * factor, img0.shape[0])
    u0 = cv2.resize(img0, size, interpolation=cv2.INTER_CUBIC)
    u1 = cv2.resize(img1, size, interpolation=cv2.INTER_CUBIC)
    scale = np.array([factor, 1.0], np.float32)
    offset = np.array([(factor - 1) / 2.0, 0.0], np.float32)  # pixel centres of the upsampled columns
    q1, st, _ = cv2.calcOpticalFlowPyrLK(u0, u1, pts0 * scale + offset, pts1 * scale + offset, winSize=(win * factor, win),
                                         maxLevel=0, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                         criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    refined = (q1 - offset) / scale
    keep = (st.ravel() == 1) & (np.linalg.norm((refined - pts1).reshape(-1, 2), axis=1) < max_change)
    return np.where(keep[:, None, None], refined, pts1).astype(np.float32)


def _split(params: dict) -> LKRigidParams:
    prep = {k: params.pop(k) for k in list(params) if k in PrepParams.__dataclass_fields__}
    fit = {k: params.pop(k) for k in list(params) if k in FitParams.__dataclass_fields__}
    return LKRigidParams(**params, prep=PrepParams(**prep), fit=FitParams(**fit))


@register("lk-rigid")
class LKRigid:
    name = "lk-rigid"

    def __init__(self, geometry: SonarGeometry, **params):
        self.g = geometry
        self.p = _split(dict(params))
        wide = np.degrees(geometry.fov) >= 30.0
        if self.p.win is None:
            self.p.win = 11 if wide else 15
        if self.p.levels is None:
            self.p.levels = 2 if wide else 3
        self.static_mask = static_mask(geometry, self.p.prep)
        self._cache = PreparedCache()
        self._edges = PreparedCache()

    def parameters(self) -> dict:
        """Every parameter this estimator runs with (defaults and the fan-width ones resolved)."""
        return asdict(self.p)

    def _prep(self, img: np.ndarray):
        flat, mask = prepare(img, self.p.prep, self.static_mask)
        pts = cv2.goodFeaturesToTrack(flat, self.p.max_features, self.p.quality, self.p.min_distance,
                                      mask=mask, blockSize=self.p.block_size)
        pts = np.empty((0, 1, 2), np.float32) if pts is None else pts.astype(np.float32)
        return flat, mask, pts

    def _edge(self, img: np.ndarray) -> float | None:
        return frame_edge_height(img, self.g)

    #: ``estimate`` takes ``prior``, a predicted body motion to start the tracks from (loop closures)
    accepts_prior = True

    def estimate(self, img0, img1, t0: float, t1: float, altitude: float, prior: np.ndarray | None = None) -> Motion:
        """See :class:`~.base.SonarOdometry`; ``prior`` (4x4 body motion t0 -> t1, e.g. the dead reckoning
        between two frames of a revisit) starts each track where that motion puts its feature on the ice
        plane, instead of at zero motion, which LK follows for a few pixels only."""
        p, g = self.p, self.g
        bad = check_pair(g, img0, img1, t0, t1, altitude)
        if bad is not None:
            return bad
        b0, _, pts0 = self._cache.get(img0, t0, self._prep)
        b1, m1, _ = self._cache.get(img1, t1, self._prep)
        if len(pts0) < p.min_features:
            return reject(t0, t1, f"too few features ({len(pts0)}): no ice returns in view?", len(pts0))
        lk = dict(winSize=(p.win, p.win), maxLevel=p.levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        if prior is None:
            pts1, st1, err = cv2.calcOpticalFlowPyrLK(b0, b1, pts0, None, **lk)
        else:
            guess = predicted_tracks(g, pts0.reshape(-1, 2), altitude, prior)
            guess = np.where(np.isfinite(guess), guess, pts0.reshape(-1, 2)).astype(np.float32).reshape(-1, 1, 2)
            pts1, st1, err = cv2.calcOpticalFlowPyrLK(b0, b1, pts0, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(b1, b0, pts1, pts0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        if p.upsample_refine > 1:
            pts1 = refine_across_beams(b0, b1, pts0, pts1, p.win, p.upsample_refine)
        a0, a1 = pts0.reshape(-1, 2), pts1.reshape(-1, 2)
        fb = np.linalg.norm(back.reshape(-1, 2) - a0, axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < p.fb_max)
        ok &= (a1[:, 0] >= 0) & (a1[:, 0] <= g.n_beams - 1) & (a1[:, 1] >= 0) & (a1[:, 1] <= g.n_bins - 1)
        if ok.any():
            c, r = np.round(a1[ok, 0]).astype(int), np.round(a1[ok, 1]).astype(int)
            ok[np.flatnonzero(ok)] = m1[r, c] > 0  # tracked onto ice returns of the second frame
        n_tracked = int(ok.sum())
        if n_tracked < p.min_features:
            return reject(t0, t1, f"too few tracks ({n_tracked} of {len(a0)})", n_tracked)
        w = 1.0 / (1.0 + (fb[ok] / 0.3) ** 2) / (1.0 + (err.ravel()[ok] / 12.0) ** 2)
        m = motion_from_tracks(g, a0[ok], a1[ok], w, altitude, p.fit, pair_rng(t0, t1), t0, t1, {"tracked": n_tracked})
        turn = abs(np.degrees(np.arctan2(m.T[1, 0], m.T[0, 0])))
        if m.valid and p.edge_min_turn > 0 and turn > p.edge_min_turn * np.linalg.norm(m.T[:2, 3]):
            e0, e1 = self._edges.get(img0, t0, self._edge), self._edges.get(img1, t1, self._edge)  # frames' near-edge heights, once each
            if e0 is not None and e1 is not None:
                edge = 0.5 * (e0 + e1) + p.edge_bias
                m = motion_from_tracks(g, a0[ok], a1[ok], w, edge, p.fit, pair_rng(t0, t1), t0, t1,
                                       {"tracked": n_tracked, "edge_altitude": edge})
        return m
