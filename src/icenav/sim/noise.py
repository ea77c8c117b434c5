"""Deterministic procedural noise evaluated on world-aligned grids.

Every field is a function of world coordinates and a seed only, so tiles generated independently join
without seams and the same seed gives the same bytes.  Value noise is a hashed integer lattice
interpolated with Catmull-Rom weights; on a regular grid the interpolation is two small matrix
products (``Wx @ L @ Wy.T``), which is what makes 1 cm tiles cheap enough to make on the fly.
"""

from __future__ import annotations

import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def hash_uniform(ix: np.ndarray, iy: np.ndarray, salt: int) -> np.ndarray:
    """Uniform [0, 1) float64 for integer lattice coordinates (any shape, broadcast) and a salt."""
    with np.errstate(over="ignore"):
        a = np.asarray(ix, dtype=np.int64).astype(np.uint64)
        b = np.asarray(iy, dtype=np.int64).astype(np.uint64)
        s = np.uint64(salt & 0xFFFFFFFFFFFFFFFF)
        z = _mix(a * _GOLD + s)
        z = _mix(z ^ (b + _GOLD + (s << np.uint64(1))))
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def salt_of(seed: int, *names) -> int:
    """A 64-bit salt from a seed and any labels (strings or ints), stable across runs and platforms."""
    h = np.array([seed & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64)
    with np.errstate(over="ignore"):
        for name in names:
            for ch in str(name).encode():
                h = _mix(h ^ np.uint64(ch) + _GOLD)
    return int(h[0])


def _catmull_rom_matrix(coords: np.ndarray, k0: int, m: int) -> np.ndarray:
    """(len(coords), m) interpolation weights from lattice values k0 .. k0+m-1 to ``coords``
    (given in lattice units)."""
    base = np.floor(coords).astype(np.int64)
    f = coords - base
    f2, f3 = f * f, f * f * f
    w = np.stack(
        [
            -0.5 * f3 + f2 - 0.5 * f,
            1.5 * f3 - 2.5 * f2 + 1.0,
            -1.5 * f3 + 2.0 * f2 + 0.5 * f,
            0.5 * f3 - 0.5 * f2,
        ],
        axis=1,
    )
    W = np.zeros((len(coords), m))
    rows = np.arange(len(coords))
    for o in range(4):
        W[rows, base - 1 + o - k0] = w[:, o]
    return W


def value_noise_grid(xs: np.ndarray, ys: np.ndarray, wavelength: float, salt: int) -> np.ndarray:
    """Value noise in [-1, 1] (roughly) on the grid ``xs`` (rows) x ``ys`` (columns), metres."""
    u = np.asarray(xs, dtype=np.float64) / wavelength
    v = np.asarray(ys, dtype=np.float64) / wavelength
    ku0, kv0 = int(np.floor(u.min())) - 1, int(np.floor(v.min())) - 1
    mu, mv = int(np.floor(u.max())) + 3 - ku0, int(np.floor(v.max())) + 3 - kv0
    L = hash_uniform(np.arange(ku0, ku0 + mu)[:, None], np.arange(kv0, kv0 + mv)[None, :], salt)
    L = 2.0 * L - 1.0
    Wu = _catmull_rom_matrix(u, ku0, mu)
    Wv = _catmull_rom_matrix(v, kv0, mv)
    return Wu @ L @ Wv.T


def fractal_noise_grid(
    xs: np.ndarray,
    ys: np.ndarray,
    wavelength: float,
    salt: int,
    octaves: int = 4,
    gain: float = 0.5,
    min_wavelength: float = 0.0,
) -> np.ndarray:
    """Sum of value-noise octaves (wavelength halving each time), normalised to about [-1, 1].

    Octaves shorter than ``min_wavelength`` (the grid's Nyquist limit) are left out, so a coarse
    level holds the same field as a fine one, less its finest detail.
    """
    total = np.zeros((len(xs), len(ys)))
    norm = 0.0
    amp = 1.0
    lam = wavelength
    for o in range(octaves):
        if lam >= min_wavelength:
            total += amp * value_noise_grid(xs, ys, lam, salt + 7919 * o)
        norm += amp
        amp *= gain
        lam *= 0.5
    return total / norm


def _seed_lattice(xs: np.ndarray, ys: np.ndarray, cell: float, salt: int, values: int = 2):
    """Grid coordinates in cells (u along axis 0, v along axis 1), and ``lookup(du, dv)`` giving, for
    every grid point, ``values`` hashes of its cell shifted by (du, dv): the seed jitter (u, v) and any
    further per-cell values.  Hashes are drawn once per cell of the grid's span, not once per point."""
    u = np.asarray(xs, dtype=np.float64)[:, None] / cell
    v = np.asarray(ys, dtype=np.float64)[None, :] / cell
    iu, iv = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    u0, v0 = int(iu.min()) - 1, int(iv.min()) - 1
    cu = np.arange(u0, int(iu.max()) + 2)[:, None]
    cv = np.arange(v0, int(iv.max()) + 2)[None, :]
    tables = [hash_uniform(cu, cv, salt + k) for k in range(values)]
    ru, rv = iu - u0, iv - v0

    def lookup(du: int, dv: int):
        return [t[ru + du, rv + dv] for t in tables]

    return u, v, iu, iv, lookup


def soft_voronoi_grid(xs: np.ndarray, ys: np.ndarray, cell: float, salt: int, sharpness: float = 6.0) -> np.ndarray:
    """Smooth distance (in cells, ~0..1) to the nearest jittered seed: a soft Worley F1 field.

    A soft minimum replaces the hard one, so the field undulates smoothly with gentle creases where
    cells meet (the Voronoi look of multi-year ice without sharp edges).
    """
    u, v, iu, iv, lookup = _seed_lattice(xs, ys, cell, salt)
    acc = np.zeros(np.broadcast_shapes(u.shape, v.shape))
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            ju, jv = lookup(du, dv)
            acc += np.exp(-sharpness * ((u - (iu + du + ju)) ** 2 + (v - (iv + dv + jv)) ** 2))
    return np.sqrt(np.maximum(-np.log(np.maximum(acc, 1e-300)) / sharpness, 0.0))


def voronoi_cells_grid(xs: np.ndarray, ys: np.ndarray, cell: float, salt: int) -> tuple[np.ndarray, np.ndarray]:
    """Hard Worley cells of a jittered seed lattice: (F2 - F1 in metres, zero on the walls between
    cells; a value in [-1, 1] drawn once per cell).  The cellular look of Blender's Voronoi texture
    that the dissertation's multi-year ice was displaced with (Table 7)."""
    u, v, iu, iv, lookup = _seed_lattice(xs, ys, cell, salt, values=3)
    shape = np.broadcast_shapes(u.shape, v.shape)
    f1, f2 = np.full(shape, np.inf), np.full(shape, np.inf)
    val = np.zeros(shape)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            ju, jv, jval = lookup(du, dv)
            d2 = (u - (iu + du + ju)) ** 2 + (v - (iv + dv + jv)) ** 2
            nearer = d2 < f1
            f2 = np.where(nearer, f1, np.minimum(f2, d2))
            val = np.where(nearer, jval, val)
            f1 = np.where(nearer, d2, f1)
    return cell * (np.sqrt(f2) - np.sqrt(f1)), 2.0 * val - 1.0


def noise_at_points(x: np.ndarray, y: np.ndarray, wavelength: float, salt: int) -> np.ndarray:
    """Value noise in [-1, 1] at scattered points (bilinear with smoothstep), for sparse queries."""
    u = np.asarray(x, dtype=np.float64) / wavelength
    v = np.asarray(y, dtype=np.float64) / wavelength
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    fu = fu * fu * (3 - 2 * fu)
    fv = fv * fv * (3 - 2 * fv)
    iu, iv = iu.astype(np.int64), iv.astype(np.int64)
    a = hash_uniform(iu, iv, salt)
    b = hash_uniform(iu + 1, iv, salt)
    c = hash_uniform(iu, iv + 1, salt)
    d = hash_uniform(iu + 1, iv + 1, salt)
    val = (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv
    return 2.0 * val - 1.0
