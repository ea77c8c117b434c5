"""``phase-correlation``: Fourier registration of FLS frames after Hurtós et al. (2015).

Rotation is found by phase correlation in polar space (a yaw is an azimuth shift), the second frame
is derotated, and the translation is found by phase correlation of the Cartesian images.  Both images
are ground-plane projections (the altitude removes foreshortening), windowed by a soft mask (the
fan's support, feathered, times a Hann window) so the fan's borders do not correlate.  The quality is
the phase correlation peak response; a weak peak rejects the pair.  The estimate is refined by
repeating both steps on the second frame warped by the current estimate, since a sideways
translation also shifts azimuths.

Conventions: ice points ``p`` (frame 0) and ``q`` (frame 1) in the level sonar frame, ``q = R p + t``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from ...core.types import Motion
from ..geometry import SonarGeometry, project_to_polar
from .base import body_motion, register
from .tracks import PrepParams, PreparedCache, check_pair, prepare, reject, static_mask


@dataclass
class PhaseParams:
    resolution: float = 0.02  # m per Cartesian pixel
    azimuth_step_deg: float = 0.05
    feather: float = 8.0  # px of soft edge on the masks
    min_response: float = 0.08  # phase-correlation peak quality below which the pair is rejected
    min_support: float = 0.05  # fraction of the window that must hold ice returns
    iterations: int = 4  # refinement passes (rotation then translation on the compensated frame)
    prep: PrepParams = field(default_factory=lambda: PrepParams(flatten_sigma=6.0))


def _phase(a: np.ndarray, b: np.ndarray, wa: np.ndarray, wb: np.ndarray):
    """Shift (dcol, drow) with b(x) ~ a(x - d), and the peak response, of two masked images."""
    w = np.sqrt(np.maximum(wa * wb, 0)).astype(np.float32)
    s = w.sum()
    if s < 1:
        return (0.0, 0.0), 0.0
    ma = float((a * w).sum() / s)
    mb = float((b * w).sum() / s)
    return phase_correlate((a - ma) * w, (b - mb) * w)


def _gaussian_peak(left: float, mid: float, right: float) -> float:
    """Sub-sample offset of a peak from its three samples: the three-point Gaussian estimator of PIV
    (Willert and Gharib, Exp. Fluids 10, 1991), a parabola through the logs."""
    lo, mi, ri = (np.log(max(v, 1e-12)) for v in (left, mid, right))
    den = lo - 2 * mi + ri
    return float(np.clip(0.5 * (lo - ri) / den, -0.5, 0.5)) if den < 0 else 0.0


def phase_correlate(a: np.ndarray, b: np.ndarray) -> tuple[tuple[float, float], float]:
    """Phase correlation of two equally sized images: the shift (dx, dy) with ``b(p) ~ a(p - d)`` and
    the peak's height (1 for identical images, near 0 for unrelated ones).

    The sub-pixel peak comes from a Gaussian fit to the peak and its neighbours.  cv2.phaseCorrelate
    takes the centroid of a 5x5 window instead; between speckle frames that have partly decorrelated
    the peak is broad, the window cuts it off and the centroid locks to whole pixels: measured on
    rendered surge pairs, sway errors of 24 mm rms at 2 cm pixels against 7 mm with this fit.
    """
    X = np.fft.rfft2(b.astype(np.float64)) * np.conj(np.fft.rfft2(a.astype(np.float64)))
    X /= np.maximum(np.abs(X), 1e-12)
    c = np.fft.irfft2(X, s=a.shape)
    h, w = c.shape
    i, j = np.unravel_index(int(np.argmax(c)), c.shape)
    peak = float(c[i, j])
    di = _gaussian_peak(c[(i - 1) % h, j], peak, c[(i + 1) % h, j])
    dj = _gaussian_peak(c[i, (j - 1) % w], peak, c[i, (j + 1) % w])
    return (float((j + dj + w / 2) % w - w / 2), float((i + di + h / 2) % h - h / 2)), peak


@register("phase-correlation")
class PhaseCorrelation:
    name = "phase-correlation"

    def __init__(self, geometry: SonarGeometry, **params):
        self.g = geometry
        prep = {k: params.pop(k) for k in list(params) if k in PrepParams.__dataclass_fields__}
        self.p = PhaseParams(**params)
        if prep:
            self.p.prep = PrepParams(**prep)
        self.static_mask = static_mask(geometry, self.p.prep)
        self._cache = PreparedCache()
        self._maps: dict = {}

    def parameters(self) -> dict:
        """Every parameter this estimator runs with."""
        return asdict(self.p)

    # --- sampling grids (cached per altitude, to the centimetre) ---------------------------------
    def _grids(self, altitude: float):
        key = round(altitude, 2)
        hit = self._maps.get(key)
        if hit is not None:
            return hit
        g, res = self.g, self.p.resolution
        T = np.eye(4)
        T[:3, :3] = g.R_body_sonar
        # Cartesian window: the ground footprint of the fan at this altitude
        r_lo, r_hi = g.ranges[0], g.ranges[-1]
        rho_hi = np.sqrt(max(r_hi**2 - altitude**2, 1.0))
        half = max(abs(g.bearings[0]), abs(g.bearings[-1]))
        xs = np.arange(0.0, rho_hi, res)
        ys = np.arange(-rho_hi * np.sin(half), rho_hi * np.sin(half), res)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        rows, cols = project_to_polar(g, T, np.stack([X, Y, np.full_like(X, -altitude)], -1))
        cart = (cols.astype(np.float32), rows.astype(np.float32))
        # polar (ground range, azimuth) window about the sonar
        az = np.arange(g.bearings[0], g.bearings[-1], np.radians(self.p.azimuth_step_deg))
        rho = np.arange(max(0.1, np.sqrt(max(r_lo**2 - altitude**2, 0.0))), rho_hi, res)
        Rr, A = np.meshgrid(rho, az, indexing="ij")
        rows_p, cols_p = project_to_polar(g, T, np.stack([Rr * np.cos(A), Rr * np.sin(A), np.full_like(Rr, -altitude)], -1))
        pol = (cols_p.astype(np.float32), rows_p.astype(np.float32))
        hc = cv2.createHanningWindow((len(ys), len(xs)), cv2.CV_32F)
        hp = cv2.createHanningWindow((len(az), len(rho)), cv2.CV_32F)
        out = {"xs": xs, "ys": ys, "cart": cart, "pol": pol, "rho": rho, "az": az, "hc": hc, "hp": hp}
        self._maps[key] = out
        return out

    def _soft(self, mask: np.ndarray) -> np.ndarray:
        m = (mask > 0).astype(np.float32)
        k = self.p.feather
        return cv2.GaussianBlur(cv2.erode(m, np.ones((int(k), int(k)), np.uint8)), (0, 0), k / 2) if k > 0 else m

    def estimate(self, img0, img1, t0: float, t1: float, altitude: float) -> Motion:
        bad = check_pair(self.g, img0, img1, t0, t1, altitude)
        if bad is not None:
            return bad
        G = self._grids(altitude)
        f0, m0 = self._cache.get(img0, t0, lambda im: prepare(im, self.p.prep, self.static_mask))
        f1, m1 = self._cache.get(img1, t1, lambda im: prepare(im, self.p.prep, self.static_mask))
        s0, s1 = self._soft(m0), self._soft(m1)
        remap = lambda im, mp: cv2.remap(im.astype(np.float32), mp[0], mp[1], cv2.INTER_LINEAR, borderValue=0)  # noqa: E731
        c0, c1 = remap(f0, G["cart"]), remap(f1, G["cart"])
        w0, w1 = remap(s0, G["cart"]), remap(s1, G["cart"])
        if min(w0.mean(), w1.mean()) < self.p.min_support:
            return reject(t0, t1, "too little ice in view for phase correlation")
        res, daz = self.p.resolution, float(G["az"][1] - G["az"][0])
        xs, ys = G["xs"], G["ys"]
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        Rr, A = np.meshgrid(G["rho"], G["az"], indexing="ij")
        PX, PY = Rr * np.cos(A), Rr * np.sin(A)
        # frame 0 in polar (ground range, azimuth) cells, from its Cartesian image
        to_pix = lambda x, y: (((y - ys[0]) / res).astype(np.float32), ((x - xs[0]) / res).astype(np.float32))  # noqa: E731
        p0 = cv2.remap(c0, *to_pix(PX, PY), cv2.INTER_LINEAR, borderValue=0)
        v0 = cv2.remap(w0, *to_pix(PX, PY), cv2.INTER_LINEAR, borderValue=0)
        theta, t = 0.0, np.zeros(2)
        resp_t = resp_r = 0.0
        for _ in range(self.p.iterations):
            # frame 1 warped by the current estimate, W(p) = I1(R p + t), sampled on the polar cells:
            # what is left between it and frame 0 is a residual rotation, an azimuth shift
            c, s = np.cos(theta), np.sin(theta)
            wp = cv2.remap(c1, *to_pix(c * PX - s * PY + t[0], s * PX + c * PY + t[1]), cv2.INTER_LINEAR, borderValue=0)
            wv = cv2.remap(w1, *to_pix(c * PX - s * PY + t[0], s * PX + c * PY + t[1]), cv2.INTER_LINEAR, borderValue=0)
            (dc, _), resp_r = _phase(p0 * G["hp"], wp * G["hp"], v0, wv)
            theta += dc * daz
            # then the residual translation between frame 0 and frame 1 warped by (theta, t), Cartesian
            c, s = np.cos(theta), np.sin(theta)
            mc, mr = to_pix(c * X - s * Y + t[0], s * X + c * Y + t[1])
            d1 = cv2.remap(c1, mc, mr, cv2.INTER_LINEAR, borderValue=0)
            dw = cv2.remap(w1, mc, mr, cv2.INTER_LINEAR, borderValue=0)
            (dcol, drow), resp_t = _phase(c0 * G["hc"], d1 * G["hc"], w0, dw)
            d = np.array([drow * res, dcol * res])
            t = t + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
            if abs(dc) < 0.05 and abs(dcol) < 0.05 and abs(drow) < 0.05:
                break
        quality = min(resp_r, resp_t)
        if quality < self.p.min_response:
            return reject(t0, t1, f"weak phase-correlation peak ({quality:.3f} < {self.p.min_response})")
        R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        # variance from the peak quality: a sharp peak is worth a fraction of a pixel
        sig_t = res * (0.1 / max(quality, 1e-3))
        sig_r = daz * (0.1 / max(quality, 1e-3))
        m = body_motion(self.g, R, t, t0, t1, np.diag([sig_t**2, sig_t**2, sig_r**2]), inliers=int(w0.sum()))
        m.extra = {"response_rotation": resp_r, "response_translation": resp_t, "tracked": 0, "residual": float("nan")}
        return m
