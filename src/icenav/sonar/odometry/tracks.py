"""What every sonar estimator shares: frame preparation and the metric back end.

``prepare`` smooths a polar frame, divides out the sensor-fixed brightness envelope (elevation beam
pattern, incidence, TVG: it does not move with the ice and would pull any image matcher toward zero
motion) and masks the fan border, the near-field ringing and the water without returns.

``motion_from_tracks`` turns point correspondences between two polar frames, however they were
found (sparse LK, dense flow, an image warp), into a body motion: each point is mapped to the ice
plane with the altitude (this removes foreshortening), a weighted least-squares rigid motion is fitted
by SVD inside RANSAC (dissertation eq. 28-37), and the pair is rejected, with its reason, when too
few points agree or their residual spread is high.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ...core.errors import ConfigError
from ...core.geometry import matrix_to_euler_zyx, rot_z
from ...core.types import SONAR_AXES, Motion
from ..geometry import GroundRays, SonarGeometry, ground_rays, polar_to_ground, project_to_polar
from ..rigid import ransac_rigid
from .base import body_motion, ice_map, rigid_fit_covariance


@dataclass
class PrepParams:
    blur_sigma: float = 0.5  # light: speckle is the texture that is tracked (swept: 0.5-0.8 best, 2.0 doubles the yaw error)
    #: px along range (rows; ``blur_sigma`` is across beams).  Range speckle is critically sampled (the matched
    #: filter's 1.3-bin lobe) and LK's bilinear interpolation misreads sub-bin range motion on it: with
    #: 0.5 px a sway's -0.15..+0.15-bin range motions were read 13 % long (2x cubic upsampling: 28 %
    #: short), and the fit turned that into yaw, because on a 45 deg fan sway and yaw are nearly one
    #: direction: 1 deg turns 0.5 % short (tests/test_sonar_odometry.py).  Swept on the reference
    #: missions (benchmarks/sonar_reference.py --param range_blur_sigma=S), max accumulated error %:
    #:
    #:   S    yaw-only FY / MY / platelet / frazil   s-curve x / y / yaw   rectangle x / y   surge x / y
    #:   0.5  0.285 / 0.421 / 0.203 / 0.136         0.212 / 0.283 / 0.154  0.556 / 0.639      0.050 / 1.550
    #:   1.0  0.145 / 0.325 / 0.166 / 0.105         0.231 / 0.218 / 0.131  0.459 / 0.303      0.071 / 0.885
    #:   1.3  0.140 / 0.329 / 0.204 / 0.139         0.282 / 0.217 / 0.137  0.323 / 0.141      0.092 / 0.411
    #:   1.6  0.156 / 0.392 / 0.239 / 0.205         0.397 / 0.192 / 0.168  0.459 / 0.539      0.122 / 0.155
    #:
    #: More blur steadies the yaw while translating (surge final yaw 2.50, 1.72, 1.19, 0.69 deg) but
    #: scales x (surge, s-curve x grow) and, past 1.0-1.3, loses yaw turning on the spot
    range_blur_sigma: float = 1.3
    #: px; 0 keeps the raw brightness envelope.  With range_profile, max accumulated % (yaw-only FY / MY /
    #: platelet / frazil; s-curve x / y / yaw; rectangle x / y; surge x / y):
    #:   4   0.095 / 0.292 / 0.059 / 0.022; 0.212 / 0.226 / 0.126; 0.305 / 0.386; 0.050 / 0.800
    #:   6   0.105 / 0.286 / 0.071 / 0.019; 0.169 / 0.259 / 0.133; 0.413 / 0.126; 0.068 / 0.377
    #:   10  0.114 / 0.282 / 0.054 / 0.024; 0.355 / 0.354 / 0.172; 0.366 / 0.155; 0.086 / 0.385
    flatten_sigma: float = 6.0
    #: divide each row (range) by its mean over the beams first (the insonification compensation of FLS
    #: mosaicing, Hurtos et al. 2015, from the frame itself): the elevation pattern, TVG and incidence make
    #: a range envelope fixed to the sensor, which the local flattening leaves partly inside each LK
    #: window, holding tracks back toward zero motion.  Rendered flat-ice sways of 0.25 m: yaw error
    #: +-2.0 -> +-1.2 mdeg per pair (300 pairs); 1 deg turns 0.9967 -> 0.9983 of the turn.  On the
    #: reference missions (benchmarks/sonar_reference.py, max accumulated error %), off -> on:
    #:
    #:   yaw-only FY / MY / platelet / frazil   0.140 / 0.329 / 0.204 / 0.139 -> 0.105 / 0.286 / 0.071 / 0.019
    #:   s-curve x / y / yaw                    0.282 / 0.217 / 0.137 -> 0.169 / 0.259 / 0.133
    #:   rectangle x / y                        0.323 / 0.141 -> 0.413 / 0.126
    #:   surge x / y                            0.092 / 0.411 -> 0.068 / 0.377
    #:
    #: (the rectangle's sway-to-yaw coupling went 0.0026 -> 0.0001 deg per m of sway; its x is worse
    #: from yaw errors that follow the ice patches, not the motion)
    #: (The profile is used as it is: smoothing it along range by 10 rows made the missions worse, yaw-only
    #: 0.110 / 0.288 / 0.131 / 0.070 %, surge y 1.48; on the 48-beam ARIS sample it changed nothing beyond noise.)
    range_profile: bool = True
    near_skip: float = 0.6  # m beyond the first bin where near-field ringing lives (at most a tenth of the window)
    edge_beams: int = 4  # beams at each fan border left out
    signal_min: float = 4.0  # counts: only where the ice returns


@dataclass
class FitParams:
    ransac_threshold: float = 0.04  # m on the ice plane
    ransac_iterations: int = 300  # at most: it stops at the adaptive count (``rigid.hypotheses_needed``, 99.99 %)
    min_inliers: int = 20
    min_inlier_ratio: float = 0.25
    max_residual: float = 0.025  # m, weighted rms of the inliers
    #: tracks on speckle share errors, so the least-squares covariance is optimistic; measured on
    #: rendered pairs (benchmarks/sonar_methods.py): rms errors 3.2 mm, 3.0 mm, 0.028 deg against
    #: predicted 1.1 mm, 1.9 mm, 0.015 deg, i.e. a variance ratio of about 4
    covariance_scale: float = 4.0
    #: "pixel": the RANSAC inliers are refitted with each track's error ellipse on the ice plane (an
    #: isotropic error in the polar image, mapped through the projection: bearing errors grow with
    #: range, range errors with foreshortening); "plane": the plain weighted SVD of eq. 28-37.
    #: Max accumulated error on the reference missions (benchmarks/sonar_reference.py), plane -> pixel:
    #: s-curve 0.34/0.55/0.33 -> 0.21/0.28/0.15 %, yaw-only first-year 0.79 -> 0.29 %, frazil 0.24 ->
    #: 0.14 %, rectangle 0.61/0.72 -> 0.55/0.64 %; surge y 0.97 -> 1.55 % (worse)
    noise_model: str = "pixel"
    #: relative track error in (row, col) for "pixel"; (1, 2) gave surge 0.04/0.28 % but s-curve
    #: 0.42/0.68/0.43 % and first-year yaw 0.84 %
    pixel_sigma: tuple[float, float] = (1.0, 1.0)
    #: m, spread of the ice's relief about the plane at the altitude ("pixel" only; 0: flat ice).  A
    #: track on ice higher or lower than the plane is projected to the wrong place in both frames (the
    #: fan is tilted, so range and bearing both); its residual error is ``(R g0 - g1) dh`` (g: how its
    #: projection moves with the altitude), so each track's error ellipse gets
    #: ``relief_sigma^2 (R g0 - g1)(R g0 - g1)^T`` beside its pixel noise, whose scale is then taken
    #: from the SVD fit's residuals.  0.15 m is the spread of multi-year ice's 0.45 m domes; max
    #: accumulated error (benchmarks/sonar_reference.py), 0 -> 0.15:
    #:
    #:   s-curve x / y / yaw                    0.169 / 0.259 / 0.133 -> 0.092 / 0.114 / 0.100
    #:   surge x / y                            0.068 / 0.377 -> 0.094 / 0.299
    #:   rectangle x / y                        0.413 / 0.126 -> 0.380 / 0.236
    #:   yaw-only FY / MY / platelet / frazil   0.105 / 0.286 / 0.071 / 0.019 -> 0.062 / 0.272 / 0.036 / 0.073
    #:
    #: The pairs' yaw errors spread less on every mission (sd, mdeg: s-curve 10.3 -> 8.7, surge 8.6 ->
    #: 7.4, rectangle 12.9 -> 12.3, yaw-only multi-year 20.6 -> 16.4, first-year 4.5 -> 4.4); 0.1 and
    #: 0.3 gave s-curve 0.096 / 0.174 / 0.101 and 0.092 / 0.088 / 0.122, multi-year yaw 0.267 and 0.539.
    #: A larger range error instead (``pixel_sigma`` (2, 1)) made multi-year yaw 0.414, first-year 0.120.
    relief_sigma: float = 0.15
    #: (range bands, beam sectors) of the delete-one-block jackknife that bounds the covariance from
    #: below (:func:`block_jackknife_covariance`); fewer than 3 blocks: off.  Tracks in one region of the
    #: fan share their errors (relief, shadows, one patch of speckle), which the residuals of
    #: independent points cannot show: on the yaw-only multi-year mission the fit's yaw sd was 5.6 mdeg
    #: per pair against a real 17.0, and the yaw of the near and far halves of the tracks differed by
    #: 2 x 16.2 mdeg rms (random halves: 2 x 3.0).  NEES (x, y, yaw / yaw alone), off -> (2, 4):
    #: multi-year 3.89 / 8.50 -> 1.73 / 2.50, first-year 0.32 / 0.87 -> 0.29 / 0.78, platelet 0.29 / 0.77
    #: -> 0.27 / 0.70, frazil 0.25 / 0.64 -> 0.24 / 0.59.  Fused max accumulated error
    #: (benchmarks/fusion_reference.py --noise covariance): yaw-only multi-year (sonar 0.321 %, camera
    #: 0.234 %) 0.292 -> 0.227 %, platelet 0.062 -> 0.060, first-year and frazil unchanged; s-curve x / y /
    #: yaw 0.104 / 0.105 / 0.099 -> 0.104 / 0.104 / 0.099, with dropouts 0.097 / 0.094 / 0.095 -> 0.098 /
    #: 0.093 / 0.095; surge 0.097 / 0.373 % / 1.024 deg -> 0.097 / 0.369 / 1.017; rectangle 0.249 / 0.055 /
    #: 0.606 -> 0.247 / 0.052 / 0.601.  The sonar's own trajectory does not change; lk-rigid 95 -> 92
    #: pairs/s (benchmarks/bench_sonar_odometry.py).
    jackknife_blocks: tuple[int, int] = (2, 4)
    #: prior sd of the ice's slope across the fan, fitted with each pair's motion ("pixel" only;
    #: :func:`_fit_cross_slope`; 0: off), on pairs that turn less than ``ice_slope_max_turn`` deg per metre
    #: travelled (a turn and a cross slope move the tracks alike: fitted on every pair, or with the
    #: fan's height and along-fan slope too, the slope took the turns' yaw, yaw-only 0.04-0.3 -> 15 %
    #: of rotation with all three, s-curve yaw 0.094 -> 0.109 % with the cross slope at 0.03).  On a
    #: straight leg a sloping patch of ice read as yaw: sonar alone, max accumulated error
    #: (benchmarks/sonar_reference.py), off -> 0.01 / 0.03 / 0.06: surge x / y % / final yaw deg 0.093 /
    #: 0.378 / 1.03 -> 0.093 / 0.327 / 0.91, 0.092 / 0.289 / 0.80, 0.092 / 0.273 / 0.77; rectangle x / y %
    #: / yaw deg 0.280 / 0.115 / 0.69 -> 0.267 / 0.101 / 0.67 (every pair), 0.262 / 0.098 / 0.69, 0.281 /
    #: 0.119 / 0.76; the s-curve (always turning) and the yaw-only turns unchanged.  Per-pair yaw error
    #: mean on the surge's platelet ice -1.43 -> -0.76 mdeg, first-year -0.51 -> -0.12.
    #: Two Gauss-Newton iterations give the same figures as six (84 vs 77 pairs/s).
    ice_slope_sigma: float = 0.03
    ice_slope_max_turn: float = 1.0

    def __post_init__(self):
        if self.noise_model not in ("pixel", "plane"):
            raise ConfigError(f"sonar noise_model {self.noise_model!r}: expected pixel or plane")


def static_mask(g: SonarGeometry, p: PrepParams) -> np.ndarray:
    m = np.zeros((g.n_bins, g.n_beams), np.uint8)
    first = int(np.searchsorted(g.ranges, g.ranges[0] + min(p.near_skip, 0.1 * (g.ranges[-1] - g.ranges[0]))))
    m[first:, p.edge_beams:g.n_beams - p.edge_beams] = 255
    return m


def prepare(img: np.ndarray, p: PrepParams, fixed_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(flattened uint8 frame, uint8 mask of where the ice returns)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
    sx, sy = p.blur_sigma, p.range_blur_sigma
    # a zero sigma is no blur on that axis (a 1-tap kernel: OpenCV cannot size a kernel from sigma 0)
    blur = cv2.GaussianBlur(img, (0 if sx > 0 else 1, 0 if sy > 0 else 1), sx, sigmaY=sy) if max(sx, sy) > 0 else img
    signal = (blur >= p.signal_min).astype(np.uint8) * 255
    mask = cv2.erode(cv2.bitwise_and(signal, fixed_mask), np.ones((5, 5), np.uint8))
    if p.range_profile:
        blur = _divide_range_profile(blur, fixed_mask, p.signal_min)
    if p.flatten_sigma > 0:
        f = blur.astype(np.float32, copy=False)  # already float after the range profile
        env = cv2.GaussianBlur(f, (0, 0), p.flatten_sigma) + 2.0
        blur = cv2.convertScaleAbs(f / env, alpha=80.0)
    elif blur.dtype != np.uint8:
        blur = cv2.convertScaleAbs(blur)
    return blur, mask


def _divide_range_profile(img: np.ndarray, fixed_mask: np.ndarray, signal_min: float, floor: float = 0.05) -> np.ndarray:
    """``img`` with each row divided by its mean over the fan's beams, relative to the mean level of the
    rows with ice returns (mean above ``signal_min``); a row is never divided by less than ``floor``
    times that level (the far-range fade is flattened too; the water beyond it is raised at most 1 /
    ``floor``-fold, and no feature is taken there: the mask comes from the undivided frame)."""
    f = img.astype(np.float32)
    cols = fixed_mask.any(axis=0)
    prof = f[:, cols].mean(axis=1) if cols.any() else f.mean(axis=1)
    lit = prof >= signal_min
    if not lit.any():
        return f
    level = float(prof[lit].mean())
    return f / np.maximum(prof / level, floor)[:, None]


def predicted_tracks(g: SonarGeometry, cols_rows: np.ndarray, altitude: float, T_body: np.ndarray) -> np.ndarray:
    """Where features at polar (col, row) ``cols_rows`` (n, 2) of one frame appear in a frame taken after the
    body moved by ``T_body`` (4x4, its x, y and yaw used), for flat ice ``altitude`` above the sonar:
    mapped to the ice plane, moved by the inverse of the sonar's own motion (the body's, carried through
    the sonar's lever arm), projected back.  (n, 2) col, row; NaN where the ice is not seen."""
    cr = np.asarray(cols_rows, float).reshape(-1, 2)
    xy, ok = polar_to_ground(g, cr[:, 1], cr[:, 0], altitude)
    M = ice_map(g, float(T_body[0, 3]), float(T_body[1, 3]), float(matrix_to_euler_zyx(T_body[:3, :3])[0]))
    q = xy @ M[:2, :2].T + M[:2, 2]
    T = np.eye(4)
    T[:3, :3] = g.R_body_sonar
    rows, cols = project_to_polar(g, T, np.column_stack([q, np.full(len(q), -float(altitude))]))
    out = np.column_stack([cols, rows]).astype(float)
    out[~ok | (rows < 0) | (cols < 0)] = np.nan
    return out


