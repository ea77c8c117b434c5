"""The four ice types of the dissertation's Table 7, as relief, optical and acoustic fields.

Each ice type turns a world-aligned grid into: relief (metres, positive = the ice underside hangs
lower, toward the vehicle), albedo (RGB, 0..1) and acoustic reflectivity and roughness.  The Blender
settings of Table 7 (displacement textures Dunes/Clouds/Noise/Voronoi with their strengths) are
translated into physical amplitudes and wavelengths:

| type | relief | look |
| --- | --- | --- |
| first-year | clouds 3 m / 3 cm, noise 10 cm / 2 mm | smooth, nearly featureless |
| multi-year | soft Voronoi 3.5 m / 0.45 m, clouds 1 m / 2 cm, noise 5 cm / 2 mm | smooth, strongly undulating; 0.2 m Voronoi cells in the albedo |
| platelet | dunes 0.6 m / 8 cm, clouds 1.5 m / 5 cm, platelets 4 cm / 1 cm | dune-like ridges, medium texture |
| frazil | crystals 5 cm / 2 cm, clouds 0.8 m / 10 cm, noise 1.5 cm / 4 mm | rough crystalline, most textured |

The base ice colour is Table 7's diffuse colour (R, G, B) = (0.5, 0.7, 0.8) at intensity 0.7.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .noise import fractal_noise_grid, salt_of, soft_voronoi_grid, value_noise_grid, voronoi_cells_grid

ICE_TYPES = ("first-year", "multi-year", "platelet", "frazil")
#: Short names used in scenario names.
ICE_SHORT = {"firstyear": "first-year", "multiyear": "multi-year", "platelet": "platelet", "frazil": "frazil"}

BASE_ALBEDO = 0.7 * np.array([0.5, 0.7, 0.8])
#: multi-year ice's small Voronoi cells (Table 7: Voronoi, size 0.2) as seen by the camera: cell size and
#: the half-width of the darker walls between cells (m), and the walls' and the facets' share of its texture.
#: They give the point cover of Table 14's Voronoi ice (48 %: between first-year ice with features and
#: platelet ice); the relief stays the smooth large-scale undulation, so the sonar sees no change.
MY_CELL, MY_WALL, MY_WALLS, MY_FACET = 0.2, 0.015, 0.6, 0.25


@dataclass(frozen=True)
class IceProps:
    name: str
    #: acoustic backscatter strength at normal incidence (relative) and roughness 0 (mirror) .. 1 (Lambertian)
    reflectivity: float
    roughness: float
    #: albedo contrast of the texture (fraction of the base albedo)
    albedo_contrast: float
    #: light transmitted through the ice from above (relative; thin first-year ice is brightest)
    transmission: float


ICE_PROPS = {
    "first-year": IceProps("first-year", reflectivity=0.35, roughness=0.08, albedo_contrast=0.03, transmission=1.0),
    "multi-year": IceProps("multi-year", reflectivity=0.5, roughness=0.15, albedo_contrast=0.4, transmission=0.5),
    "platelet": IceProps("platelet", reflectivity=0.8, roughness=0.55, albedo_contrast=0.22, transmission=0.7),
    "frazil": IceProps("frazil", reflectivity=1.0, roughness=0.9, albedo_contrast=0.35, transmission=0.6),
}


def ice_fields(name: str, xs: np.ndarray, ys: np.ndarray, cell: float, seed: int, relief_scale: float = 1.0):
    """Relief (m), albedo modulation (~[-1, 1], multiplied by the type's contrast) for one ice type
    on the grid ``xs`` x ``ys`` with spacing ``cell``.  Detail finer than two cells is left out."""
    nyq = 2.0 * cell
    s = lambda *k: salt_of(seed, name, *k)  # noqa: E731
    if name == "first-year":
        relief = 0.03 * fractal_noise_grid(xs, ys, 3.0, s("clouds"), octaves=3, min_wavelength=nyq)
        relief += 0.002 * fractal_noise_grid(xs, ys, 0.10, s("noise"), octaves=2, min_wavelength=nyq)
        tex = fractal_noise_grid(xs, ys, 0.5, s("alb"), octaves=4, min_wavelength=nyq)
    elif name == "multi-year":
        vor = soft_voronoi_grid(xs, ys, 3.5, s("voronoi"))
        relief = 0.45 * (1.0 - np.clip(vor, 0.0, 1.0)) ** 2
        relief += 0.02 * fractal_noise_grid(xs, ys, 1.0, s("clouds"), octaves=3, min_wavelength=nyq)
        relief += 0.002 * fractal_noise_grid(xs, ys, 0.05, s("noise"), octaves=2, min_wavelength=nyq)
        edge, facet = voronoi_cells_grid(xs, ys, MY_CELL, s("cells"))
        wall = max(MY_WALL, nyq)
        walls = (MY_WALL / wall) * np.exp(-0.5 * (edge / wall) ** 2)
        tex = (0.09 * (relief / 0.45 - 0.3) + 0.06 * fractal_noise_grid(xs, ys, 0.4, s("alb"), octaves=4, min_wavelength=nyq)
               + MY_FACET * facet - MY_WALLS * walls)
    elif name == "platelet":
        X, Y = np.asarray(xs)[:, None], np.asarray(ys)[None, :]
        ang = 0.5
        warp = 0.8 * fractal_noise_grid(xs, ys, 2.5, s("warp"), octaves=2, min_wavelength=nyq)
        phase = 2 * np.pi * ((X * np.cos(ang) + Y * np.sin(ang)) / 0.6 + warp)
        dunes = 0.5 + 0.5 * np.sin(phase + 0.7 * np.sin(phase))
        relief = 0.08 * dunes
        relief += 0.05 * fractal_noise_grid(xs, ys, 1.5, s("clouds"), octaves=3, min_wavelength=nyq)
        plate = fractal_noise_grid(xs, ys, 0.04, s("platelets"), octaves=2, min_wavelength=nyq)
        relief += 0.01 * plate
        tex = 0.6 * plate + 0.4 * (2 * dunes - 1)
    elif name == "frazil":
        crystals = fractal_noise_grid(xs, ys, 0.05, s("crystals"), octaves=2, gain=0.7, min_wavelength=nyq)
        relief = 0.02 * crystals
        relief += 0.10 * fractal_noise_grid(xs, ys, 0.8, s("clouds"), octaves=3, min_wavelength=nyq)
        fine = value_noise_grid(xs, ys, 0.015, s("fine")) if 0.015 >= nyq else 0.0
        relief = relief + 0.004 * fine
        tex = np.clip(1.4 * crystals + 0.5 * fine, -1.0, 1.0)
    else:  # pragma: no cover - guarded by the callers
        raise ValueError(f"unknown ice type {name!r}")
    return relief_scale * relief, np.clip(tex, -1.0, 1.0)
