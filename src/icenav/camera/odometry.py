"""Camera odometry (dissertation chapter 5, Figure 51) with the gates it lacked, and the plane model.

Shared front end: grayscale, CLAHE (eq. 9-10), Shi-Tomasi corners with spatial bucketing (texture-poor
ice still yields spread points), pyramidal Lucas-Kanade with a forward-backward check, lens
undistortion of the tracked points (not of whole images).

- ``essential``: Nister's five-point essential matrix in RANSAC, decomposition with cheirality
  (``recoverPose``), conversion to the vehicle frame.  Gated on the number of tracks, the parallax (with
  zero or sub-pixel motion the essential matrix is meaningless and OpenCV returns a near-180 deg
  rotation) and the points passing cheirality.  Unit translation: ``scale_known = False``.
- ``homography``: the ice underside is locally a plane.  With the altitude to the ice the plane's normal
  and distance in the camera frame are known, so rotation and metric translation are fitted to the
  homography's inliers with that plane fixed (``camera.plane``), from every decomposition branch and
  from the pure rotation.  Also the right model for pure rotation.  Gives a covariance.
- ``auto``: both; when both are valid the one with the lower GRIC (Torr 1998: robust residuals plus
  penalties for model dimension and parameters) is kept, and the chosen model and both scores are
  reported; otherwise whichever is valid.

Keyframes (``keyframe_max`` > 0, metric models): the dissertation estimates every frame against the one
before it, so every pair's error, a tenth of a degree of yaw on texture-poor ice, is integrated.  Here
the features of a keyframe are tracked through the following frames (each frame's LK starts from where
the feature was in the frame before, moved on at the same velocity) and each frame's motion is fitted
against the keyframe; the motion reported for the pair (previous, current) is the difference of the two
keyframe fits, so the errors of a keyframe's frames do not add up.  A new keyframe is taken when too
few of its features are left, when they have moved too far, after ``keyframe_max`` frames, at every
frame index that is a multiple of ``keyframe_max`` (so a run resumed or split into chunks anywhere
repeats the same keyframes: ``warm_up``), and whenever a fit against the keyframe fails (then the pair
is estimated frame to frame, as before).  ``essential`` is always frame to frame: its translations
have no length, so two of them cannot be differenced.

Dense refinement (``refine: ecc``, metric models): each fit, frame to frame or against the keyframe, is
refined by aligning the two whole frames (``camera.dense``: ECC on undistorted, flattened half-size
frames, started from the homography of the sparse inliers) and fitting the plane motion to that
alignment sampled on a grid.  The sparse fit's covariance and inlier count are kept.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from ..core.blur import wide_blur
from ..core.errors import ConfigError
from ..core.geometry import matrix_to_euler_zyx, se3, se3_inverse
from ..core.lens import CameraIntrinsics
from ..core.types import ALL_AXES, Motion
from . import aperture, faint
from .dense import dense_image, grid_tracks, refine_homography, residual_tracks, scaled_homography
from .epipolar import refine_epipolar, sampson_errors
from .faint import SequenceFlat
from .plane import exp_so3, fit_plane_motion, log_so3, fit_turn, turn_camera_motion, turn_homography


@dataclass
class CameraOdometryParams:
    """Defaults measured on the reference missions as they were on 2026-12-15 (12caaa8: older simulator
    and fusion; current figures: benchmarks/fusion_reference.py) (up camera, 10 Hz; batch fusion with
    the sonar, max accumulated error x / y (/ yaw) %): keyframes of 10 at full size with LK 21 px x 3
    levels x 10 iterations: rectangle 600 m camera alone 5.5 / 5.9, fused 0.13 / 0.12; frame to frame (the
    dissertation's) 9.6 / 9.3 and 0.66 / 0.49; half-size frames (``image_scale`` 0.5: LK 11 px,
    twice as fast) 42 / 45 and 0.36 / 0.32, because fewer multi-year and
    first-year pairs are valid (77 and 19 % against 99 and 48 %).  s-curve 377 m: full-size keyframes
    fused 0.38 / 0.56 / 0.30, frame to frame 0.53 / 0.78 / 0.36.  benchmarks/bench_camera_odometry.py
    has the speed."""

    clahe_clip: float = 2.0
    clahe_tiles: int = 8
    max_features: int = 1000
    buckets: tuple[int, int] = (8, 6)
    quality: float = 0.001
    min_distance: int = 7
    win: int = 21
    levels: int = 3
    #: a frame-to-frame pair (a keyframe's first) starts its tracks where the pair before it moved the
    #: image (the homography of that pair's tracks: constant image velocity, as keyframe tracks do) and
    #: iterates as tracks from a prediction (``lk_iters``, ``lk_eps``); never across a multiple of
    #: ``keyframe_max`` (where a replay starts) nor with ``keyframe_max`` 0 (chapter 5's frame to frame).
    #: A rendered glide accelerating 0.10 -> 0.34 m per frame is followed to 0.3 %, from zero flow the
    #: tracks lose the ice from 0.22 m on.  The 40 m all-ice bench dive: 653 -> 204 of 800 pairs tracked
    #: from zero flow, camera odometry alone 35.3 -> 29.6 s, ``icenav run`` CPU 11-25 % less.  Reference
    #: missions (first-year ice, where the keyframes expire at once): valid pairs s-curve / rectangle /
    #: surge 940 / 1931 / 829 -> 989 / 2340 / 938, yaw error rms per pair 222 / 279 / 289 -> 207 / 259 /
    #: 282 mdeg, other ice unchanged; fused max accumulated error at most 0.008 % worse (rectangle y
    #: 0.052 -> 0.060), dropouts y 0.093 -> 0.059, yaw 0.095 -> 0.078 (2026-12-24).  The
    #: first-year pairs it adds are weaker than those valid either way (the demo dive: 63 added, yaw
    #: error rms 449 mdeg and step 12 mm against 276 mdeg and 8 mm), so the camera alone, which
    #: integrates them unweighted, drifts differently: s-curve 8.2 -> 6.8 % of distance, rectangle y
    #: 7.0 -> 17.8 %, the demo dive 0.9 -> 4.6 % (a few weak pairs decide it: with predictions only
    #: after pairs of >= 60 / 100 inliers 8.4 / 1.2 %, and then no faster)
    predict: bool = True
    lk_iters: int = 10  # Lucas-Kanade iterations per pyramid level at most, tracks started from a prediction
    lk_iters_cold: int = 30  # ... and tracks started from zero flow (on faint ice 10 stop short: 7.0 of 9.5 px)
    #: px (of the resized frame): tracks started from a prediction iterate until the update is below
    #: this.  There a track starts next to its answer, and below ~0.1 px the updates only wander (on
    #: faint ice they rarely fell below 0.03, the old value, so every iteration ran).  0.03 -> 0.1 on the
    #: reference missions (pairs valid either way): s-curve step error rms 5.01 -> 4.60 mm, yaw 68.6 ->
    #: 67.8 mdeg, fused unchanged (0.110 / 0.112 / 0.096 %); rectangle the same to 0.1 mm and 1 mdeg,
    #: fused 0.298 / 0.189 % -> 0.293 / 0.180 %; textured bench frames 8-15 % less LK time
    lk_eps: float = 0.1
    #: ... tracks started from zero flow (frame to frame).  They must still cover the motion: with
    #: 0.1 they stop short on faint ice (rendered first-year surge: 0.57 of the flow against 0.67-0.79)
    #: and on the s-curve more first-year pairs passed (56 against 46 %) with steps 54 % off and the
    #: first-year turns under-followed by 9 % (camera alone x 8 -> 41 %)
    lk_eps_cold: float = 0.03
    fb_max: float = 1.0  # px
    min_tracks: int = 30
    min_parallax_px: float = 1.5  # median track length below which the essential matrix is not trusted
    ransac_px: float = 1.0
    min_inliers: int = 25
    min_cheirality_ratio: float = 0.5
    #: the essential matrix's inliers at least this share of the tracks it was fitted to.  Its
    #: constraint is one-dimensional (a point's distance to its epipolar line), so on tracks that are
    #: mostly noise a wrong model still collects a quarter of them within ``ransac_px``: rendered
    #: first-year frames (bench_camera_odometry's motion, 40 pairs) gave 16 valid essential fits with
    #: 16-32 % inliers, 13 of them with the direction of travel 12-175 deg off; every fit on
    #: multi-year, platelet and frazil ice had 50-99 % (p5 0.53-0.84) and its direction within 2 deg
    essential_min_inlier_ratio: float = 0.4
    gric_sigma_px: float = 1.0  # image noise assumed by the model-selection score
    plane_rms_px: float = 1.5  # transfer error above which the plane model is rejected
    plane_tilt_deg: float = 5.0  # prior on how far the ice normal leans from the level vehicle's up (roll, pitch, slope)
    #: deg: pixels whose ray, the vehicle level, rises less than this above the horizontal get no
    #: features: they see water, or ice too far off to track (a forward camera's lower half and horizon;
    #: at 2.5 m below the ice, 5 deg is ice 29 m away).  An up camera has none such.
    ice_min_elevation_deg: float = 5.0
    #: a pair whose tracks a turn on the spot explains as well as the plane (Torr's GRIC, 3 against 8
    #: parameters) is taken as a turn.  "auto": for a camera looking less than ``ROTATION_MODEL_ELEVATION_DEG``
    #: up (a forward camera, whose far, grazing ice lets the plane trade yaw for sway), not for an up
    #: camera (its plane fit is well posed, and the fusion was worse with the turns: ``_rotation_model_on``)
    rotation_model: str = "auto"
    #: deg/s: prior on the vehicle's roll and pitch rate in the plane fit (0: none).  Between two frames
    #: a small pitch and a small surge move the image alike; a passively stable vehicle barely pitches
    level_rate_deg: float = 0.5
    #: m/s: prior on the vehicle's sideways and vertical speed (body y and z: sway and heave) in the plane
    #: fit (0: none; None: auto, ``FORWARD_SWAY_HEAVE_RATE`` for a camera looking less than
    #: ``ROTATION_MODEL_ELEVATION_DEG`` up, none for an up camera, whose plane fit is well posed).  On a
    #: forward camera's grazing ice the plane trades yaw for sway on every pair; a vehicle does not
    #: slide sideways faster than a current drifts it, nor change depth faster than it dives
    sway_heave_rate: float | None = None
    flatten_sigma: float = 20.0  # px: divide each frame by its own blur of this width before CLAHE (0: off)
    #: features and tracks on the frame resized by this factor (area average); every length here is in
    #: pixels of the full frame (win and min_distance are scaled with the frame)
    image_scale: float = 1.0
    covariance_scale: float = 3.0  # sigma inflation over the fit's own (neighbouring tracks are not independent)
    #: weigh each track's two directions in the plane fit by the texture around it (``camera/aperture.py``:
    #: the structure tensor of the frame blurred by ``track_tensor_blur`` px over the LK window: little
    #: information along an edge or a stripe), either direction's variance floored at ``track_floor``
    #: times the median track's; the plane's rms gate then judges the whitened residuals.  None: on for a
    #: camera looking less than ``ROTATION_MODEL_ELEVATION_DEG`` up.  Off by default: measured on the
    #: forward camera (2026-12-25, camera alone, off -> on; seed 0 the reference draws) it helps where the
    #: vehicle moves over stripes and costs first-year ice and seed 0's turns on the spot.  30 m surges, x / y
    #: % / heading deg: platelet 7.40 / 22.2 / 22.4 -> 6.20 / 18.8 / 19.6 (seed 1 11.2 / 16.6 / 13.4 -> 1.98 /
    #: 13.9 / 11.4), frazil 10.2 / 0.55 / 1.10 -> 8.93 / 0.23 / 0.76, multi-year 4.92 / 1.10 / 2.45 -> 5.36 /
    #: 0.94 / 2.16 (seed 1 5.75 / 0.96 / 1.41 -> 5.28 / 0.86 / 1.20), first-year 34.2 / 1.96 / 2.63 -> 24.5 /
    #: 5.15 / 6.98 (valid 82 -> 87 %).  360 deg yaw-only, % of rotation: first-year / multi-year / platelet /
    #: frazil 8.59 / 0.174 / 0.248 / 0.128 -> 12.7 / 0.203 / 0.318 / 0.115 (seed 1 multi-year / platelet
    #: 0.728 / 1.288 -> 0.716 / 1.250).  s-curve 377 m alone x / y / yaw 12.8 / 11.5 / 6.67 -> 13.1 / 10.1 /
    #: 5.60 %, fused with the up s-curve's sonar 0.123 / 0.109 / 0.089 -> 0.130 / 0.108 / 0.087.  Its yaw
    #: error per pair falls (rms: platelet surge 145 -> 109 mdeg, frazil 90 -> 46, platelet spin 74 -> 63), its
    #: mean does not: the forward heading's bias is the relief's, not the aperture's.  Tensor blur 0 / 2 / 4 /
    #: 8 px (platelet surge, floor 0.25, plain rms gate): x 6.74 / 5.41 / 4.55 / 4.87 %: at the LK window's
    #: own scale the pixel noise makes every window isotropic.  The up camera on the s-curve: alone 9.49 /
    #: 3.11 / 8.43 -> 48.7 / 17.3 / 12.2 %, fused 0.106 / 0.104 / 0.099 -> 0.107 / 0.106 / 0.098
    track_whitening: bool | None = False
    track_tensor_blur: float = 4.0
    track_floor: float = 0.05
    keyframe_max: int = 10  # frames a keyframe is tracked at most (0: every pair frame to frame, as chapter 5)
    keyframe_min_ratio: float = 0.5  # new keyframe when fewer than this share of its tracks are left ...
    keyframe_max_px: float = 120.0  # ... or when they have moved this far (median, px)
    #: a pair's covariance from a keyframe fit k frames on: the fit's divided by k ** this.  The pairs'
    #: errors are differences of the keyframe fits' errors and cancel pairwise over the keyframe, which
    #: independent odometry factors cannot say; 1 makes k pairs add up to about one fit's uncertainty
    keyframe_cov_power: float = 1.0
    #: a keyframe fit over at least this many frames reports the ice plane's normal in the body at its
    #: newest frame (``Motion.extra["ice_up"]``; 0: never): an absolute roll and pitch against the ice,
    #: which ``pipeline.integrate`` holds the camera's trajectory to.  Over a keyframe's baseline the
    #: normal is observable (rendered platelet ice, vehicle rolling and pitching 2 deg: 0.4-0.6 deg rms
    #: off the truth from 3 frames on), over one pair it is not
    tilt_min_frames: int = 3
    #: metric models: "ecc" refines each fit by aligning the whole frames (``camera.dense``), started from
    #: the sparse fit; the sparse tracks cannot follow image motion beyond 2-3 px on faint ice (rendered
    #: first-year turns: -5.9 % sparse, -0.3 % refined; 360 deg yaw-only missions, camera alone, max
    #: accumulated yaw 4.91 -> 0.23 % first-year, 0.37 -> 0.12 % platelet).  "none": sparse only
    refine: str = "ecc"
    ecc_scale: float = 0.5  # ECC on frames resized by this (0.25 was too coarse: +5.8 %, 5x the noise)
    ecc_iterations: int = 15
    ecc_eps: float = 1e-4
    ecc_grid_px: int = 20  # spacing of the refined motion's sample points, full-frame px
    #: ECC's correlation coefficient below which the refinement is not used.  Turning on the spot, every
    #: ice type of the reference missions gives 0.91-0.96.  Translating over first-year and multi-year
    #: ice gives 0.71-0.77, and there the refinement was worse than the sparse fit (s-curve pairs:
    #: multi-year surge scale sd 9.8 against 6.6 %, first-year yaw off by 0.3 deg): relief parallax is no
    #: homography, and faint texture smears.  ~0.2 where first-year ice shows no texture at all
    ecc_min_rho: float = 0.85
    #: refine only pairs whose image motion is mostly rotation: |yaw| / (|yaw| + |t_xy| / altitude) of
    #: the sparse fit at least this.  A turn makes little parallax (a camera on a lever arm translates
    #: a little: ``parallax_refit``), and turning is where LK under-follows; translating, whole-frame alignment did
    #: worse than the sparse tracks on first-year ice (the 30 m all-first-year demo dive, camera alone:
    #: final drift 13.7 % sparse, 17.4 % refined at correlation >= 0.85)
    ecc_rotation_share: float = 0.5
    #: after ECC, the rotation and the translation's direction are refitted to the epipolar constraint
    #: (``camera.epipolar``) on the residual flow between the frames aligned by ECC's homography
    #: (``dense.residual_tracks``: a grid ``parallax_step`` px of the ECC frame apart, LK of
    #: ``parallax_win`` px); the plane's metric translation length stays.  A camera on a lever arm
    #: translates as the vehicle turns, so a turn over relief has parallax, which the homography
    #: takes partly into the rotation: rendered 5 deg turns on the spot next to the yaw-only
    #: missions' 0.45 m ice deformation read +0.140 % (no anomalies -0.007 %), refitted +0.037 %
    #: (no anomalies +0.023 %).  On the 360 deg yaw-only missions the camera alone over-turned by
    #: +0.13 to +0.41 % every ice type and draw; with the refit the mean error per pair is within
    #: +-0.15 mdeg of 500 on multi-year, platelet and frazil ice (first-year: refits gated, below)
    parallax_refit: bool = True
    parallax_step: int = 12
    parallax_win: int = 15
    parallax_min_tracks: int = 50  # residual tracks below which the refit is not tried
    parallax_max_change_deg: float = 0.3  # a refit that turns the rotation further than this is not used
    #: ... nor one whose yaw is less certain than this (its covariance from the Sampson residuals): on
    #: faint first-year ice the residual flow is noise and the refit's yaw sd 12-40 mdeg
    parallax_max_yaw_sd_deg: float = 0.008
    #: metric models: "dense" estimates a pair the sparse fit rejects by aligning the whole frames
    #: against the camera-fixed light pattern learnt from the frames before (``camera.faint``): x, y
    #: and yaw only, for a camera facing the ice.  Rendered up-looking first-year ice at 0.5 m/s (400
    #: frames, 2.5 m): every pair estimated; per pair yaw error rms 0.33 deg, step error 5 mm (10 %) sd
    #: and -2.3 mm (-4.5 %) mean (the lamp-lit shading moves with the camera, not the ice: the same
    #: with the exact light pattern); 20 m camera alone, keyframes of 10: 0.76 m off, heading within
    #: 3.4 deg, frame to frame 1.55 m and 8 deg.  "none": such pairs stay rejected.  On the reference
    #: missions (benchmarks/fusion_data.py, fresh camera noise) first-year pairs valid while translating:
    #: s-curve 37.6 -> 93.9 %, rectangle 96.8 %, surge 96.1 %; fused max accumulated error unchanged
    #: within 0.003 % (s-curve x / y / yaw none 0.132 / 0.257 / 0.130, dense 0.135 / 0.256 / 0.128);
    #: rectangle 0.326 / 0.083 -> 0.323 / 0.076; camera alone s-curve 30.6 / 11.7 / 9.9 -> 17.8 / 12.9 /
    #: 5.6 %, rectangle 18.4 / 14.4 -> 23.6 / 12.9 %: the Euclidean yaw has a bias that grows with the
    #: translation (0.2-0.6 deg per metre, +62 deg summed over the rectangle's first-year legs).
    #: ``faint_model: translation`` (x, y only) avoids it: rectangle camera alone 4.1 / 9.7 %, fused
    #: 0.321 / 0.070, but turns on first-year ice are then missed (s-curve camera 57 / 30 / 12 %).
    #: Off by default: on the demo dive (140 s all-ice s-curve, streaming fixed-lag fusion) it made the
    #: fused final drift 0.16 % (APE 0.024 m) against 0.08 % (0.017 m) without, the camera alone 5.2 %
    #: against 25.6 %
    faint: str = "none"
    faint_scale: float = 0.25  # frames resized by this (area average: the pixel noise / 4)
    faint_frames: int = 100  # frames in the light pattern's window (40: -8 % step bias on first-year ice, 100: -4.5 %)
    #: ... before it is used: frames enough for the ice to have moved on (10 frames at 5 cm: the
    #: pattern is then mostly the scene itself, and multi-year relief passes the contrast gate below)
    faint_min_frames: int = 50
    #: a valid sparse fit (not refined by ECC) is replaced on faint frames when it has fewer inliers
    #: than this (multi-year pairs: median 76, 5 % below 45)
    faint_replace_inliers: int = 50
    faint_smooth: float = 2.0  # px of the resized frame (1: correlation 0.80 against 0.93, yaw sd 0.31 vs 0.31 deg)
    faint_iterations: int = 50
    faint_eps: float = 1e-5
    faint_min_rho: float = 0.5  # ECC correlation below which the alignment is not used
    faint_max_tilt_deg: float = 25.0  # the camera's optical axis at most this far from the ice normal
    #: the Gauss-Newton sigmas of the warp's (angle, translation) times these: measured against the
    #: truth on the rendered first-year frames above (angle 2.3 x, translation 1.0 x the predicted sigma)
    faint_sigma_scale: tuple[float, float] = (2.3, 1.0)
    faint_max_yaw_sd_deg: float = 1.5  # a pair whose yaw sigma is above this is rejected
    #: "euclidean": x, y and yaw; "translation": x and y only (yaw left to other sensors)
    faint_model: str = "euclidean"
    #: ... and a frame whose contrast (robust sd of the flattened frame) is above this: on relief the
    #: lamp-lit shading, which moves with the camera, dominates the whole-frame alignment (rendered
    #: multi-year pairs: step -33 %, platelet -4 %).  Rendered first-year 0.0066 (p95 0.0097),
    #: multi-year 0.038 (p5 0.033), platelet 0.046 (p5 0.043)
    faint_max_contrast: float = 0.02

    def __post_init__(self):
        if self.refine not in ("none", "ecc"):
            raise ConfigError(f"camera refine {self.refine!r}: expected none or ecc")
        if self.faint not in ("none", "dense"):
            raise ConfigError(f"camera faint {self.faint!r}: expected none or dense")
        if self.faint_model not in ("euclidean", "translation"):
            raise ConfigError(f"camera faint_model {self.faint_model!r}: expected euclidean or translation")


@dataclass
class _Frame:
    """One frame as the estimator keeps it (``CameraOdometry._prepared``); what is not always needed
    is made when first asked for."""

    gray: np.ndarray  # grey, flattened, CLAHE (``prepare``)
    spread: float  # standard deviation of ``gray``
    level: float  # the raw frame's mean level
    key: tuple  # stamp, shape and a pixel sample: the cache key, and the light pattern's
    features: np.ndarray | None = None  # ``_features``
    features_n: np.ndarray | None = None  # ... undistorted, normalised
    dense: np.ndarray | None = None  # the ECC frame (``_dense``)
    small: np.ndarray | None = None  # small grey frame for the faint-ice alignment (``_small``)


@dataclass
class _Keyframe:
    """A keyframe and its features' tracks up to the newest frame (arrays over all its features; NaN
    once lost)."""

    t: float
    gray: np.ndarray
    pts: np.ndarray  # N x 2, px, in the keyframe
    pts_n: np.ndarray  # ... undistorted, normalised
    last: np.ndarray  # N x 2, in the newest frame tracked
    before: np.ndarray  # N x 2, in the frame before that (the velocity of the prediction)
    t_last: float
    index_last: int | None
    T_last: np.ndarray  # body motion keyframe -> newest frame
    frames: int = 0
    expired: bool = False
    fit_last: tuple | None = None  # the plane fit's camera (R, t), keyframe -> newest frame
    dense: Callable[[], np.ndarray] | None = None  # the keyframe's ECC frame, made when first needed (``refine: ecc``)


@dataclass
class _FaintKeyframe:
    """The keyframe of the faint-ice alignment: its flattened frame and the last fits against it."""

    t: float
    image: np.ndarray  # flattened, undistorted, resized (``camera.faint``)
    t_last: float
    index_last: int | None
    T_last: np.ndarray = field(default_factory=lambda: np.eye(4))  # body motion keyframe -> newest frame
    W_last: np.ndarray | None = None  # the warp keyframe -> newest frame, and the one before
    W_before: np.ndarray | None = None
    fit_last: tuple | None = None
    frames: int = 0


def with_ice_view(mask: np.ndarray | None, K: CameraIntrinsics, R_body_camera: np.ndarray,
                  min_elevation: float) -> np.ndarray | None:
    """``mask`` (non-zero: no features; None: none) with every pixel whose ray, for a level body, rises
    less than ``min_elevation`` rad above the horizontal also masked; None when nothing is masked."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(float)
    x, y = K.undistort((u.ravel() - K.cx) / K.fx, (v.ravel() - K.cy) / K.fy, tol=1e-12)
    rays = R_body_camera @ np.vstack([x, y, np.ones_like(x)])  # body frame, z down
    low = (-rays[2] < np.sin(min_elevation) * np.linalg.norm(rays, axis=0)).reshape(K.height, K.width)
    if not low.any():
        return mask
    out = np.zeros((K.height, K.width), np.uint8) if mask is None else mask.copy()
    out[low] = 255
    return out