def check_pair(g: SonarGeometry, img0, img1, t0: float, t1: float, altitude: float) -> Motion | None:
    """A rejected Motion when the inputs cannot give an estimate, else None."""
    if img0 is None or img1 is None or img0.shape != img1.shape or img0.shape[:2] != (g.n_bins, g.n_beams):
        return reject(t0, t1, "frame missing or of the wrong size")
    if not np.isfinite(altitude) or altitude <= 0:
        return reject(t0, t1, "no altitude to the ice")
    return None


def pair_rng(t0: float, t1: float) -> np.random.Generator:
    """RANSAC's random draws for one frame pair, seeded by its stamps: a pair's estimate never depends
    on which pairs came before it (a resumed run, a chunk of a long dive, give the same numbers)."""
    return np.random.default_rng([int(round(t0 * 1e6)) & 0xFFFFFFFF, int(round(t1 * 1e6)) & 0xFFFFFFFF])


def reject(t0: float, t1: float, why: str, n: int = 0) -> Motion:
    return Motion.rejected(t0, t1, why, axes=SONAR_AXES.copy(), inliers=n)


def motion_from_tracks(g: SonarGeometry, a0: np.ndarray, a1: np.ndarray, w: np.ndarray, altitude: float,
                       p: FitParams, rng: np.random.Generator, t0: float, t1: float, extra: dict | None = None) -> Motion:
    """Body motion from (n, 2) polar (col, row) correspondences with weights, or a rejection."""
    rays0, rays1 = ground_rays(g, a0[:, 1], a0[:, 0]), ground_rays(g, a1[:, 1], a1[:, 0])
    q0, v0 = rays0.on_ice(altitude)
    q1, v1 = rays1.on_ice(altitude)
    good = v0 & v1
    q0, q1, w = q0[good], q1[good], w[good]
    if len(q0) < p.min_inliers:
        return reject(t0, t1, f"too few tracks on the ice plane ({len(q0)})", len(q0))
    R, t, inl = ransac_rigid(q0, q1, p.ransac_threshold, p.ransac_iterations, rng, w)
    n_in = int(inl.sum())
    if n_in < p.min_inliers:
        return reject(t0, t1, f"too few inliers ({n_in} of {len(q0)})", n_in)
    if n_in < p.min_inlier_ratio * len(q0):
        return reject(t0, t1, f"inconsistent tracks: {n_in} of {len(q0)} agree", n_in)
    wi = w[inl]
    rays0, rays1 = rays0[good][inl], rays1[good][inl]
    if p.noise_model == "pixel":
        L = _pixel_information(g, q0[inl], q1[inl], a1[good][inl], wi, altitude, R, t, p.pixel_sigma,
                               rays=(rays0, rays1), relief_sigma=p.relief_sigma)
        R, t = _gauss_newton_rigid(q0[inl], q1[inl], L, R, t)
    else:
        L = wi[:, None, None] * np.eye(2)[None]
    q0, q1 = q0[inl], q1[inl]
    slope_k = None
    turn = abs(np.degrees(np.arctan2(R[1, 0], R[0, 0])))
    if p.noise_model == "pixel" and p.ice_slope_sigma > 0 and turn < p.ice_slope_max_turn * np.linalg.norm(t):
        R, t, slope, q0, q1, H4 = _fit_cross_slope(rays0, rays1, q0, altitude, L, R, t, p.ice_slope_sigma)
        # what not knowing the slope adds to (tx, ty, theta)
        slope_k = np.sqrt(np.maximum(1.0, np.diag(np.linalg.inv(H4))[[1, 2, 0]] / np.diag(np.linalg.inv(H4[:3, :3]))[[1, 2, 0]]))
        extra = {**(extra or {}), "ice_slope": slope}
    res = q0 @ R.T + t - q1
    sigma2 = float((wi * (res * res).sum(1)).sum() / wi.sum() / 2)
    rms = np.sqrt(sigma2)
    if rms > p.max_residual:
        return reject(t0, t1, f"residual spread {rms * 100:.1f} cm above {p.max_residual * 100:.1f} cm", n_in)
    # full covariance of the fit (the sway-yaw correlation matters on a narrow fan), never below a
    # floor (1 mm, 0.001 deg): a zero variance would become a hard constraint downstream
    cov = p.covariance_scale * rigid_fit_covariance(q0, R, wi, max(sigma2, 1e-8))
    if slope_k is not None:
        cov = cov * slope_k[:, None] * slope_k[None, :]
    if np.prod(p.jackknife_blocks) >= 3:
        cj = block_jackknife_covariance(q0, q1, L, R, t, spatial_blocks(a0[good][inl], *p.jackknife_blocks))
        if cj is not None:  # each axis at least as uncertain as the fit's regions disagree
            k = np.sqrt(np.maximum(1.0, np.diag(cj) / np.diag(cov)))
            cov = cov * k[:, None] * k[None, :]
    cov += np.diag([1e-6, 1e-6, np.radians(1e-3) ** 2])
    m = body_motion(g, R, t, t0, t1, cov, n_in)
    m.extra = {"residual": rms, **(extra or {})}
    return m


