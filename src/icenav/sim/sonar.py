"""Forward-looking imaging sonar image formation from the ice geometry.

For every beam (at its bearing from the sonar's own, non-uniform bearing table) and every slant range
(``samples_per_bin`` samples per range bin), the point of the ice at that range inside the beam's
vertical fan is found by Newton's method on the elevation angle.  Its return is

    A = sqrt(sigma(theta) * dA * P(elev) * r^(tvg - 40)/10) * z(x, y) * exp(2 i k r)

with ``sigma = refl * (rough cos^2 theta + (1 - rough) cos^8 theta)`` (a Lambert term for rough ice and
a near-specular one for smooth ice), ``dA = r dphi dr / sin theta`` the ensonified area,
``P`` the two-way elevation beam pattern (-3 dB at the aperture's edges), spreading compensated by a
time-varied gain of ``tvg`` dB per decade, and ``z`` complex Gaussian scatterers fixed to the ice.
A point is in acoustic shadow when a nearer point of the same beam is seen at a lower elevation.
The samples are summed coherently into bins through the range point-spread function (the matched
filter's main lobe: without it the image is white in range and sub-bin range motion aliases) and
spread across neighbouring beams by the horizontal beam pattern;
then come the noise floor, near-field ringing and the linear-amplitude 8-bit output.

Because the scatterers are fixed to the ice and the phase follows the two-way path, speckle is frozen
while the vehicle is still and decorrelates as it moves, as real sensors behave.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..sonar.geometry import SonarGeometry, flat_ice_elevation
from .noise import salt_of
from .world import LEVELS, SCATTER_CELL, IceWorld, sample


@dataclass
class SonarSpec:
    id: str = "fls"
    geometry: SonarGeometry = field(default_factory=SonarGeometry.blueview_p900_45)
    tvg_db_per_decade: float = 30.0
    gain: float = 480.0  # amplitude to 8-bit counts
    noise_floor: float = 0.5  # rms of the complex noise, counts
    ringing: float = 60.0  # near-field ringing amplitude, counts
    ringing_length: float = 0.35  # m beyond the first bin
    elevation_support: float = 0.75  # sample elevations within +/- this many apertures (pattern down 7 dB there)
    #: range point-spread function (the matched-filter main lobe), FWHM in bins, applied to the complex
    #: field before detection.  1.3 bins gives the range autocorrelation of real FLS images: intensity
    #: correlation 0.21-0.24 at one bin in the ARIS and Oculus samples of ../shared/data/real-sonar
    #: (0.03 without it, and then sub-bin range motion aliases: 0.17 px rendered as 0.09 px)
    range_psf: float = 1.3
    #: the pattern is faded to zero over this outer fraction of the elevation support (cos^2), so the
    #: ice returns have no sensor-fixed step where the support ends; 0 is a hard cut
    elevation_taper: float = 0.5
    samples_per_bin: int = 2  # range samples of the ice per bin (the scatterer field is 2 cm)


def elevation_taper(e, support, fraction: float):
    """Weight (0-1) of elevations ``e`` inside +/- ``support``: 1 in the inner part, a cos^2 fall to 0
    over the outer ``fraction`` of the support."""
    if fraction <= 0:
        return np.float32(1.0)
    x = np.clip((np.abs(e) - (1 - fraction) * support) / (fraction * support), 0.0, 1.0)
    return np.cos(np.float32(np.pi / 2) * x) ** 2


def range_psf_taps(fwhm_bins: float, n_sub: int) -> tuple[np.ndarray, int, float]:
    """Weights of the range samples of the bins from ``pad`` before to ``pad`` after a bin, for a
    Gaussian point-spread function of ``fwhm_bins``; tap k sits ``(k - pad n_sub - (n_sub - 1) / 2) / n_sub``
    bins from the bin centre.  Normalised to ``sum w^2 = n_sub`` (independent samples keep their power);
    FWHM 0 is the plain sum over the bin's own samples.  Returns (taps, pad, sigma in bins)."""
    if fwhm_bins <= 0:
        return np.ones(n_sub, np.float32), 0, 0.0
    sigma = fwhm_bins / (2 * np.sqrt(2 * np.log(2)))
    pad = int(np.ceil(2.5 * sigma))
    x = (np.arange((2 * pad + 1) * n_sub) - pad * n_sub - (n_sub - 1) / 2) / n_sub
    w = np.exp(-0.5 * (x / sigma) ** 2)
    return (w * np.sqrt(n_sub / (w * w).sum())).astype(np.float32), pad, float(sigma)