def rejected(t0, t1, why, n=0, model=""):
    return Motion.rejected(t0, t1, why, axes=ALL_AXES.copy(), inliers=n, scale_known=False, extra={"model": model})


#: ``rotation_model: auto`` fits turns for a camera whose optical axis rises less than this above level
ROTATION_MODEL_ELEVATION_DEG = 45.0


#: m/s, ``sway_heave_rate`` auto for a forward camera.  Measured 2026-12-25 (benchmarks/camera_reference.py
#: --set sway_heave_rate=R, forward camera alone, max accumulated yaw % of rotation; ice first-year /
#: multi-year / platelet / frazil): off 20.50 / 0.141 / 0.618 / 0.188, s-curve 377 m 12.95 (metric x / y
#: 44.0 / 33.6 % of distance); 0.02 on sway and heave 8.59 / 0.174 / 0.248 / 0.128, s-curve 6.67 (12.8 /
#: 11.5).  Sway alone: 0.02 4.84 / 0.185 / 0.272 / 0.127, s-curve 8.41 (19.3 / 18.1); 0.05 - / 0.114 /
#: 0.432 / 0.188, s-curve 10.03; 0.01 platelet 0.302.  The plane's rms gate (``plane_rms_px``) rejects
#: more pairs once they may not slide (their tracks are bridged instead of taken as a yaw): valid pairs
#: first-year 86.8 -> 48.8 %, s-curve 96.3 -> 90.3 %.
FORWARD_SWAY_HEAVE_RATE = 0.02
_SWAY_HEAVE_AXES = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # body y and z