def _plane_jacobians(g: SonarGeometry, a: np.ndarray, altitude: float, h: float = 0.25) -> np.ndarray:
    """(n, 2, 2) d(x, y) / d(row, col) of the ice-plane projection at polar (col, row) points (central
    differences of ``polar_to_ground``)."""
    J = np.empty((len(a), 2, 2))
    for k, (dr, dc) in enumerate(((h, 0.0), (0.0, h))):
        qp, _ = ground_rays(g, a[:, 1] + dr, a[:, 0] + dc).on_ice(altitude)
        qm, _ = ground_rays(g, a[:, 1] - dr, a[:, 0] - dc).on_ice(altitude)
        J[:, :, k] = (qp - qm) / (2 * h)
    return J


def _pixel_information(g, q0, q1, a1, w, altitude, R, t, sigma=(1.0, 1.0),
                       rays: tuple[GroundRays, GroundRays] | None = None, relief_sigma: float = 0.0) -> np.ndarray:
    """(n, 2, 2) weighted inverse error ellipses of the tracks on the ice plane: ``J J^T`` (J: the
    projection's Jacobian at the track's end ``a1``, one pixel of error in row and column); with
    ``relief_sigma`` (m) and the tracks' ``rays`` at both ends, ``s^2 J J^T + relief_sigma^2 d d^T``, ``d = R g0 - g1``
    the residual one metre of relief makes (``g0``, ``g1``: the projection's altitude gradients at the ends) and ``s^2`` the
    pixel noise's scale from the fit ``(R, t)``'s residuals (at least 0.01 px: exact tracks leave none)."""
    J = _plane_jacobians(g, a1, altitude) * np.asarray(sigma, float)[None, None, :]
    C = J @ J.transpose(0, 2, 1) + 1e-8 * np.eye(2)
    if relief_sigma > 0 and rays is not None:
        r0 = q0 @ R.T + t - q1
        s2 = float((w * np.einsum("ni,nij,nj->n", r0, np.linalg.inv(C), r0)).sum() / (2 * w.sum()))
        d = rays[0].on_ice(altitude, altitude_gradient=True)[2] @ R.T - rays[1].on_ice(altitude, altitude_gradient=True)[2]
        C = max(s2, 1e-4) * C + relief_sigma ** 2 * d[:, :, None] * d[:, None, :]
    return np.linalg.inv(C) * w[:, None, None]