class SonarRenderer:
    NEWTON_STEPS = 3

    def __init__(self, world: IceWorld, spec: SonarSpec, seed: int = 0):
        self.world, self.spec, self.seed = world, spec, int(seed)
        g = spec.geometry
        self.k2 = 4 * np.pi * g.frequency / g.sound_speed  # two-way wavenumber, rad/m
        dr = g.range_resolution
        # samples_per_bin samples per bin, evenly spread across it
        n = self.n_sub = max(1, int(spec.samples_per_bin))
        self.r_samples = (g.ranges[:, None] + ((np.arange(n) + 0.5) / n - 0.5)[None, :] * dr).reshape(-1)
        self.psf_taps, self.psf_pad, self.psf_sigma = range_psf_taps(spec.range_psf, n)
        phase0 = np.mod(self.k2 * self.r_samples, 2 * np.pi)
        self.cos_phase0, self.sin_phase0 = np.cos(phase0).astype(np.float32), np.sin(phase0).astype(np.float32)
        # horizontal beam pattern as a coherent kernel across beams (beams overlap: ~1 deg wide, 0.18 deg apart)
        spacing = np.median(np.diff(g.bearings)) if g.n_beams > 1 else g.beam_width
        sig = g.beam_width / (2 * np.sqrt(2 * np.log(2))) / spacing
        half = max(1, int(np.ceil(2.5 * sig)))
        k = np.exp(-0.5 * (np.arange(-half, half + 1) / sig) ** 2)
        self.kernel = (k / np.sqrt((k * k).sum())).astype(np.float32)
        dphi = np.gradient(g.bearings) if g.n_beams > 1 else np.array([g.beam_width])
        self.dphi_rel = (dphi / np.median(dphi)).astype(np.float32)
        rr = g.ranges - g.ranges[0]
        # noise floor drawn as random windows of a fixed bank (fresh normals each ping cost ~4 ms)
        self._bank = np.random.default_rng(salt_of(seed, "sonar-bank", spec.id) & 0xFFFFFFFF).standard_normal(
            6 * g.n_bins * g.n_beams, dtype=np.float32)
        # near-field ringing: a fixed pattern across beams (it belongs to the transducer), barely varying
        self.ring_beams = (1 + 0.2 * np.random.default_rng(salt_of(seed, "ring") & 0xFFFFFFFF).standard_normal(g.n_beams)).astype(np.float32)
        self.ring_profile = (spec.ringing * np.exp(-rr / (spec.ringing_length / 3)) * (0.75 + 0.25 * np.cos(2 * np.pi * rr / 0.06))).astype(np.float32)

    def render(self, T_world_body: np.ndarray, index: int = 0, no_returns: bool = False) -> tuple[np.ndarray, dict]:
        """(polar uint8 image (n_bins, n_beams), info) for one body pose."""
        spec, g = self.spec, self.spec.geometry
        rng = np.random.default_rng(salt_of(self.seed, "sonar", spec.id, index) & 0xFFFFFFFF)
        nb, nm = g.n_bins, g.n_beams
        field_ = np.zeros((nb, nm), np.complex64)
        info = {"returns": 0.0, "rows": (0, 0)}
        if not no_returns:
            self._ice_returns(T_world_body, field_, info)
            self._point_returns(T_world_body, field_, info)
        # horizontal beam pattern: neighbouring beams see overlapping sectors (only rows with returns)
        lo, hi = info.pop("rows")
        if len(self.kernel) > 1 and hi > lo:
            pad = len(self.kernel) // 2
            fp = np.pad(field_[lo:hi], ((0, 0), (pad, pad)), mode="edge")
            acc = np.zeros_like(fp[:, :nm])
            for i, kv in enumerate(self.kernel):
                acc += kv * fp[:, i:i + nm]
            field_[lo:hi] = acc
        n = nb * nm
        start = int(rng.integers(0, self._bank.size - 2 * n))
        noise = self._bank[start:start + 2 * n].reshape(nb, nm, 2) * np.float32(spec.noise_floor / np.sqrt(2))
        amp = np.abs(field_ * np.float32(spec.gain) + (noise[..., 0] + 1j * noise[..., 1]))
        amp += self.ring_profile[:, None] * (self.ring_beams + 0.02 * rng.standard_normal(nm, dtype=np.float32))[None, :]
        return np.clip(amp + 0.5, 0, 255).astype(np.uint8), info

    def _point_returns(self, T_wb: np.ndarray, out: np.ndarray, info: dict) -> None:
        """Discrete strong scatterers (the world's ``point_targets``: corner reflectors, moorings, a
        weight on a line): each adds one coherent echo at its slant range and bearing, weighted by the
        elevation beam pattern, split between the two beams that straddle its bearing."""
        targets = getattr(self.world, "point_targets", None)
        if not targets:
            return
        g = self.spec.geometry
        T_ws = T_wb @ g.T_body_sensor
        for x, y, z, strength in targets:
            q = (np.array([x, y, z]) - T_ws[:3, 3]) @ T_ws[:3, :3]
            r = float(np.linalg.norm(q))
            if r <= 0:
                continue
            elev = float(np.arcsin(-q[2] / r))
            row = float(g.bin_of_range(r))
            col = float(g.beam_of_bearing(np.arctan2(q[1], q[0])))
            if row < 0 or col < 0 or abs(elev) > self.spec.elevation_support * g.elevation_aperture:
                continue
            amp = np.sqrt(strength * np.exp(-4 * np.log(2) * (elev / g.elevation_aperture) ** 2))
            phase = np.exp(1j * np.mod(self.k2 * r, 2 * np.pi))
            # the echo spread over the bins around it by the range point-spread function (peak 1)
            i0 = int(round(row))
            rows_ = np.arange(max(i0 - self.psf_pad, 0), min(i0 + self.psf_pad + 1, g.n_bins))
            wr = np.exp(-0.5 * ((rows_ - row) / self.psf_sigma) ** 2) if self.psf_pad else np.ones(1)
            c0 = int(np.floor(col))
            lo, hi = info["rows"]
            info["rows"] = (min(lo, rows_[0]), max(hi, rows_[-1] + 1)) if hi > lo else (rows_[0], rows_[-1] + 1)
            f = col - c0
            out[rows_, c0] += (amp * (1 - f) * phase * wr).astype(np.complex64)
            if c0 + 1 < g.n_beams:
                out[rows_, c0 + 1] += (amp * f * phase * wr).astype(np.complex64)

    def _ice_returns(self, T_wb: np.ndarray, out: np.ndarray, info: dict) -> None:
        spec, g, world = self.spec, self.spec.geometry, self.world
        T_ws = T_wb @ g.T_body_sensor
        R, o = T_ws[:3, :3], T_ws[:3, 3]
        up = -R[:, 2]  # sonar "up" (elevation +) in world
        phi = g.bearings
        a = np.outer(R[:, 0], np.cos(phi)) + np.outer(R[:, 1], np.sin(phi))  # (3, nm) elevation-0 beam axes
        height = world.ice_draft - o[2]  # < 0
        if height >= 0:
            return
        rmin, rmax = world.relief_bounds
        E = spec.elevation_support * g.elevation_aperture
        # which slant ranges can hold ice: between the nearest relief at the highest elevation and the
        # farthest at the lowest, for the steepest and shallowest beam axes of this attitude
        alpha_axis = np.arcsin(np.clip(-a[2], -1, 1))
        alpha_hi = np.clip(alpha_axis.max() + E, 1e-3, np.pi / 2)
        alpha_lo = alpha_axis.min() - E
        r_near = (-height - rmax) / np.sin(alpha_hi)
        r_far = (-height - rmin) / np.sin(alpha_lo) if alpha_lo > 0.01 else np.inf
        rs = self.r_samples
        n_sub = self.n_sub
        j0, j1 = np.searchsorted(rs, r_near), np.searchsorted(rs, r_far)
        j0, j1 = j0 - j0 % n_sub, min(j1 + (-j1) % n_sub, len(rs))  # whole bins
        if j1 <= j0:
            return
        rf = rs[j0:j1].astype(np.float32)[:, None]  # (J, 1)
        e, ok = flat_ice_elevation(a[2].astype(np.float32)[None, :], np.float32(up[2]), np.float32(height), rf)
        e = e.astype(np.float32)
        ok &= np.abs(e) < E
        if not ok.any():
            return
        # patch of the world covering every candidate hit (the beam-fan corners bound them)
        corners = []
        for rr in (rf[0, 0], rf[-1, 0]):
            for ee in (-E, E):
                for k in (0, -1):
                    corners.append(o[:2] + rr * (np.cos(ee) * a[:2, k] + np.sin(ee) * up[:2]))
        corners = np.array(corners)
        margin = (rmax - rmin) / max(np.tan(max(alpha_lo, 0.05)), 0.05)
        patch = world.patch(1, corners[:, 0].min() - margin, corners[:, 0].max() + margin,
                            corners[:, 1].min() - margin, corners[:, 1].max() + margin, layers=("geom", "acoustic"))
        cell = np.float32(LEVELS[1])
        ax, ay, az = (a[k].astype(np.float32)[None, :] for k in range(3))
        ux, uy, uz = (np.float32(v) for v in up)
        ox, oy = np.float32((o[0] - patch.x0) / cell - 0.5), np.float32((o[1] - patch.y0) / cell - 0.5)
        hz = np.float32(height)
        E = np.float32(E)
        for _ in range(self.NEWTON_STEPS):
            ce, se = np.cos(e), np.sin(e)
            dx, dy, dz = ce * ax + se * ux, ce * ay + se * uy, ce * az + se * uz
            gg = sample(patch.geom, ox + rf * dx / cell, oy + rf * dy / cell)
            f = rf * dz - hz - gg[..., 0]
            # derivative of the direction w.r.t. the elevation
            ddx, ddy, ddz = -se * ax + ce * ux, -se * ay + ce * uy, -se * az + ce * uz
            fp = rf * (ddz - gg[..., 1] * ddx - gg[..., 2] * ddy)
            fp = np.where(np.abs(fp) < 1e-3, np.float32(-1e-3), fp)
            e = np.clip(e - f / fp, -E, E)
        ce, se = np.cos(e), np.sin(e)
        dx, dy, dz = ce * ax + se * ux, ce * ay + se * uy, ce * az + se * uz
        mi, mj = ox + rf * dx / cell, oy + rf * dy / cell
        gg = sample(patch.geom, mi, mj)
        ac = sample(patch.acoustic, mi, mj)
        residual = np.abs(rf * dz - hz - gg[..., 0])
        ok &= residual < 0.05
        # acoustic shadow: visible only if no nearer sample of the beam is seen lower (world elevation)
        alpha = -dz  # sin of the world elevation of the ray
        seen_min = np.minimum.accumulate(np.where(ok, alpha, np.inf), axis=0)
        ok &= alpha <= seen_min + 1e-4
        # incidence on the relief: normal (-gx, -gy, 1)/|.| against -d
        nrm = np.sqrt(1 + gg[..., 1] ** 2 + gg[..., 2] ** 2)
        cos_t = np.clip((gg[..., 1] * dx + gg[..., 2] * dy - dz) / nrm, 0.0, 1.0)
        sin_t = np.sqrt(np.maximum(1 - cos_t * cos_t, 0.01))
        refl, rough = ac[..., 0], ac[..., 1]
        c2 = cos_t * cos_t
        sigma = refl * (rough * c2 + (1 - rough) * c2 * c2 * c2 * c2)
        pattern = np.exp(np.float32(-4 * np.log(2)) * (e / np.float32(g.elevation_aperture)) ** 2)
        pattern *= elevation_taper(e, E, spec.elevation_taper)
        # ensonified area relative to a 5 m sample of a median-width beam
        area = (rf / np.float32(5.0)) * self.dphi_rel[None, :] / sin_t * np.float32(2.0 / n_sub)
        power = sigma * area * pattern * rf ** np.float32((spec.tvg_db_per_decade - 40) / 10)
        power = np.where(ok, power, 0.0).astype(np.float32)
        # scatterers fixed to the ice: a complex Gaussian field on a 2 cm grid, interpolated at the
        # sample's point of the ice (and renormalised to unit power), with the two-way phase of the
        # sample's range.  A point of the ice keeps its scatterer from frame to frame; only the phase
        # differences inside a cell change as the geometry changes, so speckle is frozen while the
        # vehicle is still and decorrelates as it moves.
        wx, wy = o[0] + rf * dx, o[1] + rf * dy
        if not ok.any():
            return
        zf, zx0, zy0 = world.scatter_patch(float(wx[ok].min()), float(wx[ok].max()), float(wy[ok].min()), float(wy[ok].max()))
        c0 = SCATTER_CELL
        fi, fj = (wx - zx0) / c0 - 0.5, (wy - zy0) / c0 - 0.5
        z = sample(zf, fi, fj)
        u, v = fi - np.floor(fi), fj - np.floor(fj)
        var = ((1 - u) ** 2 + u * u) * ((1 - v) ** 2 + v * v)
        amp = np.sqrt(power / var)
        cr, sr = self.cos_phase0[j0:j1, None], self.sin_phase0[j0:j1, None]
        re = amp * (z[..., 0] * cr - z[..., 1] * sr)
        im = amp * (z[..., 0] * sr + z[..., 1] * cr)
        J = re.shape[0]
        lo, hi = self._to_bins(re + 1j * im, j0 // n_sub, out)
        info["rows"] = (lo, hi)
        info["returns"] = float(ok.mean()) * J / max(len(self.r_samples), 1)

    def _to_bins(self, samples: np.ndarray, b0: int, out: np.ndarray) -> tuple[int, int]:
        """Adds complex range samples (whole bins from bin ``b0``, ``samples_per_bin`` each) into ``out``
        through the range point-spread function; returns the rows it touched."""
        n_sub, taps, pad = self.n_sub, self.psf_taps, self.psf_pad
        nb = samples.shape[0] // n_sub
        n_out = nb + 2 * pad
        padded = np.zeros((samples.shape[0] + 4 * pad * n_sub, samples.shape[1]), np.complex64)
        padded[2 * pad * n_sub: 2 * pad * n_sub + samples.shape[0]] = samples
        acc = np.zeros((n_out, samples.shape[1]), np.complex64)
        for k, w in enumerate(taps):  # output bin c (bin b0 - pad + c) collects padded sample c * n_sub + k
            acc += w * padded[k: k + n_out * n_sub: n_sub]
        lo, hi = max(b0 - pad, 0), min(b0 - pad + n_out, out.shape[0])
        out[lo:hi] += acc[lo - (b0 - pad): hi - (b0 - pad)]
        return lo, hi