def _looks_forward(R_body_camera: np.ndarray) -> bool:
    """Whether the camera's optical axis rises less than ``ROTATION_MODEL_ELEVATION_DEG`` above level."""
    axis = R_body_camera @ np.array([0.0, 0.0, 1.0])  # optical axis in the body (z down)
    return float(np.degrees(np.arcsin(np.clip(-axis[2], -1.0, 1.0)))) < ROTATION_MODEL_ELEVATION_DEG


def _sway_heave_rate(setting: float | None, R_body_camera: np.ndarray) -> float:
    """The plane fit's sway and heave prior (m/s, 0: none) of ``sway_heave_rate`` (None: auto)."""
    if setting is None:
        return FORWARD_SWAY_HEAVE_RATE if _looks_forward(R_body_camera) else 0.0
    if setting < 0:
        raise ConfigError(f"camera sway_heave_rate {setting!r}: expected a speed >= 0 (m/s), or none for auto")
    return float(setting)


def _rotation_model_on(setting, R_body_camera: np.ndarray) -> bool:
    """Whether pairs may be fitted as turns on the spot: ``on`` / ``off`` (or True / False), or ``auto``:
    for a camera looking less than ``ROTATION_MODEL_ELEVATION_DEG`` up.  Measured 2026-12-24, 360 deg
    yaw-only, max accumulated yaw % of rotation (benchmarks/camera_reference.py, fusion_reference.py):
    forward camera alone, ice first-year / multi-year / platelet / frazil, off -> on: 20.48 / 0.668 /
    0.745 / 0.629 -> 20.48 / 0.141 / 0.636 / 0.188; up camera fused with the sonar (4 ice x seeds 0-2):
    at or below the better sensor on 10 of 12 off, 4 of 12 on (frazil seed 0 fused 0.029 -> 0.101
    against the sonar's 0.033), though the up camera alone was as good either way (on - off, % of
    rotation: first-year +0.11 / +0.02 / -0.17, multi-year -0.11 / +0.06 / +0.04, platelet -0.02 /
    +0.03 / -0.03, frazil -0.03 / -0.03 / -0.06)."""
    if isinstance(setting, bool):
        return setting
    if setting in ("on", "off"):
        return setting == "on"
    if setting != "auto":
        raise ConfigError(f"camera rotation_model {setting!r}: expected auto, on or off")
    return _looks_forward(R_body_camera)