def _rigid_residuals(q0, q1, th, tt, n_extra: int = 0):
    """Residuals ``R(th) q0 + tt - q1`` (n, 2) and their Jacobian (n, 2, 3 + n_extra) in (theta, tx,
    ty), the ``n_extra`` further columns left zero for the caller's own parameters."""
    rp = q0 @ rot_z(th)[:2, :2].T
    A = np.zeros((len(q0), 2, 3 + n_extra))
    A[:, 0, 0], A[:, 1, 0] = -rp[:, 1], rp[:, 0]
    A[:, 0, 1] = A[:, 1, 2] = 1.0
    return rp + tt - q1, A


def _rigid_normal_terms(q0, q1, L, th, tt):
    """Per-point Gauss-Newton terms of ``q1 ~ R(th) q0 + tt`` in (theta, tx, ty): (n, 3, 3) ``A^T L A`` and
    (n, 3) ``A^T L r``."""
    r, A = _rigid_residuals(q0, q1, th, tt)
    LA = L @ A  # n x 2 x 3
    return np.einsum("nji,njl->nil", A, LA), np.einsum("nji,nj->ni", LA, r)


def _gauss_newton_rigid(q0, q1, L, R, t, iterations: int = 5):
    """Gauss-Newton on (theta, tx, ty) of ``q1 ~ R q0 + t`` with per-point 2x2 information ``L``,
    started from ``(R, t)``."""
    th, tt = float(np.arctan2(R[1, 0], R[0, 0])), np.asarray(t, float).copy()
    for _ in range(iterations):
        H, b = (v.sum(0) for v in _rigid_normal_terms(q0, q1, L, th, tt))
        try:
            d = -np.linalg.solve(H, b)
        except np.linalg.LinAlgError:
            break
        th, tt = th + d[0], tt + d[1:]
        if np.abs(d).max() < 1e-12:
            break
    return rot_z(th)[:2, :2], tt


