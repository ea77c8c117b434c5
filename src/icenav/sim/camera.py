"""Camera image formation under the ice.

Each pixel's ray (through the real, distorted lens) is intersected with the ice relief by Newton's
method on ``f(t) = o_z + t r_z - draft - relief(o_xy + t r_xy)`` using the relief gradient the world
tiles carry, so topography produces real parallax.  The radiance at the hit is

    L = albedo * [E_lamp / pi + A * ambient] * exp(-c * d) + W * (1 - exp(-c * d)) + B(d)

with the lamp irradiance ``E_lamp = I * beam(alpha) * cos(incidence) / d_l^2 * exp(-c * d_l)``
(inverse square, incidence angle, attenuation on the lamp-to-ice path), ``c`` a per-channel
attenuation (red lost first), ``A * ambient`` light coming through the ice (patchy, from the world),
``W`` the colour of the water column and ``B(d) = B_inf (1 - exp(-k_b d))`` the lamp's backscatter,
growing and saturating with range.  Then vignetting (cos^4), photon and read noise, gamma and 8 bits.
Rays that miss the ice see the water colour plus backscatter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.geometry import rotation_body_camera
from ..core.lens import CameraIntrinsics
from .noise import salt_of
from .world import LEVELS, IceWorld, sample


@dataclass
class Optics:
    """Water, lamp and sensor parameters (per channel arrays are R, G, B)."""

    attenuation: tuple[float, float, float] = (0.42, 0.075, 0.055)  # 1/m, clear polar water
    water_colour: tuple[float, float, float] = (0.0008, 0.005, 0.007)  # radiance of the water column
    backscatter: tuple[float, float, float] = (0.002, 0.008, 0.01)  # saturated lamp backscatter
    backscatter_rate: float = 0.35  # 1/m
    lamp_power: float = 9.0  # irradiance at 1 m on axis
    lamp_exponent: float = 2.0  # beam pattern cos^n
    lamp_offset: tuple[float, float, float] = (0.0, 0.15, 0.0)  # lamp position relative to the camera, body frame
    ambient: float = 0.18  # light through the ice
    ambient_colour: tuple[float, float, float] = (0.35, 0.9, 1.0)
    exposure: float = 1.6
    gamma: float = 1 / 2.2
    read_noise: float = 0.004  # linear units (1 = full scale)
    photon_gain: float = 0.0006  # variance per unit signal
    max_range: float = 35.0  # m; beyond, the water's own colour has swallowed the ice


@dataclass
class CameraSpec:
    """A camera on the vehicle: intrinsics, tilt (rad, up from forward), lever arm (body frame)."""

    id: str
    intrinsics: CameraIntrinsics
    tilt: float
    position: tuple[float, float, float] = (0.4, 0.0, -0.1)
    structure: str = "none"  # "none" | "frame" | "tether": the vehicle's own structure in view
    optics: Optics = field(default_factory=Optics)

    @property
    def R_body_cam(self) -> np.ndarray:
        return rotation_body_camera(self.tilt)

    @property
    def T_body_sensor(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_body_cam
        T[:3, 3] = self.position
        return T


def structure_mask(kind: str, width: int, height: int) -> np.ndarray | None:
    """uint8 mask (255 = vehicle structure) of the vehicle's own parts in view, or None."""
    if kind == "none":
        return None
    m = np.zeros((height, width), np.uint8)
    if kind == "frame":
        # a strut entering from the lower-left corner and a sensor housing edge at the bottom
        pts = np.array([[0, height * 0.62], [width * 0.22, height], [0, height]], np.int32)
        cv2.fillPoly(m, [pts], 255)
        cv2.rectangle(m, (int(width * 0.55), int(height * 0.93)), (width, height), 255, -1)
    elif kind == "tether":
        xs = np.linspace(width * 0.15, width * 0.95, 40)
        ys = height * (0.2 + 0.6 * ((xs / width - 0.15) / 0.8) ** 1.5)
        cv2.polylines(m, [np.column_stack([xs, ys]).astype(np.int32)], False, 255, max(3, width // 90))
    else:
        raise ValueError(f"unknown structure {kind!r}; expected none, frame or tether")
    return m


_NO_TRUTH = {"ice_type": "", "anomaly_ids": [], "ice_fraction": 0.0, "anomaly_pixels": {}}


class CameraRenderer:
    """Renders BGR uint8 images of the world from body poses, with per-frame truth."""

    #: hits nearer than 6 m use the 1 cm level, then 4 cm to 20 m, then 16 cm (a pixel covers ~2 cm at 6 m)
    LEVEL_RANGES = (6.0, 20.0)
    NEWTON_STEPS = (3, 5, 5)  # per level: near-vertical rays converge fast, grazing ones need more

    def __init__(self, world: IceWorld, spec: CameraSpec, seed: int = 0):
        self.world, self.spec, self.seed = world, spec, int(seed)
        K = spec.intrinsics
        self.shape = (K.height, K.width)
        rays = K.pixel_rays()
        self.rays_c = np.ascontiguousarray(rays.reshape(-1, 3).T.astype(np.float32))  # (3, P)
        border = np.zeros(self.shape, bool)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        self.border = np.flatnonzero(border)
        o = spec.optics
        # exposure times vignetting (cos^4 of the off-axis angle), per pixel
        self.gain = (o.exposure * rays[..., 2] ** 4).astype(np.float32).reshape(-1)
        self.mask = structure_mask(spec.structure, K.width, K.height)
        self.lut = (np.linspace(0.0, 1.0, 4096) ** o.gamma * 255.0 + 0.5).astype(np.uint8)
        self.c = np.asarray(o.attenuation, np.float32)
        self.W = np.asarray(o.water_colour, np.float32)
        self.B = np.asarray(o.backscatter, np.float32)
        self.amb_col = np.asarray(o.ambient_colour, np.float32)

    def render(self, T_world_body: np.ndarray, index: int = 0, black: bool = False) -> tuple[np.ndarray, dict]:
        """(image BGR uint8 (H, W, 3), truth dict) for one body pose.  ``black`` renders a dropout."""
        H, Wd = self.shape
        rng = np.random.default_rng(salt_of(self.seed, "camera", self.spec.id, index) & 0xFFFFFFFF)
        if black:
            img = self._noise(rng, 3 * H * Wd).reshape(H, Wd, 3)
            return np.clip(1.0 + 0.7 * img, 0, 255).astype(np.uint8), _NO_TRUTH.copy()
        o = self.spec.optics
        R_wb, p_wb = T_world_body[:3, :3], T_world_body[:3, 3]
        R_wc = R_wb @ self.spec.R_body_cam
        org = p_wb + R_wb @ np.asarray(self.spec.position)
        lamp = org + R_wb @ np.asarray(o.lamp_offset)
        rays = R_wc.astype(np.float32) @ self.rays_c  # (3, P) world, planar float32
        P = rays.shape[1]
        rz = rays[2]
        height = self.world.ice_draft - org[2]  # < 0: the ice is above
        up = rz < -0.02
        with np.errstate(divide="ignore"):
            t0 = np.where(up, np.float32(height) / np.where(up, rz, -1.0), np.inf).astype(np.float32)
        up &= t0 < o.max_range

        t = np.full(P, np.inf, np.float32)
        geom = np.zeros((P, 3), np.float32)
        optic = np.zeros((P, 4), np.float32)
        ice = np.zeros(P, np.uint8)
        anom = np.zeros(P, np.int16)
        near, mid = t0 < self.LEVEL_RANGES[0], t0 < self.LEVEL_RANGES[1]
        for level, sel in ((0, up & near), (1, up & mid & ~near), (2, up & ~mid)):
            n_sel = int(np.count_nonzero(sel))
            if n_sel == 0:
                continue
            idx = slice(None) if n_sel == P else np.flatnonzero(sel)
            self._intersect(level, org, rays[:, idx], t0[idx], idx, t, geom, optic, ice, anom)
        hit = np.isfinite(t)
        all_hit = bool(hit.all())
        hs = slice(None) if all_hit else hit

        # --- shading: planar float32, hit pixels only ---------------------------------------------
        d = t[hs]
        gx, gy = geom[hs, 1], geom[hs, 2]
        lo = (org - lamp).astype(np.float32)
        # vector from the lamp to the hit
        lx, ly, lz = rays[0, hs] * d + lo[0], rays[1, hs] * d + lo[1], rays[2, hs] * d + lo[2]
        dl2 = lx * lx + ly * ly + lz * lz
        dl = np.sqrt(dl2)
        # normal (-gx, -gy, 1)/|.| against the unit vector from the hit to the lamp (-l/dl)
        cos_inc = (gx * lx + gy * ly - lz) / (np.sqrt(1.0 + gx * gx + gy * gy) * dl)
        np.maximum(cos_inc, 0.0, out=cos_inc)
        ax = R_wc[:, 2]
        cos_beam = (np.float32(ax[0]) * lx + np.float32(ax[1]) * ly + np.float32(ax[2]) * lz) / dl
        np.maximum(cos_beam, 0.0, out=cos_beam)
        E = np.float32(o.lamp_power / np.pi) * cos_beam**o.lamp_exponent * cos_inc / dl2
        amb = np.float32(o.ambient) * optic[hs, 3]
        back = 1 - np.exp(np.float32(-o.backscatter_rate) * d)
        dd = d + dl
        gain = self.gain[hs]
        lut_n = len(self.lut) - 1
        out = np.empty((P, 3), np.uint8)
        bank = self._noise(rng, 3 * P)
        for ch in range(3):
            c = np.float32(-self.c[ch])
            ext_c = np.exp(c * d)
            v = E * np.exp(c * dd)
            v += (amb * self.amb_col[ch]) * ext_c
            v *= optic[hs, ch]
            v += self.W[ch] * (1 - ext_c) + self.B[ch] * back
            v *= gain
            if all_hit:
                img = v
            else:
                img = np.full(P, self.W[ch] + self.B[ch], np.float32) * self.gain
                img[hit] = v
            # photon + read noise in linear units, then gamma and 8 bits through a lookup table
            sig = np.sqrt(np.float32(o.photon_gain) * np.maximum(img, 0) + np.float32(o.read_noise**2))
            img += sig * bank[ch * P:(ch + 1) * P]
            img *= lut_n
            np.clip(img, 0, lut_n, out=img)
            out[:, 2 - ch] = np.take(self.lut, img.astype(np.uint16))  # RGB -> BGR (OpenCV order)
        out = out.reshape(H, Wd, 3)
        vis = hit
        if self.mask is not None:
            m = self.mask > 0
            grey = 40 + 8 * self._noise(rng, int(m.sum()))
            out[m] = np.clip(grey, 0, 255).astype(np.uint8)[:, None]
            vis = hit & ~m.reshape(-1)
        return out, self._truth(vis, ice, anom, t)

    def _noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n standard normal samples, fresh for each frame (~9 ms for a 640 x 480 colour frame).  Windows
        of one fixed bank, as before, made every frame's noise a shifted copy of every other's: on faint
        first-year ice, where the noise is most of the image, phase correlation of two frames locked onto
        the bank offset (e.g. 206, -29 px at response 0.81) instead of the 9 px the camera had moved."""
        return rng.standard_normal(n, dtype=np.float32)

    def _intersect(self, level, org, rays, t0, idx, t, geom, optic, ice, anom) -> None:
        """Newton iterations for one level's pixels; writes results into the full-size arrays."""
        rmin, rmax = self.world.relief_bounds
        height = self.world.ice_draft - org[2]
        rx, ry, rz = rays
        # the hits lie between the nearest and farthest possible relief; the border pixels bound them
        b = self.border if isinstance(idx, slice) else slice(None)
        t_lo = np.maximum((height + rmax) / rz, 0.05)
        t_hi = np.minimum((height + rmin) / rz, self.spec.optics.max_range * 1.2)
        ext = [org[k] + rays[k, b] * tt[b] for k in (0, 1) for tt in (t_lo, t_hi)]
        xs, ys = np.concatenate(ext[:2]), np.concatenate(ext[2:])
        patch = self.world.patch(level, xs.min(), xs.max(), ys.min(), ys.max(), layers=("geom", "optic", "ice", "anom"))
        cell = np.float32(LEVELS[level])
        ti = t0.copy()
        gx0 = np.float32((org[0] - patch.x0) / cell - 0.5)
        gy0 = np.float32((org[1] - patch.y0) / cell - 0.5)
        rxc, ryc = rx / cell, ry / cell
        hz = np.float32(height)
        for _ in range(self.NEWTON_STEPS[level]):
            g = sample(patch.geom, gx0 + ti * rxc, gy0 + ti * ryc)
            f = ti * rz - hz - g[:, 0]
            fp = rz - g[:, 1] * rx - g[:, 2] * ry
            np.minimum(fp, -0.02, out=fp)
            ti -= f / fp
            np.clip(ti, t_lo, t_hi, out=ti)
        mi, mj = gx0 + ti * rxc, gy0 + ti * ryc
        t[idx] = ti
        geom[idx] = sample(patch.geom, mi, mj)
        optic[idx] = sample(patch.optic, mi, mj)
        ice[idx] = sample(patch.ice, mi, mj, nearest=True)
        anom[idx] = sample(patch.anom, mi, mj, nearest=True)

    def _truth(self, vis: np.ndarray, ice: np.ndarray, anom: np.ndarray, d_all: np.ndarray) -> dict:
        """Ice type under the footprint and the anomalies in view (lit enough to be seen)."""
        from .ice import ICE_TYPES

        seen = vis & (d_all < 12.0)
        frac = float(seen.mean())
        if not seen.any():
            return dict(_NO_TRUTH, ice_fraction=frac)
        counts = np.bincount(ice[seen], minlength=len(ICE_TYPES))
        ids, npx = np.unique(anom[seen], return_counts=True)
        keep = (ids > 0) & (npx >= 4)
        return {
            "ice_type": ICE_TYPES[int(np.argmax(counts))],
            "anomaly_ids": [int(i) for i in ids[keep]],
            "ice_fraction": frac,
            "anomaly_pixels": {int(i): int(c) for i, c in zip(ids[keep], npx[keep])},
        }