class CameraOdometry:
    """``estimate(img0, img1, t0, t1, altitude)`` -> Motion of the body (in the body at t0)."""

    _whiten = False  # class defaults: an estimator checkpointed before these existed still loads
    _tensor: tuple | None = None

    methods = ("essential", "homography", "auto")

    def __init__(self, intrinsics: CameraIntrinsics, T_body_camera: np.ndarray, method: str = "auto",
                 static_mask: np.ndarray | None = None, **params):
        if method not in self.methods:
            raise ConfigError(f"camera method {method!r}: expected one of {', '.join(self.methods)}")
        self.K, self.T_bc, self.method = intrinsics, np.asarray(T_body_camera, float), method
        self.p = CameraOdometryParams(**params)
        self.clahe = self.new_clahe()
        static_mask = with_ice_view(static_mask, intrinsics, self.T_bc[:3, :3], np.radians(self.p.ice_min_elevation_deg))
        if static_mask is not None and self.p.image_scale != 1.0:
            static_mask = cv2.resize(static_mask, None, fx=self.p.image_scale, fy=self.p.image_scale, interpolation=cv2.INTER_NEAREST)
        self.mask = static_mask
        self._turns = _rotation_model_on(self.p.rotation_model, self.T_bc[:3, :3])
        self._sway_heave = _sway_heave_rate(self.p.sway_heave_rate, self.T_bc[:3, :3])
        self._whiten = (_looks_forward(self.T_bc[:3, :3]) if self.p.track_whitening is None
                        else bool(self.p.track_whitening))
        sc = self.p.image_scale
        self._win = max(5, int(round(self.p.win * sc)) | 1)  # in the resized frame
        self._min_distance = max(2, int(round(self.p.min_distance * sc)))
        self._cache: dict = {}
        self._tensor: tuple | None = None  # (image, its structure tensor): ``_whitening``
        self._kf: _Keyframe | None = None
        self._step: tuple | None = None  # (t, index) of the newest frame and the tracks of the pair into it (``_image_step``)
        self._undistort: dict = {}  # per scale: the ECC frames' undistortion maps and mask, made when first needed
        self._flat = SequenceFlat(self.p.faint_frames, self.p.faint_min_frames)
        self._fkf: _FaintKeyframe | None = None
        self.seconds: Counter = Counter()  # per stage, over this estimator's life (benchmarks/bench_camera_odometry.py)

    def parameters(self) -> dict:
        """Every parameter this estimator runs with, the automatic ones as this camera resolved them
        (``rotation_model`` on / off, ``sway_heave_rate`` in m/s).  The track whitening's are left out
        when it is off: such a table is what tables made before it existed are (``pipeline.odometry_out_of_date``
        compares them)."""
        out = {"method": self.method, **asdict(self.p), "rotation_model": "on" if self._turns else "off",
               "sway_heave_rate": self._sway_heave, "track_whitening": self._whiten}
        if not self._whiten:
            for k in ("track_whitening", "track_tensor_blur", "track_floor"):
                out.pop(k)
        return out

    # --- front end ------------------------------------------------------------------------------
    def prepare(self, img: np.ndarray, clahe=None) -> np.ndarray:
        """The frame as the tracker sees it: grey, resized, flattened, CLAHE.  ``clahe``: an OpenCV
        CLAHE object of the same settings, for another thread (one object is not shared between threads)."""
        c = time.perf_counter()
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        sc = self.p.image_scale
        if sc != 1.0:
            g = cv2.resize(g, None, fx=sc, fy=sc, interpolation=cv2.INTER_AREA)
        if self.p.flatten_sigma > 0:
            f = g.astype(np.float32)
            g = cv2.convertScaleAbs(f / (wide_blur(f, self.p.flatten_sigma * sc) + 1.0), alpha=128.0)
        g = (clahe or self.clahe).apply(g)
        self.seconds["preprocess"] += time.perf_counter() - c
        return g

    def features(self, g: np.ndarray) -> np.ndarray:
        """Shi-Tomasi corners, at most max_features / buckets per cell of a bucket grid (full-frame px)."""
        c0 = time.perf_counter()
        H, W = g.shape
        bx, by = self.p.buckets
        per = max(4, self.p.max_features // (bx * by))
        out = []
        for j in range(by):
            for i in range(bx):
                x0, x1 = i * W // bx, (i + 1) * W // bx
                y0, y1 = j * H // by, (j + 1) * H // by
                m = None if self.mask is None else (self.mask[y0:y1, x0:x1] == 0).astype(np.uint8) * 255
                c = cv2.goodFeaturesToTrack(g[y0:y1, x0:x1], per, self.p.quality, self._min_distance, mask=m)
                if c is not None:
                    out.append(c.reshape(-1, 2) + [x0, y0])
        self.seconds["features"] += time.perf_counter() - c0
        return self._full(np.vstack(out)).astype(np.float32) if out else np.empty((0, 2), np.float32)

    def _full(self, px):
        """Working-image px -> full-frame px (pixel centres at integers in both)."""
        sc = self.p.image_scale
        return px if sc == 1.0 else (px + 0.5) / sc - 0.5

    def _work(self, px):
        sc = self.p.image_scale
        return px if sc == 1.0 else (px + 0.5) * sc - 0.5

    def new_clahe(self):
        """A CLAHE object of this estimator's settings (``prepare`` on another thread)."""
        return cv2.createCLAHE(clipLimit=self.p.clahe_clip, tileGridSize=(self.p.clahe_tiles, self.p.clahe_tiles))

    def fits(self, img: np.ndarray) -> bool:
        """Whether a frame has the calibration's size."""
        return img.shape[:2] == (self.K.height, self.K.width)

    def prime(self, img: np.ndarray, t: float, gray: np.ndarray) -> None:
        """Hand over the frame's ``prepare`` image, computed ahead (another thread) or once for
        odometry and mapping together."""
        self._prepared(img, t, gray)

    def _prepared(self, img, t, gray=None) -> _Frame:
        """The frame's ``_Frame``, made once (``gray``: its prepared grey frame when already made)."""
        key = (t, img.shape, hash(img[::17, ::11].tobytes()))
        hit = self._cache.get(key)
        if hit is None:
            g = self.prepare(img) if gray is None else gray
            level = cv2.mean(img)[:img.shape[2] if img.ndim == 3 else 1]
            hit = self._cache[key] = _Frame(g, float(cv2.meanStdDev(g)[1][0, 0]), float(np.mean(level)), key)
            while len(self._cache) > 3:
                self._cache.pop(next(iter(self._cache)))
        return hit

    def _features(self, hit: _Frame) -> tuple[np.ndarray, np.ndarray]:
        """The frame's features, px and undistorted normalised."""
        if hit.features is None:
            hit.features = self.features(hit.gray)
            hit.features_n = self.normalised(hit.features)
        return hit.features, hit.features_n

    def _dense(self, hit: _Frame, img: np.ndarray) -> np.ndarray:
        """The frame's ECC image: ``dense_image``, undistorted to the pinhole of the same K."""
        if hit.dense is None:
            c = time.perf_counter()
            mx, my, _ = self._ecc_maps()
            hit.dense = cv2.remap(dense_image(img, self.p.ecc_scale, self.p.flatten_sigma), mx, my, cv2.INTER_LINEAR)
            self.seconds["dense"] += time.perf_counter() - c
        return hit.dense

    def _ecc_maps(self, scale: float | None = None):
        """Maps from the undistorted ECC frame (resized by ``scale``, default ``ecc_scale``) to the
        distorted one (the lens model's own ``distort``, whatever the model), and the mask of pixels
        that count (inside the frame, off the vehicle's structure, away from the border)."""
        s = self.p.ecc_scale if scale is None else scale
        if s not in self._undistort:
            K = self.K
            h, w = int(round(K.height * s)), int(round(K.width * s))
            v, u = np.mgrid[0:h, 0:w].astype(float)
            x = ((u + 0.5) / s - 0.5 - K.cx) / K.fx
            y = ((v + 0.5) / s - 0.5 - K.cy) / K.fy
            xd, yd = K.distort(x, y)
            mx = ((K.fx * xd + K.cx + 0.5) * s - 0.5).astype(np.float32)
            my = ((K.fy * yd + K.cy + 0.5) * s - 0.5).astype(np.float32)
            b = 6
            ok = (mx >= b) & (mx < w - 1 - b) & (my >= b) & (my < h - 1 - b)
            if self.mask is not None:
                m = cv2.resize(self.mask, (w, h), interpolation=cv2.INTER_NEAREST)
                ok &= cv2.remap(m, mx, my, cv2.INTER_NEAREST) == 0
            self._undistort[s] = (mx, my, ok.astype(np.uint8))
        return self._undistort[s]

    def track(self, g0, g1, pts, guess=None):
        """Pyramidal LK of ``pts`` from g0 into g1 (from ``guess`` when given) with the forward-backward
        check; returns the tracked points of g0 and where they are in g1, and which of ``pts`` they are."""
        iters, eps = (self.p.lk_iters, self.p.lk_eps) if guess is not None else (self.p.lk_iters_cold, self.p.lk_eps_cold)
        lk = dict(winSize=(self._win, self._win), maxLevel=self.p.levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iters, eps))
        c = time.perf_counter()
        full = np.asarray(pts, np.float32)
        pts = np.ascontiguousarray(self._work(full), np.float32).reshape(-1, 1, 2)
        if guess is None:
            p1, s1, _ = cv2.calcOpticalFlowPyrLK(g0, g1, pts, None, **lk)
        else:
            p1, s1, _ = cv2.calcOpticalFlowPyrLK(g0, g1, pts, np.ascontiguousarray(self._work(guess), np.float32).reshape(-1, 1, 2),
                                                 flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        back, s2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, pts.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        p1 = self._full(p1.reshape(-1, 2))
        fb = np.linalg.norm(self._full(back.reshape(-1, 2)) - full, axis=1)
        H, W = self.K.height, self.K.width
        ok = (s1.ravel() == 1) & (s2.ravel() == 1) & (fb < self.p.fb_max)
        ok &= (p1[:, 0] >= 0) & (p1[:, 0] < W) & (p1[:, 1] >= 0) & (p1[:, 1] < H)
        self.seconds["LK"] += time.perf_counter() - c
        return full[ok], p1[ok], np.flatnonzero(ok)

    def normalised(self, px: np.ndarray) -> np.ndarray:
        xd = (px[:, 0] - self.K.cx) / self.K.fx
        yd = (px[:, 1] - self.K.cy) / self.K.fy
        x, y = self.K.undistort(xd, yd, tol=1e-15)
        return np.column_stack([x, y])

    # --- motion ---------------------------------------------------------------------------------
    def estimate(self, img0, img1, t0: float, t1: float, altitude: float | None = None,
                 index: int | None = None) -> Motion:
        """Motion between two frames.  ``index``: img0's frame number in its stream, when the frames
        come in stream order: a keyframe is then taken at every multiple of ``keyframe_max``."""
        p = self.p
        if img0 is None or img1 is None or img0.shape != img1.shape or not self.fits(img0):
            self._kf = self._fkf = self._step = None
            return rejected(t0, t1, "frame missing or of the wrong size")
        h0, h1 = self._prepared(img0, t0), self._prepared(img1, t1)
        if min(h0.spread, h1.spread) < 2.0 or min(h0.level, h1.level) < 3 or max(h0.level, h1.level) > 250:
            self._kf = self._fkf = self._step = None
            return rejected(t0, t1, "black, saturated or featureless frame")
        faint = self._faint_on()
        if faint:  # every frame of the stream goes into the light pattern's window, in order
            self._flat.push(h0.key, self._small(h0, img0))
            self._flat.push(h1.key, self._small(h1, img1))
        m = self._sparse(h0, h1, img0, img1, t0, t1, altitude, index)
        m.extra.pop("_tracks", None)
        self._step = self._image_step(m.extra.pop("_step", None), t1, index) if m.valid else None
        # on faint ice the whole-frame alignment replaces a rejected sparse fit, and a weak one that ECC
        # did not refine (translating: rendered first-year pairs, the few valid sparse fits had 25-36
        # inliers and step errors of -45 % mean; refined turns are good, 0.23 % of 360 deg)
        if faint and not (m.valid and (m.extra.get("refine") == "ecc" or m.inliers >= p.faint_replace_inliers)):
            d = self._faint_pair(h0, h1, t0, t1, altitude, index)
            if d.valid:
                d.extra["sparse"] = m.reason or f"replaced ({m.inliers} inliers, not refined)"
                return d
            if not m.valid:
                m.reason += f"; dense: {d.reason}"
        if faint:
            self._fkf = None
        return m

    def _sparse(self, h0, h1, img0, img1, t0, t1, altitude, index) -> Motion:
        """The pair from tracked features: against the keyframe when it can serve, else frame to frame."""
        p = self.p
        dense = p.refine == "ecc" and self.method != "essential"
        # the ECC frames, made only when a pair is refined (most translating pairs are not): _dense caches them
        d0 = (lambda: self._dense(h0, img0)) if dense else None
        d1 = (lambda: self._dense(h1, img1)) if dense else None
        if p.keyframe_max > 0 and self.method != "essential":
            kf = self._kf
            if kf is not None and not kf.expired and self._continues(kf, t0, index):
                m = self._from_keyframe(kf, h1.gray, t0, t1, altitude, index, d1)
                if m is not None:
                    return m
            m = self._pair(h0, h1, t0, t1, altitude, d0, d1, index)
            self._kf = None
            if m.valid and m.scale_known:
                self._new_keyframe(h0.gray, t0, m, t1, index, d0)
            return m
        return self._pair(h0, h1, t0, t1, altitude, d0, d1, index)

    def _image_step(self, step, t1: float, index: int | None):
        """(t1, index of t1, the tracks of the pair just estimated, px in both frames): what predicts
        the next frame-to-frame pair; None when there are too few.  Its homography is fitted only when
        a pair asks for it (``_predicted``): most pairs after a keyframe pair are keyframe pairs too."""
        if not self.p.predict or step is None:
            return None
        a0, a1 = (np.asarray(a, np.float32) for a in step)
        ok = np.isfinite(a0).all(axis=1) & np.isfinite(a1).all(axis=1)
        if ok.sum() < self.p.min_tracks:
            return None
        return t1, None if index is None else index + 1, a0[ok], a1[ok]

    def _predicted(self, pts: np.ndarray, t0: float, index: int | None) -> np.ndarray | None:
        """Where ``pts`` of the frame at t0 are expected in the next frame: the image motion of the
        pair into t0 again (constant image velocity), when that pair was estimated just before and
        ``index`` is not a multiple of ``keyframe_max`` (so that a replay from there is exact); else None."""
        st, k = self._step, self.p.keyframe_max
        if st is None or st[0] != t0 or k <= 0 or (index is not None and (st[1] != index or index % k == 0)):
            return None
        H = self._step_homography(st)
        if H is None:
            return None
        return cv2.perspectiveTransform(np.asarray(pts, np.float32).reshape(-1, 1, 2), H).reshape(-1, 2)

    @staticmethod
    def _step_homography(step) -> np.ndarray | None:
        """The pixel homography of an ``_image_step``'s tracks (a prediction: LK refines it)."""
        return cv2.findHomography(step[2], step[3], cv2.RANSAC, 2.0, maxIters=200)[0]

    def _continues(self, kf, t0: float, index: int | None) -> bool:
        """Whether keyframe ``kf`` (sparse or faint) serves the pair starting at ``t0``: it was fitted up
        to that frame, has frames left, and ``index`` is not a multiple of ``keyframe_max``."""
        k = self.p.keyframe_max
        return (kf.t_last == t0 and kf.frames < k
                and (index is None or (kf.index_last == index and index % k != 0)))

    def replay_from(self, index: int) -> int:
        """The first frame from which the pairs up to (index, index + 1) must be estimated to give that
        pair exactly what an uninterrupted stream gives it (its keyframe is never older)."""
        p = self.p
        chained = p.keyframe_max > 0 and (self.method != "essential" or p.predict)  # keyframes or predictions
        r = index - index % p.keyframe_max if chained else index
        if self._faint_on():  # the light pattern of that keyframe's frame: the frames before it
            r = max(0, r - p.faint_frames)
        return r

    def _pair(self, h0, h1, t0, t1, altitude, d0=None, d1=None, index=None) -> Motion:
        """Frame to frame: img0's features tracked into img1 (refined with the ECC frames d0(), d1() when given)."""
        p = self.p
        f0, f0_n = self._features(h0)
        if len(f0) < p.min_tracks:
            return rejected(t0, t1, f"too few features ({len(f0)})", len(f0))
        a0, a1, which = self.track(h0.gray, h1.gray, f0, self._predicted(f0, t0, index))
        if len(a0) < p.min_tracks:
            return rejected(t0, t1, f"too few tracks ({len(a0)} of {len(f0)})", len(a0))
        n0, n1 = f0_n[which], self.normalised(a1)
        m = self._fit(a0, a1, n0, n1, t0, t1, altitude, whiten=self._whitening(h0.gray, a0))
        if d0 is not None:
            m = self._refined(m, d0, d1, n0, n1, t0, t1, altitude)
        if m.valid and self.p.keyframe_max > 0:
            m.extra["_tracks"] = (f0, f0_n, which, a1)
        m.extra["_step"] = (a0, a1)
        return m

    def _new_keyframe(self, g0, t0, m: Motion, t1, index, dense=None) -> None:
        """img0 becomes the keyframe; the pair just fitted is its first tracked frame.  It keeps only the
        features that pair tracked: its share left (``keyframe_min_ratio``) counts those the ice lets
        be tracked, not those detected on noise (a forward camera's far ice lost 40 % of its features
        at the first frame, and every keyframe expired at its second)."""
        f0, f0_n, which, a1 = m.extra.pop("_tracks")
        f0, f0_n = f0[which], f0_n[which]
        self._kf = _Keyframe(t0, g0, f0, f0_n, np.asarray(a1, np.float32), f0.copy(), t1,
                             None if index is None else index + 1, m.T.copy(), 1, fit_last=m.extra.get("_fit"), dense=dense)
        self._check_keyframe(self._kf)

    def _check_keyframe(self, kf: _Keyframe) -> None:
        alive = np.isfinite(kf.last[:, 0])
        moved = np.linalg.norm(kf.last[alive] - kf.pts[alive], axis=1)
        kf.expired = (alive.sum() < max(2 * self.p.min_tracks, self.p.keyframe_min_ratio * len(kf.pts))
                      or (moved.size and float(np.median(moved)) > self.p.keyframe_max_px))

    def _from_keyframe(self, kf: _Keyframe, g1, t0, t1, altitude, index, d1=None) -> Motion | None:
        """The pair (kf.t_last, t1) as the difference of two fits against the keyframe; None when the
        keyframe cannot serve (the caller then estimates the pair frame to frame)."""
        p = self.p
        alive = np.flatnonzero(np.isfinite(kf.last[:, 0]))
        guess = 2.0 * kf.last[alive] - kf.before[alive]  # constant image velocity
        guess = np.where(np.isfinite(guess), guess, kf.last[alive])
        a0, a1, which = self.track(kf.gray, g1, kf.pts[alive], guess)
        if len(a0) < p.min_tracks:
            return None
        n0, n1 = kf.pts_n[alive[which]], self.normalised(a1)
        m_k = self._fit(a0, a1, n0, n1, kf.t, t1, altitude, start=kf.fit_last, whiten=self._whitening(kf.gray, a0))
        if d1 is not None and kf.dense is not None:
            m_k = self._refined(m_k, kf.dense, d1, n0, n1, kf.t, t1, altitude, start=kf.fit_last)
        if not m_k.valid or not m_k.scale_known:
            return None
        T = se3_inverse(kf.T_last) @ m_k.T
        k = kf.frames + 1
        cov = None if m_k.covariance is None else m_k.covariance / k ** p.keyframe_cov_power
        extra = {kk: v for kk, v in m_k.extra.items() if not kk.startswith("_")}
        extra.update({"keyframe": kf.t, "keyframe_frames": k})
        if p.tilt_min_frames and k >= p.tilt_min_frames and "_up" in m_k.extra:
            extra["ice_up"] = m_k.extra["_up"]  # the ice plane's normal in the body at t1 (toward the ice)
        before = kf.last.copy()
        last = np.full(kf.pts.shape, np.nan, np.float32)
        last[alive[which]] = a1
        kf.before, kf.last, kf.T_last, kf.t_last, kf.frames = before, last, m_k.T, t1, k
        kf.fit_last = m_k.extra.get("_fit")
        kf.index_last = None if index is None else index + 1
        self._check_keyframe(kf)
        extra["_step"] = (before[alive[which]], a1)
        return Motion(t0=t0, t1=t1, T=T, axes=ALL_AXES.copy(), scale_known=True, inliers=m_k.inliers,
                      covariance=cov, valid=True, extra=extra)

    def _refined(self, m: Motion, d0, d1, n0, n1, t0, t1, altitude, start=None) -> Motion:
        """A metric fit ``m`` of the tracks n0 -> n1 (undistorted, normalised) refined by ECC between
        the frames' ECC images (``d0()``, ``d1()``, made only for a pair that is refined): the pixel
        homography of the tracks' undistorted points, refined, sampled on a grid and fitted again.
        The covariance and inlier count stay the sparse fit's (the grid points are not
        measurements); ``m`` itself when ECC or the refit fails."""
        if not (m.valid and m.scale_known):
            return m
        p, K = self.p, self.K
        yaw = abs(float(matrix_to_euler_zyx(m.T[:3, :3])[0]))
        shift = float(np.linalg.norm(m.T[:2, 3])) / max(float(altitude or 1.0), 0.1)
        if yaw < p.ecc_rotation_share * (yaw + shift) or yaw == 0.0:
            m.extra["refine"] = "none: translation"
            return m
        c = time.perf_counter()
        f, cc = np.array([K.fx, K.fy]), np.array([K.cx, K.cy])
        u0, u1 = n0 * f + cc, n1 * f + cc
        H0, _ = cv2.findHomography(u0, u1, cv2.RANSAC, p.ransac_px)
        H, rho = (None, 0.0) if H0 is None else refine_homography(d0(), d1(), H0, p.ecc_scale, self._ecc_maps()[2],
                                                                 p.ecc_iterations, p.ecc_eps)
        mr = None
        if H is not None and rho < p.ecc_min_rho:
            self.seconds["dense"] += time.perf_counter() - c
            m.extra["refine"] = f"ecc rejected: correlation {rho:.2f} below {p.ecc_min_rho:.2f}"
            return m
        if H is not None:
            g0, g1 = grid_tracks(H, K.width, K.height, p.ecc_grid_px, p.ecc_grid_px)
            parallax = float(np.median(np.linalg.norm(g1 - g0, axis=1)))
            # the grid samples ECC's homography without noise: the model is the one the tracks chose
            mr = self._fit_normalised((g0 - cc) / f, (g1 - cc) / f, parallax, t0, t1, altitude, start,
                                      turn=m.extra.get("model") == "rotation")
        self.seconds["dense"] += time.perf_counter() - c
        if mr is None or not mr.valid or not mr.scale_known:
            m.extra["refine"] = "ecc failed" if mr is None else f"ecc refit rejected: {mr.reason}"
            return m
        mr.covariance, mr.inliers = m.covariance, m.inliers
        mr.extra = {**m.extra, "model": mr.extra.get("model"), "_fit": mr.extra.get("_fit"), "refine": "ecc", "ecc_rho": rho}
        if p.parallax_refit and mr.extra["model"] == "homography":
            c = time.perf_counter()
            mr = self._parallax_refit(mr, d0(), d1(), H)
            self.seconds["dense"] += time.perf_counter() - c
        return mr

    def _parallax_refit(self, m: Motion, d0, d1, H) -> Motion:
        """``m`` (a plane fit of ECC's homography ``H``) with its rotation and translation direction
        refitted to the epipolar constraint on the residual flow of the frames aligned by ``H``
        (``parallax_refit``); ``m`` as it is when too few residual tracks or the refit turns too far."""
        p, K = self.p, self.K
        R, t = m.extra["_fit"]
        if float(np.linalg.norm(t)) < 1e-9:
            m.extra["parallax"] = "none: no translation"
            return m
        a0, a1 = residual_tracks(d0, d1, H, p.ecc_scale, self._ecc_maps()[2], p.parallax_step, p.parallax_win)
        if len(a0) < p.parallax_min_tracks:
            m.extra["parallax"] = f"none: {len(a0)} residual tracks"
            return m
        f, cc = np.array([K.fx, K.fy]), np.array([K.cx, K.cy])
        R2, t2, rms, cov = refine_epipolar(R, t, (a0 - cc) / f, (a1 - cc) / f)
        turn = float(np.degrees(np.linalg.norm(log_so3(R2 @ R.T))))
        z = self.T_bc[:3, :3].T[:, 2]  # the body's z axis in the camera: its share of the rotation vector is the yaw
        m.extra.update({"parallax_change_deg": turn, "parallax_yaw_sd_deg": float(np.degrees(np.sqrt(z @ cov @ z)))})
        if turn > p.parallax_max_change_deg:
            m.extra["parallax"] = f"rejected: turned {turn:.3f} deg"
            return m
        if m.extra["parallax_yaw_sd_deg"] > p.parallax_max_yaw_sd_deg:
            m.extra["parallax"] = f"rejected: yaw sd {m.extra['parallax_yaw_sd_deg']:.4f} deg"
            return m
        m.T = self._to_body(R2, t2)
        m.extra.update({"parallax": "epipolar", "_fit": (R2, t2), "parallax_tracks": len(a0), "parallax_rms_px": rms * K.fx})
        return m

    # --- faint ice: whole-frame alignment against the learnt light pattern (``camera.faint``) ----
    def _faint_on(self) -> bool:
        """Whether pairs the sparse fit rejects get the faint-ice alignment: ``faint: dense``, a metric
        model, and a camera facing the ice."""
        if self.p.faint != "dense" or self.method == "essential":
            return False
        n_c, _ = self._plane_in_camera(1.0)
        return bool(n_c[2] >= np.cos(np.radians(self.p.faint_max_tilt_deg)))

    def _small(self, hit: _Frame, img: np.ndarray) -> np.ndarray:
        if hit.small is None:
            hit.small = faint.small_frame(img, self.p.faint_scale)
        return hit.small

    def _faint_image(self, hit: _Frame, flat: np.ndarray) -> np.ndarray:
        mx, my, _ = self._ecc_maps(self.p.faint_scale)
        return cv2.remap(faint.flattened(hit.small, flat, self.p.faint_smooth), mx, my, cv2.INTER_LINEAR)

    def _faint_pair(self, h0, h1, t0, t1, altitude, index) -> Motion:
        """The pair from the whole frames: against the faint keyframe when it can serve, else a new
        keyframe at img0; rejected with the reason when the alignment cannot be made or is not trusted."""
        p = self.p
        c = time.perf_counter()
        try:
            if altitude is None or not np.isfinite(altitude) or altitude <= 0:
                return rejected(t0, t1, "no altitude", 0, "dense")
            flat = self._flat.flat()
            if flat is None:
                return rejected(t0, t1, f"light pattern from {self._flat.count} of {p.faint_min_frames} frames", 0, "dense")
            d1 = self._faint_image(h1, flat)
            contrast = faint.contrast(d1, self._ecc_maps(p.faint_scale)[2])
            if contrast > p.faint_max_contrast:
                return rejected(t0, t1, f"contrast {contrast:.3f} above {p.faint_max_contrast:.3f}", 0, "dense")
            kf = self._fkf
            if kf is not None and self._continues(kf, t0, index):
                m = self._faint_fit(kf, d1, t0, t1, altitude, index)
                if m.valid:
                    return m
            kf = _FaintKeyframe(t0, self._faint_image(h0, flat), t0, index)
            m = self._faint_fit(kf, d1, t0, t1, altitude, index)
            self._fkf = kf if m.valid else None
            return m
        finally:
            self.seconds["faint"] += time.perf_counter() - c

    def _faint_fit(self, kf: _FaintKeyframe, d1, t0, t1, altitude, index) -> Motion:
        """Align d1 with the keyframe's frame; the pair (kf.t_last, t1) as the difference of two fits
        against the keyframe.  Updates ``kf`` when valid."""
        p = self.p
        mask = self._ecc_maps(p.faint_scale)[2]
        start = None if kf.W_last is None else 2.0 * kf.W_last - (kf.W_before if kf.W_before is not None else np.eye(2, 3))
        rot = p.faint_model == "euclidean"
        W, rho = faint.align(kf.image, d1, mask, start, p.faint_iterations, p.faint_eps, rot)
        if W is None:
            return rejected(t0, t1, "alignment did not converge", 0, "dense")
        if rho < p.faint_min_rho:
            return rejected(t0, t1, f"alignment correlation {rho:.2f} below {p.faint_min_rho:.2f}", 0, "dense")
        out = self._faint_motion(W, t0, t1, altitude, kf.fit_last)
        if out is None:
            return rejected(t0, t1, "the ice plane does not explain the alignment", 0, "dense")
        T_k, J, fit = out
        sy, st = p.faint_sigma_scale
        D = np.diag([sy, st, st])  # on the warp's (angle, tx, ty): the angle's error reaches x, y through the lever arm
        C = D @ faint.covariance(kf.image, d1, W, mask, p.faint_smooth, rot) @ D
        k = kf.frames + 1
        cov3 = J @ C @ J.T / k ** p.keyframe_cov_power
        if not np.all(np.isfinite(cov3)):
            return rejected(t0, t1, "alignment covariance is singular", 0, "dense")
        yaw_sd = float(np.degrees(np.sqrt(max(cov3[2, 2], 0.0))))
        if rot and yaw_sd > p.faint_max_yaw_sd_deg:
            return rejected(t0, t1, f"alignment too uncertain (yaw sd {yaw_sd:.2f} deg)", 0, "dense")
        T = se3_inverse(kf.T_last) @ T_k
        axes = [0, 1, 5] if rot else [0, 1]
        cov = np.full((6, 6), np.nan)
        cov[np.ix_(axes, axes)] = cov3[:len(axes), :len(axes)]
        kf.W_before, kf.W_last, kf.T_last, kf.t_last, kf.frames, kf.fit_last = kf.W_last, W, T_k, t1, k, fit
        kf.index_last = None if index is None else index + 1
        measured = np.zeros(6, bool)
        measured[axes] = True
        return Motion(t0=t0, t1=t1, T=T, axes=measured, scale_known=True, inliers=0, covariance=cov,
                      valid=True, extra={"model": "dense", "ecc_rho": rho, "keyframe": kf.t, "keyframe_frames": k})

    def _faint_motion(self, W, t0, t1, altitude, start=None):
        """Body motion of the Euclidean warp ``W`` (resized, undistorted frame) through the plane fit
        of the grid it moves, and the Jacobian of its (x, y, yaw) with respect to W's (angle, tx,
        ty); None when the plane fit fails."""
        p, K = self.p, self.K
        f, cc = np.array([K.fx, K.fy]), np.array([K.cx, K.cy])

        def fit(Wx, start):
            H = scaled_homography(np.vstack([Wx, [0.0, 0.0, 1.0]]), 1.0 / p.faint_scale)
            g0, g1 = grid_tracks(H, K.width, K.height, p.ecc_grid_px, p.ecc_grid_px)
            m = self._homography((g0 - cc) / f, (g1 - cc) / f, t0, t1, altitude, start)
            return m if m.valid else None

        def xy_yaw(T):
            return np.array([T[0, 3], T[1, 3], matrix_to_euler_zyx(T[:3, :3])[0]])

        m = fit(W, start)
        if m is None:
            return None
        base, f0 = xy_yaw(m.T), m.extra.get("_fit")
        J = np.empty((3, 3))
        for j, h in enumerate((1e-4, 0.05, 0.05)):  # angle (rad), tx, ty (px of the resized frame)
            a, dW = np.arctan2(W[1, 0], W[0, 0]) + (h if j == 0 else 0.0), W.copy()
            if j == 0:
                dW[:, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
            else:
                dW[j - 1, 2] += h
            mj = fit(dW, f0)
            if mj is None:
                return None
            J[:, j] = (xy_yaw(mj.T) - base) / h
        return m.T, J, f0

    def _fit(self, a0, a1, n0, n1, t0, t1, altitude, start=None, whiten=None) -> Motion:
        """The motion model(s) fitted to tracked pixel pairs a0 -> a1 (n0 -> n1: the same undistorted,
        normalised); ``start``: the plane fit's camera (R, t) to start from (the keyframe's previous
        frame), instead of every branch; ``whiten``: each track's whitening (``_whitening``) or None."""
        parallax = float(np.median(np.linalg.norm(a1 - a0, axis=1)))
        return self._fit_normalised(n0, n1, parallax, t0, t1, altitude, start, whiten=whiten)

    def _whitening(self, gray, a0) -> np.ndarray | None:
        """Each track's 2 x 2 whitening from the texture around its start ``a0`` (full-frame px) in
        ``gray`` (the working image it was tracked from), or None (``track_whitening`` off).  The
        structure tensor of the last image asked for is kept: a keyframe's serves all its frames."""
        if not self._whiten:
            return None
        c = time.perf_counter()
        if self._tensor is None or self._tensor[0] is not gray:
            blur = self.p.track_tensor_blur * self.p.image_scale
            self._tensor = (gray, aperture.structure_tensor(cv2.GaussianBlur(gray, (0, 0), blur) if blur > 0 else gray,
                                                            self._win))
        w = aperture.whitening(self._tensor[1], self._work(np.asarray(a0, float)), self.p.track_floor)
        self.seconds["whitening"] += time.perf_counter() - c
        return w

    def _fit_normalised(self, n0, n1, parallax, t0, t1, altitude, start=None, turn: bool | None = None,
                        whiten=None) -> Motion:
        """``_fit`` on undistorted normalised points; ``parallax``: the tracks' median length, px.
        ``auto`` skips the essential matrix when the plane's GRIC is already below the least the
        epipolar model's can be (its penalties alone, every residual zero): the plane would be
        chosen whatever the essential fit gave."""
        want_h = self.method in ("homography", "auto")
        c = time.perf_counter()
        mh = self._homography(n0, n1, t0, t1, altitude, start, turn, whiten) if want_h else None
        c2 = time.perf_counter()
        self.seconds["homography"] += c2 - c
        if self.method == "homography":
            return mh
        g_h = None
        if mh is not None and mh.valid:
            g_h, g_e_least = self._gric_h(n0, n1, mh), self._gric_e_least(len(n0))
            self.seconds["GRIC"] += time.perf_counter() - c2
            if g_h <= g_e_least:
                mh.extra.update({"gric_h": g_h, "gric_e_least": g_e_least})  # essential not fitted
                return mh
        c2 = time.perf_counter()
        me = self._essential(n0, n1, t0, t1, parallax)
        c3 = time.perf_counter()
        self.seconds["essential"] += c3 - c2
        if self.method == "essential":
            return me
        if g_h is not None and me.valid:
            g_e = self._gric_e(n0, n1, me)
            self.seconds["GRIC"] += time.perf_counter() - c3
            best = mh if g_h <= g_e else me
            best.extra.update({"gric_h": g_h, "gric_e": g_e})
            return best
        if mh.valid:
            return mh
        return me if me.valid else mh

    # Torr's geometric robust information criterion (Torr 1998) of the plane and the epipolar model
    # over all tracks (lower is better): residuals capped at the outlier level, plus a penalty for the
    # model's dimension (plane 2, epipolar 3) and its parameters (homography 8, essential 5)
    _GRIC_R = 4.0  # dimension of the data (two image points)

    def _gric_penalty(self, n: int, dim: int, params: int) -> float:
        r = self._GRIC_R
        return float(np.log(r) * dim * n + np.log(r * n) * params)

    def _gric_e_least(self, n: int) -> float:
        """The least GRIC the essential matrix can have over n tracks: its penalties alone."""
        return self._gric_penalty(n, 3, 5)

    def _gric_h(self, n0, n1, mh: Motion) -> float:
        return self._gric_transfer(n0, n1, mh.extra["_H"], 3 if mh.extra["model"] == "rotation" else 8)

    def _gric_transfer(self, n0, n1, H: np.ndarray, params: int) -> float:
        """GRIC of a point-to-point map ``n1 ~ H n0`` (a plane: 8 parameters; a rotation: 3)."""
        s2 = (self.p.gric_sigma_px / self.K.fx) ** 2
        X0 = np.column_stack([n0, np.ones(len(n0))])
        p = X0 @ H.T
        e_h = ((p[:, :2] / p[:, 2:3] - n1) ** 2).sum(1)
        return float(np.minimum(e_h / s2, 2 * (self._GRIC_R - 2)).sum()) + self._gric_penalty(len(n0), 2, params)

    def _gric_e(self, n0, n1, me: Motion) -> float:
        n = len(n0)
        s2 = (self.p.gric_sigma_px / self.K.fx) ** 2
        e_e = sampson_errors(me.extra["_E"], n0, n1) ** 2
        return float(np.minimum(e_e / s2, 2 * (self._GRIC_R - 3)).sum()) + self._gric_penalty(n, 3, 5)

    def _to_body(self, R_21: np.ndarray, t_21: np.ndarray) -> np.ndarray:
        """Body motion T_b0_b1 from the camera's point map X1 = R X0 + t."""
        T_c1_c0 = se3(R_21, t_21)
        return self.T_bc @ se3_inverse(T_c1_c0) @ se3_inverse(self.T_bc)

    def _essential(self, n0, n1, t0, t1, parallax) -> Motion:
        p = self.p
        if parallax < p.min_parallax_px:
            return rejected(t0, t1, f"parallax {parallax:.2f} px too small for the essential matrix", len(n0), "essential")
        f = self.K.fx
        E, inl = cv2.findEssentialMat(n0, n1, np.eye(3), method=cv2.USAC_DEFAULT, prob=0.999, threshold=p.ransac_px / f)
        if E is None or E.shape != (3, 3):
            return rejected(t0, t1, "no essential matrix", 0, "essential")
        inl = inl.ravel().astype(bool)
        if inl.sum() < p.min_inliers:
            return rejected(t0, t1, f"too few essential inliers ({int(inl.sum())})", int(inl.sum()), "essential")
        if inl.sum() < p.essential_min_inlier_ratio * len(inl):
            return rejected(t0, t1, f"essential inliers a small share of the tracks ({int(inl.sum())} of {len(inl)})",
                            int(inl.sum()), "essential")
        n_good, R, t, mask = cv2.recoverPose(E, n0[inl], n1[inl], np.eye(3))
        if n_good < p.min_cheirality_ratio * inl.sum():
            return rejected(t0, t1, f"only {n_good} of {int(inl.sum())} points in front of both views", int(n_good), "essential")
        yaw, pitch, roll = matrix_to_euler_zyx(R)
        if abs(np.degrees(roll)) > 90 or abs(np.degrees(pitch)) > 90 or abs(np.degrees(yaw)) > 90:
            return rejected(t0, t1, "decomposition gave a flipped rotation", int(n_good), "essential")
        T = self._to_body(R, t.ravel())
        T[:3, 3] /= max(np.linalg.norm(T[:3, 3]), 1e-12)  # unit translation, direction only
        return Motion(t0=t0, t1=t1, T=T, axes=ALL_AXES.copy(), scale_known=False, inliers=int(n_good),
                      covariance=None, valid=True, extra={"model": "essential", "parallax_px": parallax, "_E": E})

    def _plane_in_camera(self, altitude: float) -> tuple[np.ndarray, float]:
        """Ice plane normal (from the camera toward the ice) and distance, in the camera frame, for a
        level vehicle ``altitude`` metres below the ice (body origin)."""
        R_bc, p_bc = self.T_bc[:3, :3], self.T_bc[:3, 3]
        n_c = R_bc.T @ np.array([0.0, 0.0, -1.0])  # up in the body, seen from the camera
        d = altitude + p_bc[2]  # body z is down: a camera above the body origin is nearer the ice
        return n_c, d

    def _homography(self, n0, n1, t0, t1, altitude, start=None, turn: bool | None = None, whiten=None) -> Motion:
        """The plane model's fit; or the turn on the spot's (``rotation_model``) where GRIC prefers it,
        or where ``turn`` says so (True: the turn, False: the plane; a refit of a pair whose tracks
        already chose)."""
        p = self.p
        if altitude is None or not np.isfinite(altitude) or altitude <= 0:
            return rejected(t0, t1, "no altitude to the ice for the plane model", 0, "homography")
        n_c, d = self._plane_in_camera(altitude)
        # a ray meets the plane in front where it points toward it (a forward camera: the upper half)
        on_plane = (n0 @ n_c[:2] + n_c[2] > 0.02) & (n1 @ n_c[:2] + n_c[2] > 0.02)
        if d <= 0 or on_plane.sum() < p.min_inliers:
            return rejected(t0, t1, "the ice plane is not in front of the camera", int(on_plane.sum()), "homography")
        if not on_plane.all():
            n0, n1 = n0[on_plane], n1[on_plane]
            whiten = None if whiten is None else whiten[on_plane]
        f = self.K.fx
        H, inl = cv2.findHomography(n0, n1, cv2.USAC_FAST, p.ransac_px / f)  # its inliers only: the fit is our own
        if H is None:
            return rejected(t0, t1, "no homography", 0, "homography")
        inl = inl.ravel().astype(bool)
        if inl.sum() < p.min_inliers:
            return rejected(t0, t1, f"too few homography inliers ({int(inl.sum())})", int(inl.sum()), "homography")
        if start is None:
            _, Rs, ts, ns = cv2.decomposeHomographyMat(H, np.eye(3))
            # every branch facing the camera as a start; the plane's normal itself is known, not refitted
            starts = [(R, t.ravel() * d) for R, t, nn in zip(Rs, ts, ns) if float(nn.ravel() @ n_c) > 0]
        else:
            starts = [start]
        level = None
        if p.level_rate_deg > 0:
            level = (self.T_bc[:3, :3].T @ np.eye(3)[:, :2]).T  # body x (roll) and y (pitch) axes, camera frame
        dt = max(t1 - t0, 1e-3)
        body = (self.T_bc, _SWAY_HEAVE_AXES, self._sway_heave * dt) if self._sway_heave > 0 else None
        fit = fit_plane_motion(n0[inl], n1[inl], n_c, d, starts, np.radians(p.plane_tilt_deg), 1.0 / f, level,
                               np.radians(p.level_rate_deg) * dt if level is not None else None,
                               pure_rotation=start is None, body_prior=body,
                               whiten=None if whiten is None else whiten[inl])
        rms_px = fit.rms * f
        if not np.isfinite(rms_px) or rms_px > p.plane_rms_px:
            return rejected(t0, t1, f"the ice plane does not explain the tracks ({rms_px:.2f} px rms)", int(inl.sum()), "homography")
        cov = self._body_covariance(fit) * p.covariance_scale ** 2
        H_plane = fit.R + np.outer(fit.t, fit.normal) / d
        tried = {}
        if turn if turn is not None else (self._turns and self._could_be_a_turn(fit)):
            # the camera only turned (no translation the tracks can tell): the plane's translation and
            # tilt are then noise that trades against the rotation (a forward camera's far ice)
            x0, x1 = n0[inl], n1[inl]
            R_b, _, cov_turn = fit_turn(x0, x1, n_c, d, self.T_bc)
            H_turn = turn_homography(R_b, self.T_bc, n_c, d)
            g_rot, g_plane = self._gric_transfer(x0, x1, H_turn, 3), self._gric_transfer(x0, x1, H_plane, 8)
            tried = {"gric_rotation": g_rot, "gric_plane": g_plane}
            if turn or (turn is None and g_rot < g_plane):
                # the turn's own rotation covariance; the translation it says is none, as uncertain as
                # the plane fit's, and independent of the turn (the plane's yaw-sway trade is not this fit's)
                cov_r = np.zeros((6, 6))
                cov_r[:3, :3] = cov[:3, :3]
                cov_r[3:, 3:] = cov_turn * p.covariance_scale ** 2
                return Motion(t0=t0, t1=t1, T=se3(R_b, np.zeros(3)), axes=ALL_AXES.copy(), scale_known=True,
                              inliers=int(inl.sum()), covariance=cov_r, valid=True,
                              extra={"model": "rotation", "rms_px": rms_px, "_H": H_turn,
                                     "_fit": turn_camera_motion(R_b, self.T_bc), **tried})
        return Motion(t0=t0, t1=t1, T=self._to_body(fit.R, fit.t), axes=ALL_AXES.copy(), scale_known=True,
                      inliers=int(inl.sum()), covariance=cov, valid=True,
                      extra={"model": "homography", "rms_px": rms_px, "_H": H_plane, "_fit": (fit.R, fit.t),
                             "_up": self.T_bc[:3, :3] @ (fit.R @ fit.normal), **tried})

    #: chi-square of the plane fit's translation, beyond what turning on the spot moves the camera, by
    #: the fit's covariance times ``covariance_scale`` squared (as the motion's), above which the turn
    #: is not fitted: GRIC prefers the turn only below ~5 log(4n) (~33)
    _TURN_CHI2 = 100.0

    def _could_be_a_turn(self, fit) -> bool:
        """Whether the plane fit's translation is small enough for a turn on the spot to explain it."""
        dt = fit.t - turn_camera_motion(self._to_body(fit.R, fit.t)[:3, :3], self.T_bc)[1]
        try:
            return float(dt @ np.linalg.solve(fit.cov[3:, 3:], dt)) < self._TURN_CHI2 * self.p.covariance_scale ** 2
        except np.linalg.LinAlgError:
            return True

    def _body_covariance(self, fit) -> np.ndarray:
        """Covariance of the body motion (x, y, z, roll, pitch, yaw) from the plane fit's."""
        def axes(dp):
            T = self._to_body(fit.R @ exp_so3(dp[:3]), fit.t + dp[3:])
            yaw, pitch, roll = matrix_to_euler_zyx(T[:3, :3])
            return np.array([*T[:3, 3], roll, pitch, yaw])

        base = axes(np.zeros(6))
        J = np.empty((6, 6))
        for k in range(6):
            dp = np.zeros(6)
            dp[k] = 1e-7
            J[:, k] = (axes(dp) - base) / 1e-7
        return J @ fit.cov @ J.T