def _fit_cross_slope(rays0: GroundRays, rays1: GroundRays, q0, altitude, L, R, t, sigma: float, iterations: int = 2):
    """The rigid fit ``(R, t)`` refined together with the slope ``s`` of the ice across the fan (m of
    height toward the sonar per m along the level sonar frame's y, about the tracks' centroid), each
    track (``rays0`` -> ``rays1``, ``q0`` its start on the plane at ``altitude``) reprojected exactly at
    its own altitude ``altitude - s (y - y_bar)`` every iteration; a zero-mean prior of sd ``sigma``.
    The tilted fan maps ice off the assumed plane to the wrong range and bearing, differently before
    and after the motion: exact tracks of ice sloping 5 % across the fan read a 0.25 m surge as 21 mdeg
    of yaw, and this fit recovers the yaw to 0.12 mdeg and the slope.  Returns (R, t, s, q0, q1 at the
    slope, 4x4 information of (theta, tx, ty, s))."""
    yc = q0[:, 1] - q0[:, 1].mean()
    th, tt, sl = float(np.arctan2(R[1, 0], R[0, 0])), np.asarray(t, float).copy(), 0.0
    prior = np.diag([0.0, 0.0, 0.0, max(sigma, 1e-9) ** -2])
    for _ in range(iterations):
        q0, _, g0 = rays0.on_ice(altitude - sl * yc, altitude_gradient=True)
        q1, _, g1 = rays1.on_ice(altitude - sl * yc, altitude_gradient=True)
        r, A = _rigid_residuals(q0, q1, th, tt, n_extra=1)
        A[:, :, 3] = (g1 - g0 @ rot_z(th)[:2, :2].T) * yc[:, None]  # the residual's change with the slope
        LA = L @ A
        H = np.einsum("nji,njl->il", A, LA) + prior
        b = np.einsum("nji,nj->i", LA, r) + prior[:, 3] * sl
        try:
            step = -np.linalg.solve(H, b)
        except np.linalg.LinAlgError:
            break
        th, tt, sl = th + step[0], tt + step[1:3], sl + step[3]
        if np.abs(step).max() < 1e-10:
            break
    q0, _ = rays0.on_ice(altitude - sl * yc)
    q1, _ = rays1.on_ice(altitude - sl * yc)
    return rot_z(th)[:2, :2], tt, float(sl), q0, q1, H


