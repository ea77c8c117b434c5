"""The under-ice world: ice-type regions, anomalies, and tiled rasters evaluated on demand.

The ice underside is the surface ``z = ice_draft + relief(x, y)`` in local NED (relief > 0 hangs lower,
toward the vehicle).  Everything is procedural: a raster tile of any level is computed from the seed
when first asked for and kept in a bounded LRU cache, so memory stays bounded for any mission length.

Levels: 1 cm (up-looking camera, near field), 4 cm (sonar, forward camera), 16 cm (maps).  Each level
holds the same fields, less the detail its cell cannot carry, so they agree where they overlap.

Raster convention: ``a[i, j]`` is the cell centred at ``x = x0 + (i + 0.5) * cell`` (north) and
``y = y0 + (j + 0.5) * cell`` (east); grids are aligned to multiples of the cell size.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from .anomalies import Anomaly
from .ice import BASE_ALBEDO, ICE_PROPS, ICE_TYPES, ice_fields
from .noise import fractal_noise_grid, hash_uniform, noise_at_points, salt_of

LEVELS = (0.01, 0.04, 0.16)
TILE_CELLS = 256
#: cell of the acoustic scatterer field.  The sonar renderer samples the ice along beam centres, so a
#: field finer than the beam spacing (1.1-2.8 cm over 3.5-9 m) would be resampled afresh by every
#: sub-beam rotation and decorrelate as no real, beam-integrating sensor does; at 2 cm a rotation by
#: half a beam is recovered without bias (0.25 % against 2.4 % at 1 cm) and amplitudes stay Rayleigh.
SCATTER_CELL = 0.02


def sample(src: np.ndarray, rows: np.ndarray, cols: np.ndarray, nearest: bool = False) -> np.ndarray:
    """Values of a raster at fractional (row, col) points (any shape), bilinear or nearest.

    ``cv2.remap`` wants 2-D maps under 32767 on a side, so the points are laid out in rows of 1024.
    """
    shape = np.shape(rows)
    r = np.asarray(rows, np.float32).reshape(-1)
    c = np.asarray(cols, np.float32).reshape(-1)
    n = r.size
    w = 1024
    pad = (-n) % w
    if pad:
        r = np.concatenate([r, np.zeros(pad, np.float32)])
        c = np.concatenate([c, np.zeros(pad, np.float32)])
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    if nearest:
        r, c = np.round(r), np.round(c)
    out = cv2.remap(src, c.reshape(-1, w), r.reshape(-1, w), interp, borderMode=cv2.BORDER_REPLICATE)
    extra = src.shape[2:] if src.ndim == 3 else ()
    return out.reshape((-1,) + extra)[:n].reshape(shape + extra)


@dataclass
class Patch:
    """A rectangular raster of the world at one level; see the module doc for indexing."""

    x0: float
    y0: float
    cell: float
    geom: np.ndarray  # (n, m, 3) float32: relief, d relief/dx, d relief/dy
    optic: np.ndarray  # (n, m, 4) float32: albedo R, G, B, ambient light through the ice
    acoustic: np.ndarray  # (n, m, 2) float32: reflectivity, roughness
    ice: np.ndarray  # (n, m) uint8: index into ICE_TYPES
    anom: np.ndarray  # (n, m) int16: anomaly id, 0 = none

    def to_index(self, x, y):
        """Fractional (row, col) raster coordinates of world points, for ``cv2.remap``."""
        return (np.asarray(x) - self.x0) / self.cell - 0.5, (np.asarray(y) - self.y0) / self.cell - 0.5


class Layout:
    """Which ice type is where: a single type, or the all-ice block layout (Figures 44/69).

    The all-ice layout tiles the plane with ``block`` x ``block`` metre regions whose type cycles
    first-year, multi-year, platelet, frazil along x and shifts by two per row in y, with boundaries
    perturbed by noise and blended over ``blend`` metres.  Offsets put the origin inside a block.
    """

    def __init__(self, ice: str, seed: int, block: float = 40.0, blend: float = 1.5):
        if ice != "all" and ice not in ICE_TYPES:
            raise ValueError(f"unknown ice type {ice!r}")
        self.ice, self.seed, self.block, self.blend = ice, seed, block, blend

    def weights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., 4) blend weights of the ice types at world points."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        W = np.zeros(x.shape + (4,))
        if self.ice != "all":
            W[..., ICE_TYPES.index(self.ice)] = 1.0
            return W
        px = x + 4.0 * noise_at_points(x, y, 13.0, salt_of(self.seed, "layout-x"))
        py = y + 4.0 * noise_at_points(x, y, 13.0, salt_of(self.seed, "layout-y"))
        bx = (px + 10.0) / self.block
        by = (py + self.block / 2) / self.block
        parts = []
        for b in (bx, by):
            a0 = np.floor(b)
            f = b - a0
            near_low = f < 0.5
            an = np.where(near_low, a0 - 1, a0 + 1)
            d = np.where(near_low, f, 1 - f) * self.block / self.blend
            s = np.clip(d, 0.0, 1.0)
            w_self = 0.5 + 0.5 * s * s * (3 - 2 * s)
            parts.append(((a0, w_self), (an, 1 - w_self)))
        for ax, wx in parts[0]:
            for ay, wy in parts[1]:
                t = ((ax + 2 * ay) % 4).astype(np.int64)
                w = wx * wy
                for k in range(4):
                    W[..., k] += np.where(t == k, w, 0.0)
        return W

    def ice_type_at(self, x, y) -> np.ndarray:
        return np.argmax(self.weights(x, y), axis=-1).astype(np.uint8)


class IceWorld:
    """Procedural ice world with a bounded tile cache.

    ``ice``: one of ICE_TYPES or "all"; ``ice_draft``: depth of the ice underside datum (m);
    ``relief_scale``: 0 makes the ice flat (analytic tests); ``cache_mb``: tile cache bound.
    """

    def __init__(self, ice: str = "all", seed: int = 0, anomalies: list[Anomaly] | None = None,
                 ice_draft: float = 3.0, relief_scale: float = 1.0, texture_scale: float = 1.0,
                 block: float = 40.0, cache_mb: float = 512.0):
        self.ice = ice
        self.seed = int(seed)
        self.layout = Layout(ice, self.seed, block=block)
        self.anomalies = list(anomalies or [])
        #: discrete strong acoustic scatterers (x, y, z, strength): corner reflectors, moorings
        self.point_targets: list[tuple[float, float, float, float]] = []
        self.ice_draft = float(ice_draft)
        self.relief_scale = float(relief_scale)
        self.texture_scale = float(texture_scale)
        self._cache: OrderedDict = OrderedDict()
        self._cache_bytes = 0
        self._cache_limit = cache_mb * 2**20
        self._anom_cache: dict = {}
        self.tiles_made = 0
        for a in self.anomalies:
            if not a.ice_type:
                a.ice_type = ICE_TYPES[int(self.layout.ice_type_at(*a.center))]
        self._max_relief = 0.12 * self.relief_scale + max([a.relief for a in self.anomalies] + [0.0])
        if ice in ("multi-year", "all"):
            self._max_relief += 0.45 * self.relief_scale

    @property
    def relief_bounds(self) -> tuple[float, float]:
        """Lower and upper bound of the relief anywhere (m)."""
        return -0.13 * self.relief_scale - 0.02, self._max_relief

    # --- tiles ----------------------------------------------------------------------------------
    def tile(self, level: int, ti: int, tj: int) -> dict:
        key = (level, ti, tj)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        return self._cache_put(key, self._make_tile(level, ti, tj))

    def _cache_put(self, key, tile: dict) -> dict:
        self._cache[key] = tile
        self._cache_bytes += sum(a.nbytes for a in tile.values())
        while self._cache_bytes > self._cache_limit and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cache_bytes -= sum(a.nbytes for a in old.values())
        return tile

    def _make_tile(self, level: int, ti: int, tj: int) -> dict:
        self.tiles_made += 1
        c = LEVELS[level]
        N = TILE_CELLS
        # one-cell apron so the gradients are exact at the tile edges
        ii = ti * N + np.arange(-1, N + 1)
        jj = tj * N + np.arange(-1, N + 1)
        xs, ys = (ii + 0.5) * c, (jj + 0.5) * c
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        W = self.layout.weights(X, Y)
        relief = np.zeros(X.shape)
        albmod = np.zeros(X.shape)
        refl = np.zeros(X.shape)
        rough = np.zeros(X.shape)
        transm = np.zeros(X.shape)
        for k, name in enumerate(ICE_TYPES):
            w = W[..., k]
            if w.max() < 1e-4:
                continue
            r, tex = ice_fields(name, xs, ys, c, self.seed, self.relief_scale)
            p = ICE_PROPS[name]
            relief += w * r
            albmod += w * (p.albedo_contrast * self.texture_scale) * tex
            refl += w * p.reflectivity
            rough += w * p.roughness
            transm += w * p.transmission
        refl *= 1.0 + 0.3 * self.texture_scale * fractal_noise_grid(xs, ys, 0.3, salt_of(self.seed, "refl"), octaves=3, min_wavelength=2 * c)
        ambient = transm * (0.6 + 0.4 * fractal_noise_grid(xs, ys, 18.0, salt_of(self.seed, "ambient"), octaves=3))
        albedo = BASE_ALBEDO[None, None, :] * (1.0 + albmod)[..., None]
        anom = np.zeros(X.shape, np.int16)
        for a in self.anomalies:
            self._apply_anomaly(a, level, ii[0], jj[0], relief, albedo, refl, anom)
        gx, gy = np.gradient(relief, c)
        sl = (slice(1, -1), slice(1, -1))
        f32 = np.float32
        return {
            "geom": np.stack([relief[sl], gx[sl], gy[sl]], axis=-1).astype(f32),
            "optic": np.concatenate([np.clip(albedo[sl], 0, 1), ambient[sl][..., None]], axis=-1).astype(f32),
            "acoustic": np.stack([np.maximum(refl[sl], 0.0), rough[sl]], axis=-1).astype(f32),
            "ice": np.argmax(W[sl], axis=-1).astype(np.uint8),
            "anom": anom[sl],
        }

    def _anomaly_raster(self, a: Anomaly, level: int):
        """(i0, j0, soft mask, relief profile) of one anomaly on the level's global grid."""
        key = (a.id, level)
        hit = self._anom_cache.get(key)
        if hit is not None:
            return hit
        c = LEVELS[level]
        xmin, xmax, ymin, ymax = a.bounds
        margin = 3 * c + 0.02
        i0 = int(np.floor((xmin - margin) / c))
        j0 = int(np.floor((ymin - margin) / c))
        n = int(np.ceil((xmax + margin) / c)) - i0 + 1
        m = int(np.ceil((ymax + margin) / c)) - j0 + 1
        shift = 4
        mask = np.zeros((n, m), np.uint8)
        pts = [np.round(((p[:, ::-1] - np.array([j0, i0]) * c) / c - 0.5) * (1 << shift)).astype(np.int32) for p in a.polygons]
        # cv2 draws in (col, row) = (y index, x index)
        cv2.fillPoly(mask, pts, 255, lineType=cv2.LINE_AA, shift=shift)
        soft = mask.astype(np.float32) / 255.0
        if a.profile == "dome":
            dist = cv2.distanceTransform((mask > 127).astype(np.uint8), cv2.DIST_L2, 5) * c
            width = max(float(dist.max()), c)
            prof = np.sqrt(np.clip(dist / width, 0, 1)) * soft
            prof = cv2.GaussianBlur(prof, (0, 0), 1.0) if n > 4 and m > 4 else prof
        else:
            prof = soft
        out = (i0, j0, soft, prof)
        self._anom_cache[key] = out
        return out

    def _apply_anomaly(self, a: Anomaly, level: int, ti0: int, tj0: int, relief, albedo, refl, anom) -> None:
        i0, j0, soft, prof = self._anomaly_raster(a, level)
        n, m = relief.shape
        # overlap of the anomaly raster with the tile (both in global cell indices)
        r0, r1 = max(i0, ti0), min(i0 + soft.shape[0], ti0 + n)
        c0, c1 = max(j0, tj0), min(j0 + soft.shape[1], tj0 + m)
        if r0 >= r1 or c0 >= c1:
            return
        ts = (slice(r0 - ti0, r1 - ti0), slice(c0 - tj0, c1 - tj0))
        asl = (slice(r0 - i0, r1 - i0), slice(c0 - j0, c1 - j0))
        s, p = soft[asl], prof[asl]
        relief[ts] += a.relief * p
        if a.albedo is not None:
            col = np.asarray(a.albedo)[None, None, :]
            # animals keep a little of their own texture so they are not flat discs
            tex = 1.0 + 0.25 * (p[..., None] - 0.5) if a.profile == "dome" else 1.0
            albedo[ts] = albedo[ts] * (1 - s[..., None]) + col * tex * s[..., None]
        refl[ts] *= 1.0 + (a.reflectivity - 1.0) * s
        anom[ts] = np.where(s > 0.5, np.int16(a.id), anom[ts])

    # --- patches --------------------------------------------------------------------------------
    def _assemble(self, c: float, xmin: float, xmax: float, ymin: float, ymax: float, layers: dict, get_tile):
        """Copy the cells (of size ``c``) covering a box from the tiles ``get_tile(ti, tj)`` into new
        arrays; ``layers`` maps layer name -> (trailing shape, dtype).  Returns (arrays, i0, j0)."""
        N = TILE_CELLS
        i0, i1 = int(np.floor(xmin / c)) - 1, int(np.ceil(xmax / c)) + 1
        j0, j1 = int(np.floor(ymin / c)) - 1, int(np.ceil(ymax / c)) + 1
        n, m = i1 - i0, j1 - j0
        if n * m > 6000 * 6000:
            raise ValueError(f"patch of {n}x{m} cells at {c} m is too large; use a coarser level")
        out = {k: np.zeros((n, m) + shape, dtype) for k, (shape, dtype) in layers.items()}
        for ti in range(i0 // N, (i1 - 1) // N + 1):
            for tj in range(j0 // N, (j1 - 1) // N + 1):
                t = get_tile(ti, tj)
                r0, r1 = max(i0, ti * N), min(i1, (ti + 1) * N)
                c0, c1 = max(j0, tj * N), min(j1, (tj + 1) * N)
                for k in layers:
                    out[k][r0 - i0:r1 - i0, c0 - j0:c1 - j0] = t[k][r0 - ti * N:r1 - ti * N, c0 - tj * N:c1 - tj * N]
        return out, i0, j0

    _LAYERS = {"geom": ((3,), np.float32), "optic": ((4,), np.float32), "acoustic": ((2,), np.float32),
               "ice": ((), np.uint8), "anom": ((), np.int16)}

    def patch(self, level: int, xmin: float, xmax: float, ymin: float, ymax: float,
              layers: tuple[str, ...] = ("geom", "optic", "acoustic", "ice", "anom")) -> Patch:
        """Raster of the world covering the box, copied from the cached tiles of ``level``."""
        out, i0, j0 = self._assemble(LEVELS[level], xmin, xmax, ymin, ymax, {k: self._LAYERS[k] for k in layers},
                                     lambda ti, tj: self.tile(level, ti, tj))
        empty = {k: np.zeros((0,)) for k in self._LAYERS if k not in layers}
        c = LEVELS[level]
        return Patch(x0=i0 * c, y0=j0 * c, cell=c, **out, **empty)

    def scatter_patch(self, xmin: float, xmax: float, ymin: float, ymax: float) -> tuple[np.ndarray, float, float]:
        """Acoustic scatterers fixed to the ice: a complex Gaussian field (re, im) on the
        ``SCATTER_CELL`` grid, (n, m, 2) float32, with its origin (x0, y0).  It is what makes sonar
        speckle frozen while the vehicle is still and decorrelate as it moves."""
        out, i0, j0 = self._assemble(SCATTER_CELL, xmin, xmax, ymin, ymax, {"z": ((2,), np.float32)}, self._scatter_tile)
        return out["z"], i0 * SCATTER_CELL, j0 * SCATTER_CELL

    def _scatter_tile(self, ti: int, tj: int) -> dict:
        key = ("scatter", ti, tj)
        t = self._cache.get(key)
        if t is not None:
            self._cache.move_to_end(key)
            return t
        N = TILE_CELLS
        ii = (ti * N + np.arange(N))[:, None]
        jj = (tj * N + np.arange(N))[None, :]
        u1 = np.maximum(hash_uniform(ii, jj, salt_of(self.seed, "scatter-r")), 1e-12)
        u2 = hash_uniform(ii, jj, salt_of(self.seed, "scatter-a"))
        rad = np.sqrt(-np.log(u1))  # unit mean power: E|z|^2 = 1
        z = np.stack([rad * np.cos(2 * np.pi * u2), rad * np.sin(2 * np.pi * u2)], axis=-1)
        return self._cache_put(key, {"z": z.astype(np.float32)})

    # --- point queries --------------------------------------------------------------------------
    def relief_at(self, x, y, level: int = 1) -> np.ndarray:
        """Relief at scattered points (bilinear from the level's tiles)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        p = self.patch(level, x.min(), x.max(), y.min(), y.max(), layers=("geom",))
        r, cidx = p.to_index(x, y)
        return sample(np.ascontiguousarray(p.geom[..., 0]), r, cidx)
