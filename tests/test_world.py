"""The procedural ice world: seamless tiles, determinism, levels, layout, anomalies, bounded memory."""

import numpy as np

from icenav.sim.anomalies import KIND_NAMES, place_along
from icenav.sim.ice import ICE_TYPES
from icenav.sim.noise import voronoi_cells_grid
from icenav.sim.world import LEVELS, TILE_CELLS, IceWorld


def test_patch_is_seamless_across_tiles():
    w = IceWorld("all", 1)
    c = LEVELS[0]
    edge = TILE_CELLS * c  # a tile boundary at x = edge
    p = w.patch(0, edge - 0.5, edge + 0.5, 0.2, 0.8)
    relief = p.geom[..., 0]
    i = int(round((edge - p.x0) / c))  # first row of the second tile
    # the step across the boundary is like any other step (no seam)
    steps = np.abs(np.diff(relief, axis=0)).mean(axis=1)
    assert steps[i - 1] < 3 * np.median(steps) + 1e-6
    # a patch with another origin holds the same values at the same cells
    q = w.patch(0, edge - 0.2, edge + 0.3, 0.3, 0.6)
    di, dj = int(round((q.x0 - p.x0) / c)), int(round((q.y0 - p.y0) / c))
    assert np.array_equal(q.geom, p.geom[di:di + q.geom.shape[0], dj:dj + q.geom.shape[1]])


def test_same_seed_same_world_other_seed_other_world():
    a = IceWorld("frazil", 3).patch(0, 0, 1, 0, 1).optic
    b = IceWorld("frazil", 3).patch(0, 0, 1, 0, 1).optic
    c = IceWorld("frazil", 4).patch(0, 0, 1, 0, 1).optic
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_levels_agree():
    w = IceWorld("multi-year", 2)
    fine = w.patch(0, 0, 4, 0, 4).geom[..., 0]
    coarse = w.patch(1, 0, 4, 0, 4).geom[..., 0]
    # coarse cells (4 cm) are the average of the fine field up to its finest detail
    x = np.linspace(0.3, 3.7, 30)
    y = np.linspace(0.3, 3.7, 30)
    X, Y = np.meshgrid(x, y, indexing="ij")
    f = w.relief_at(X, Y, level=0)
    g = w.relief_at(X, Y, level=1)
    assert np.abs(f - g).max() < 0.01 and fine.std() > 0.02 and coarse.std() > 0.02


def test_ice_types_differ_as_table_7():
    """Relief and texture: first-year smoothest, multi-year most undulating, frazil most textured."""
    stats = {}
    for t in ICE_TYPES:
        p = IceWorld(t, 5).patch(0, 0, 3, 0, 3)
        relief = p.geom[..., 0]
        albedo = p.optic[..., 1]
        slope = np.hypot(p.geom[..., 1], p.geom[..., 2])
        stats[t] = (relief.std(), slope.mean(), albedo.std() / albedo.mean())
    assert stats["first-year"][0] < 0.02 and stats["first-year"][2] < 0.03
    big = IceWorld("multi-year", 5).patch(1, 0, 12, 0, 12).geom[..., 0]
    assert big.max() - big.min() > 0.2  # strongly undulating at metre scales
    tex = [stats[t][2] for t in ("first-year", "platelet", "frazil")]
    assert tex == sorted(tex) and stats["multi-year"][2] > stats["first-year"][2]
    # multi-year's cells are albedo only: its relief is no rougher at the camera's scale than platelet's
    assert stats["multi-year"][1] < stats["platelet"][1]
    assert stats["frazil"][1] > stats["platelet"][1] > stats["first-year"][1]


def test_voronoi_cells_are_cells():
    """F2 - F1 is zero on the walls and positive inside; one value per cell; about one cell per cell area."""
    xs = ys = (np.arange(400) + 0.5) * 0.005  # 2 m x 2 m at 5 mm
    edge, val = voronoi_cells_grid(xs, ys, 0.2, 7)
    assert edge.min() >= 0 and edge.min() < 0.005 and edge.max() > 0.05
    assert np.abs(val).max() <= 1
    cells = np.unique(val)
    assert 60 < len(cells) < 160  # 100 cells of 0.2 m in 4 m2, give or take the border
    # values change only across walls: neighbours with different values sit close to a wall
    change = val[1:, :] != val[:-1, :]
    assert np.all(np.minimum(edge[1:, :], edge[:-1, :])[change] < 0.011)


def test_rendered_texture_ranks_as_table_14():
    """Point cover of one up-looking frame per ice type, 2.5 m below: first-year < multi-year < platelet < frazil
    (Table 14: 0.18, 48.0, 48.6, 94.6 %)."""
    import cv2

    from icenav.config import CameraConfig, MappingConfig
    from icenav.core.geometry import se3
    from icenav.mapping.frame import FrameMapper
    from icenav.mapping.texture import point_cover
    from icenav.sim.camera import CameraRenderer
    from icenav.sim.mission import camera_spec

    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    fm = FrameMapper(MappingConfig(), (spec.intrinsics.height, spec.intrinsics.width))
    cover = {}
    for t in ("first-year", "multi-year", "platelet", "frazil"):
        w = IceWorld(t, 5, [])
        img, _ = CameraRenderer(w, spec, seed=1).render(se3(np.eye(3), [20.0, 7.0, w.ice_draft + 2.5]), 0)
        g = fm.clahe.apply(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        cover[t] = point_cover(fm.extractor.extract(g).points, g.shape, 20)
    c = list(cover.values())
    assert c == sorted(c), cover
    assert cover["first-year"] < 5 and 25 < cover["multi-year"] < 60 and cover["frazil"] > 75, cover


def test_all_ice_layout_cycles_types_along_surge_path():
    w = IceWorld("all", 0)
    x = np.arange(0, 600, 1.0)
    types = w.layout.ice_type_at(x, np.zeros_like(x))
    for k in range(4):
        runs = np.flatnonzero(np.diff((types == k).astype(int)) == 1)
        assert np.any(types == k) and len(runs) >= 3  # each type entered several times
    assert types[0] == types[5]  # the start lies inside a region, not on a boundary


def test_anomaly_kinds_and_truth_polygons():
    path = np.array([[0.0, 0.0], [400.0, 0.0]])
    an = place_along(path, 1, 32, 0.5)
    w = IceWorld("all", 0, an)
    assert len(an) >= 24 and {a.kind for a in an} == set(KIND_NAMES)
    per_kind = {}
    for a in an:
        per_kind.setdefault(a.kind, set()).add(a.ice_type)
    assert all(len(v) >= 2 for v in per_kind.values()), per_kind  # every kind in several ice types
    # rasterised where its polygon says
    a = next(x for x in an if x.kind == "green-ice")
    p = w.patch(0, a.center[0] - 0.05, a.center[0] + 0.05, a.center[1] - 0.05, a.center[1] + 0.05)
    assert np.all(p.anom == a.id) and p.optic[..., 1].mean() < 0.35
    d = next(x for x in an if x.kind == "ice-deformation")
    assert w.relief_at(np.array([d.center[0]]), np.array([d.center[1]]))[0] > 0.2  # topographic


def test_tile_cache_is_bounded():
    w = IceWorld("frazil", 0, cache_mb=20)
    for k in range(12):
        w.patch(0, k * 2.6, k * 2.6 + 1, 0, 1)
    assert w._cache_bytes <= 20 * 2**20 + 1 and w.tiles_made >= 12