def block_jackknife_covariance(q0, q1, L, R, t, blocks: np.ndarray) -> np.ndarray | None:
    """3x3 covariance of (tx, ty, theta) of the rigid fit ``(R, t)`` from the delete-one-block
    jackknife: the fit is repeated with each block of points left out, ``C = (K - 1) / K sum_k (p_k -
    p_bar)(p_k - p_bar)^T`` (Efron and Stein; blocks of neighbouring points carry errors the points
    share, which the least-squares covariance of independent residuals cannot show).  Each refit is one
    Gauss-Newton step from the full fit (the motions of a frame pair are small: the step is exact to
    well below their noise).  None with fewer than 3 blocks."""
    labels, idx = np.unique(blocks, return_inverse=True)
    K = len(labels)
    if K < 3:
        return None
    th = float(np.arctan2(R[1, 0], R[0, 0]))
    Hn, bn = _rigid_normal_terms(q0, q1, L, th, np.asarray(t, float))
    Hk = np.zeros((K, 3, 3))
    bk = np.zeros((K, 3))
    np.add.at(Hk, idx, Hn)
    np.add.at(bk, idx, bn)
    H, b = Hk.sum(0), bk.sum(0)
    try:
        d = -np.linalg.solve(H[None] - Hk, (b[None] - bk)[..., None])[..., 0]  # (theta, tx, ty) steps
    except np.linalg.LinAlgError:
        return None
    ps = d[:, [1, 2, 0]]
    dev = ps - ps.mean(0)
    return (K - 1) / K * dev.T @ dev


def spatial_blocks(a: np.ndarray, n_range: int = 2, n_beam: int = 4) -> np.ndarray:
    """Block label of polar (col, row) points: ``n_range`` range bands, each cut into ``n_beam`` beam
    sectors, at the points' own quantiles so that the blocks hold equal shares."""
    def band(v, n):
        edges = np.quantile(v, np.linspace(0, 1, max(n, 1) + 1)[1:-1]) if len(v) else []
        return np.searchsorted(edges, v, side="right")
    rows = band(a[:, 1], n_range)
    labels = np.empty(len(a), int)
    for b in np.unique(rows):
        sel = rows == b
        labels[sel] = b * max(n_beam, 1) + band(a[sel, 0], n_beam)
    return labels


class PreparedCache:
    """Each frame of a sequence is prepared once: keyed by time stamp and a sample of its pixels."""

    def __init__(self, size: int = 3):
        self.size = size
        self._d: dict = {}

    def get(self, img: np.ndarray, t: float, make):
        key = (t, img.shape, hash(img[::13, ::7].tobytes()))
        hit = self._d.get(key)
        if hit is None:
            hit = self._d[key] = make(img)
            while len(self._d) > self.size:
                self._d.pop(next(iter(self._d)))
        return hit
