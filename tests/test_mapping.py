"""Mapping (dissertation chapter 6): each algorithm against a case whose answer is known."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from icenav.config import MappingConfig
from icenav.core.lens import CameraIntrinsics
from icenav.mapping.clusters import dense_clusters, kmeans
from icenav.mapping.frame import FrameMapper, MappingStream, is_grayscale
from icenav.mapping.fused import ReliefContext, brightness_candidates, brightness_z, colour_mask, decide
from icenav.mapping.georef import AnomalyMerger, pixels_to_ice, world_to_pixels
from icenav.mapping.hue import (big_components, blue_threshold_detections, local_max_detections, local_max_hues, non_blue_percent)
from icenav.mapping.texture import coverage_mask, ice_class, point_cover

H, W = 480, 640
CFG = MappingConfig()


def ice_image(seed=0, hue_deg=190.0, noise=2.0, vignette=True) -> np.ndarray:
    """Smooth blue ice: one hue, a lamp falloff, sensor noise (BGR uint8)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / (W / 2) ** 2
    v = 150 * (1 - 0.45 * r2) if vignette else np.full((H, W), 150.0)
    hsv = np.zeros((H, W, 3), np.uint8)
    hsv[..., 0] = int(hue_deg / 2)
    hsv[..., 1] = 170
    hsv[..., 2] = np.clip(v, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR).astype(np.float32)
    img += rng.normal(0, noise, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def disc(img, centre, radius, bgr):
    out = img.copy()
    cv2.circle(out, centre, radius, bgr, -1)
    return out


# --- texture (section 6.2.1: the three cases) ----------------------------------------------------
def test_point_cover_of_the_three_cases():
    # many, evenly spread: discs of r = 20 on a 41 px grid do not overlap: n discs
    xs, ys = np.meshgrid(np.arange(20, W - 20, 41), np.arange(20, H - 20, 41))
    grid = np.column_stack([xs.ravel(), ys.ravel()])
    even = point_cover(grid, (H, W), 20)
    disc_px = int(coverage_mask([[100, 100]], (H, W), 20).sum())
    assert even == pytest.approx(100 * disc_px * len(grid) / (H * W), rel=1e-6)  # no overlap on this grid
    assert even > 60
    # as many, packed around one object: at most the 30 px box grown by r on each side
    rng = np.random.default_rng(0)
    packed = point_cover(rng.uniform(300, 330, (len(grid), 2)), (H, W), 20)
    assert packed <= 100 * 70 * 70 / (H * W)
    # few and spread: n discs without overlap
    few = point_cover([[100, 100], [300, 100], [500, 100], [100, 380], [500, 380]], (H, W), 20)
    assert few == pytest.approx(100 * 5 * disc_px / (H * W), rel=1e-9)
    assert even > 10 * few and even > 10 * packed


def euclidean_cover(pts, radius):
    """The definition: a pixel is covered when a feature (rounded to its pixel) lies at an offset inside
    the disc."""
    p = np.round(pts).astype(int)
    p = p[(p[:, 0] >= 0) & (p[:, 0] < W) & (p[:, 1] >= 0) & (p[:, 1] < H)]
    seeds = np.zeros((H + 2 * radius, W + 2 * radius), bool)
    seeds[p[:, 1] + radius, p[:, 0] + radius] = True
    want = np.zeros((H, W), bool)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dx * dx + dy * dy <= radius * radius:
                want |= seeds[radius + dy:radius + dy + H, radius + dx:radius + dx + W]
    return want.astype(np.uint8)


@pytest.mark.parametrize("radius", [1, 7, 20])
def test_coverage_mask_equals_the_euclidean_discs(radius):
    # against the definition: many features, few, none, and discs cut by every frame edge
    rng = np.random.default_rng(3)
    many = rng.uniform(-30, 670, (2000, 2))
    assert int(((many >= -0.5) & (many < [W - 0.5, H - 0.5])).all(1).sum()) > 1000
    for pts in (many, many[:7], many[:0]):
        assert np.array_equal(coverage_mask(pts, (H, W), radius), euclidean_cover(pts, radius))
    corners = np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1], [W / 2, 0.4]])
    assert np.array_equal(coverage_mask(corners, (H, W), radius), euclidean_cover(corners, radius))


def test_point_cover_ignores_the_static_mask_area():
    usable = np.ones((H, W), np.uint8)
    usable[:, : W // 2] = 0
    pts = [[W * 3 // 4, H // 2]]
    full = point_cover(pts, (H, W), 20)
    assert point_cover(pts, (H, W), 20, usable) == pytest.approx(2 * full)


def test_ice_class_from_cover_count_and_relief():
    assert ice_class(0.4, 2, 0.008, CFG) == "first-year"
    assert ice_class(0.4, 2, float("nan"), CFG) == "first-year"
    assert ice_class(3.0, 10, 0.05, CFG) == "multi-year"
    assert ice_class(40.0, 300, 0.03, CFG) == "multi-year"  # its cells
    assert ice_class(75.0, 800, 0.045, CFG) == "platelet"
    assert ice_class(75.0, 2000, 0.03, CFG) == "frazil"
    with pytest.raises(ValueError, match="smooth_cover_max"):
        MappingConfig(smooth_cover_max=50, rough_cover_min=40)


# --- point-feature anomalies (section 6.2.2) --------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_dense_knot_of_features_is_an_anomaly_and_even_texture_is_not(seed):
    rng = np.random.default_rng(seed)
    # sparse features on the left of the frame, a 20 px knot of 48 on the right: k = 3 isolates it
    spread = rng.uniform([0, 0], [250, H], (12, 2))
    knot = rng.uniform([400, 200], [420, 220], (48, 2))
    dets = dense_clusters(np.vstack([spread, knot]), 20, 30, 0.8)
    assert len(dets) == 1
    x, y, w, h = dets[0].bbox
    assert 400 <= x <= 402 and 200 <= y <= 202 and w <= 21 and h <= 21 and dets[0].score == 1.0
    assert dense_clusters(rng.uniform([0, 0], [W, H], (400, 2)), 20, 30, 0.8) == []  # even texture
    assert dense_clusters(knot[:15], 20, 30, 0.8) == []  # k = n / N_cluster < 1: nothing to cluster


# --- hue (sections 6.2.3-6.2.4) ----------------------------------------------------------------------
def test_kmeans_recovers_separated_groups_and_is_a_lloyd_fixed_point():
    rng = np.random.default_rng(5)
    centres = np.array([[60, 60], [300, 80], [580, 60], [120, 400], [400, 300], [600, 420]], float)
    pts = np.vstack([c + rng.normal(0, 6, (40, 2)) for c in centres])
    labels, got = kmeans(pts, len(centres))
    # each true group is one cluster, its centre the group's mean
    for g in range(len(centres)):
        mine = labels[g * 40:(g + 1) * 40]
        assert len(set(mine.tolist())) == 1
        assert np.allclose(got[mine[0]], pts[g * 40:(g + 1) * 40].mean(0), atol=1e-3)
    # Lloyd's fixed point: every point is nearest its own centre
    d = ((pts[:, None, :] - got[None]) ** 2).sum(2)
    assert np.array_equal(d.argmin(1), labels)
    # deterministic in the seed, whatever came before
    again, _ = kmeans(pts, len(centres))
    assert np.array_equal(again, labels)
    # all points the same: k clusters on one spot, no error
    lab1, c1 = kmeans(np.full((30, 2), 7.0), 3)
    assert np.allclose(c1, 7.0) and lab1.shape == (30,)


def test_pure_ice_hues_give_zero_non_blue_and_no_detection():
    img = ice_image()
    hue = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 0]
    assert non_blue_percent(hue, 82, 151) == 0.0
    assert local_max_detections(hue, CFG) == []
    assert blue_threshold_detections(hue, CFG) == []
    fm = FrameMapper(CFG, (H, W))
    r = fm.process(img)
    assert r.valid and r.non_blue == 0.0 and r.detections["local-max"] == [] and r.candidates == []


@pytest.mark.parametrize("bgr", [(40, 200, 200), (40, 160, 60)])  # yellow sponge, green ice
def test_non_blue_blob_of_known_size_is_found_with_its_area(bgr):
    img = disc(ice_image(), (300, 240), 25, bgr)
    area = int(coverage_mask([[300, 240]], (H, W), 25).sum())
    hue = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 0]
    assert non_blue_percent(hue, 82, 151) == pytest.approx(100 * area / (H * W), rel=0.02)
    for dets in (local_max_detections(hue, CFG), blue_threshold_detections(hue, CFG)):
        assert len(dets) == 1
        assert dets[0].area == pytest.approx(area, rel=0.03)
        assert dets[0].centroid == pytest.approx((300, 240), abs=1.0)


def test_local_max_hues_skip_band_grey_and_background():
    hist = np.zeros(180)
    hist[95] = 90000      # ice: inside the band
    hist[30] = 500        # a yellow peak
    hist[29] = hist[31] = 200
    hist[0] = hist[179] = 5000  # greys
    hist[60] = 1          # noise: below T_HL
    hist[10] = 40000      # background: above T_HH
    assert local_max_hues(hist, 82, 151, 0.0001, 0.1) == [30]


def test_grayscale_camera_keeps_texture_and_drops_hue():
    g = cv2.cvtColor(ice_image(), cv2.COLOR_BGR2GRAY)
    assert is_grayscale(g) and is_grayscale(cv2.cvtColor(g, cv2.COLOR_GRAY2BGR))
    r = FrameMapper(CFG, (H, W)).process(disc(g, (300, 240), 12, 255))
    assert r.valid and np.isfinite(r.texture) and np.isnan(r.non_blue)
    assert "local-max" not in r.detections and "blue-threshold" not in r.detections
    assert any("bright-blob" in d.evidence for d in r.candidates)


# --- fused detector --------------------------------------------------------------------------------
@pytest.mark.parametrize("bgr,cue", [((235, 235, 235), "bright-blob"), ((10, 10, 10), "dark-blob")])
def test_white_and_black_animals_found_by_brightness_and_not_by_hue(bgr, cue):
    img = disc(ice_image(seed=2), (200, 300), 7, bgr)  # ~150 px: below T_A (92 px is 0.03 %)... and hue-less
    hue = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 0]
    assert local_max_detections(hue, CFG) == []
    r = FrameMapper(CFG, (H, W)).process(img)
    found = [d for d in r.candidates if cue in d.evidence]
    assert len(found) == 1 and found[0].centroid == pytest.approx((200, 300), abs=2.0)
    fused = decide(r.candidates, False, (H, W), CFG)
    assert len(fused) == 1


def test_colour_cue_finds_a_purple_sponge_inside_the_blue_band():
    # hue 120 (OpenCV) is inside [82, 151]: the dissertation's band misses it; its chroma leaves the ice's
    hsv = np.uint8([[[120, 150, 170]]])
    bgr = tuple(int(v) for v in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
    img = disc(ice_image(seed=4), (320, 200), 20, bgr)
    hue = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 0]
    assert blue_threshold_detections(hue, CFG) == []
    m = colour_mask(img, CFG)
    inside = coverage_mask([[320, 200]], (H, W), 17).astype(bool)
    assert m[inside].mean() > 0.9 and m[~coverage_mask([[320, 200]], (H, W), 24).astype(bool)].mean() < 1e-4


def test_noise_and_vignetting_alone_give_no_fused_candidate():
    for seed in range(3):
        z = brightness_z(cv2.cvtColor(ice_image(seed=seed, noise=4.0), cv2.COLOR_BGR2GRAY), CFG)
        assert brightness_candidates(z, CFG) == []
        assert abs(float(np.median(z[:8]))) < 0.5  # the frame edges are not dark


def test_relief_context_decides_by_the_share_of_frames_with_edges():
    ctx = ReliefContext(window=10.0, share=0.4)
    out = []
    # 0-20 s: an isolated edge at 5 s; 20-40 s: edges in 3 frames of 4 (multi-year walls)
    for k in range(401):
        t = k * 0.1
        has = (abs(t - 5.0) < 0.25) or (t >= 20 and k % 4 != 0)
        out += ctx.push(t, has, k)
    out += ctx.finish()
    assert [k for k, _ in out] == list(range(401))
    flag = dict(out)
    assert not flag[50] and all(flag[k] for k in range(260, 401))


# --- georeferencing ----------------------------------------------------------------------------------
def up_camera_pose(x=10.0, y=-3.0, z=5.5, yaw=0.3):
    from icenav.core.geometry import rot_z, rotation_body_camera, se3

    T_wb = se3(rot_z(yaw), [x, y, z])
    T_bc = se3(rotation_body_camera(np.pi / 2), [0.4, 0.0, -0.1])
    return T_wb, T_bc


def test_pixels_to_ice_and_back_round_trip_through_the_lens():
    K = CameraIntrinsics.from_fov(W, H, 70.0, "radtan", (-0.15, 0.05, 0.001, -0.0008, 0.0))
    T_wb, T_bc = up_camera_pose()
    T_wc = T_wb @ T_bc
    px = np.array([[0.0, 0.0], [639, 479], [320, 240], [100, 400]])
    P = pixels_to_ice(K, T_wc, px, 3.0)
    assert np.allclose(P[:, 2], 3.0)
    back, front = world_to_pixels(K, T_wc, P)
    assert front.all() and np.allclose(back, px, atol=1e-3)
    # the principal point looks straight up: the ice point right above the camera
    c = pixels_to_ice(K, T_wc, [[K.cx, K.cy]], 3.0)[0]
    assert np.allclose(c[:2], T_wc[:2, 3], atol=1e-9)


def test_merger_joins_one_object_across_frames_and_keeps_two_apart():
    m = AnomalyMerger(margin=0.3, window=5)
    ring = lambda c, r: np.array(c) + r * np.column_stack([np.cos(np.linspace(0, 6.28, 12)), np.sin(np.linspace(0, 6.28, 12))])  # noqa: E731
    for f in range(10):
        m.add(f, f * 0.1, [5.0 + 0.01 * f, 2.0], ring([5.0, 2.0], 0.1), 200, (0, 0, 10, 10), {"dark-blob"})
        m.add(f, f * 0.1, [9.0, 2.0], ring([9.0, 2.0], 0.1), 100, (0, 0, 10, 10), {"colour"})
    final = m.pop_final(20) + m.finish()
    assert len(final) == 2
    # a run of detections along a track does not chain into one object metres long
    chain = AnomalyMerger(margin=0.3, window=5, max_radius=1.5)
    for f in range(60):
        chain.add(f, f * 0.1, [0.1 * f, 0.0], ring([0.1 * f, 0.0], 0.1), 50, (0, 0, 5, 5), {"features"})
    parts = chain.finish()
    assert len(parts) >= 2 and max(p.radius for p in parts) <= 1.5 + 1e-9
    a = min(final, key=lambda a: a.position[0])
    assert a.frames == list(range(10)) and np.allclose(a.position, [5.045, 2.0], atol=1e-3)


def test_wgs84_of_a_degree_of_latitude():
    from icenav.io.geo import local_to_wgs84

    lat, lon = local_to_wgs84(111132.954, 0.0, 45.0, 0.0)  # one degree of latitude at 45 deg is 111 132.954 m
    assert lat == pytest.approx(46.0, abs=2e-3) and lon == 0.0
    lat, lon = local_to_wgs84(0.0, 1000.0, -77.85, 166.67)
    assert lat == -77.85 and lon == pytest.approx(166.67 + 1000 / (6378137 * np.cos(np.radians(77.85)) / (1 - 0.00669438 * np.sin(np.radians(77.85)) ** 2) ** 0.5) * 180 / np.pi, rel=1e-9)


def test_stream_returns_every_frame_in_order_with_bad_ones_rejected():
    fm = FrameMapper(CFG.model_copy(update={"relief_window": 1.0}), (H, W))
    s = MappingStream(fm)
    out = []
    imgs = [ice_image(seed=k) for k in range(4)]
    for k, img in enumerate(imgs):
        out += s.push(k, 0.1 * k, img)
    out += s.push(4, 0.4, np.zeros((100, 100, 3), np.uint8))
    out += s.push(5, 0.5, None, reason="missing or unreadable image")
    out += s.push(6, 0.6, np.zeros((H, W, 3), np.uint8))
    out += s.finish()
    assert [i for i, _, _ in out] == list(range(7))
    reasons = {i: fm_.reason for i, _, fm_ in out if not fm_.valid}
    assert reasons == {4: "wrong size 100x100 (calibration: 640x480)", 5: "missing or unreadable image",
                       6: "black or saturated frame"}
    assert all("fused" in fm_.detections for _, _, fm_ in out if fm_.valid)


def test_static_mask_hides_the_vehicle_structure():
    img = ice_image(seed=5)
    cv2.rectangle(img, (0, 400), (W - 1, 440), (40, 40, 40), -1)  # a dark strut across the view
    cv2.rectangle(img, (100, 100), (130, 130), (40, 200, 220), -1)  # and a yellow object
    mask = np.zeros((H, W), np.uint8)
    mask[395:446] = 255
    bare = FrameMapper(CFG, (H, W)).process(img)
    masked = FrameMapper(CFG, (H, W), static_mask=mask).process(img)
    in_strut = lambda dets: [d for d in dets if d.bbox[1] + d.bbox[3] > 390]  # noqa: E731
    assert in_strut(bare.candidates) and in_strut(bare.detections["blue-threshold"])
    assert not in_strut(masked.candidates) and not in_strut(masked.detections["blue-threshold"])
    (c,) = [d.centroid for d in masked.detections["blue-threshold"]]
    assert c == pytest.approx((115, 115), abs=1.0)


def test_scorer_counts_found_false_and_frame_accuracy():
    from icenav.core.types import Detection
    from icenav.evaluation.mapping import MappingScorer
    from icenav.evaluation.mapping_truth import TruthAnomaly, TruthView, touches

    a = TruthAnomaly(1, "sponge", "first-year", np.array([0.0, 0.0]), 0.1, [np.zeros((4, 2))])
    b = TruthAnomaly(2, "sea-slug", "first-year", np.array([5.0, 0.0]), 0.1, [np.zeros((4, 2))])
    view = lambda i, x: TruthView(i, 400, (x, 100, 20, 20), np.ones((20, 20), np.uint8))  # noqa: E731
    det = lambda x: Detection("fused", (x, 100, 10, 10), (x + 5.0, 105.0), 100.0, np.zeros((0, 2)))  # noqa: E731
    assert touches((105, 105, 5, 5), view(1, 100)) and not touches((125, 100, 5, 5), view(1, 100))
    sc = MappingScorer([a, b], ("fused",))
    sc.add("first-year", 1.0, "first-year", {"fused": [det(100)]}, {1: view(1, 100)}, 0.0)       # hit: correct
    sc.add("first-year", 1.0, "first-year", {"fused": []}, {2: view(2, 300)}, 1.0)                # miss
    sc.add("first-year", 1.0, "first-year", {"fused": [det(500)]}, {}, 2.0)                        # false
    sc.add("platelet", 80.0, "platelet", {"fused": []}, {}, 3.0)                                   # correct
    s = sc.summary()
    d = s["detectors"]["fused"]
    assert s["anomalies_visible"] == 2 and d["found"] == 1 and d["missed"] == [2]
    assert d["false_frames"] == 1 and d["false_frames_pct"] == 25.0
    assert d["frame_accuracy_pct"] == {"first-year": pytest.approx(100 / 3), "platelet": 100.0}
    assert s["texture"]["first-year"]["frames"] == 1  # frames with nothing in view
    assert s["texture"]["first-year with features"]["frames"] == 2
    assert s["texture_consistent_pct"]["all"] == 100.0


def test_table15_counts_a_class_of_either_ice_type_in_a_mixed_view():
    """Over a boundary the view holds two ice types: a class naming either, with at least a third of
    the view, is consistent; strictly only the larger share is."""
    from icenav.evaluation.mapping import MappingScorer

    sc = MappingScorer([], ("fused",))
    sc.add("platelet", 8.0, "first-year", {}, {}, 0.0, {"platelet": 0.58, "first-year": 0.42})   # mixed: either
    sc.add("platelet", 8.0, "first-year", {}, {}, 1.0, {"platelet": 0.8, "first-year": 0.2})     # mostly platelet: wrong
    sc.add("platelet", 80.0, "platelet", {}, {}, 2.0, {"platelet": 1.0})
    sc.add("first-year", 1.0, "first-year", {}, {}, 3.0)                                         # mix unknown: strict
    s = sc.summary()
    assert s["texture_consistent_pct"] == {"first-year": 100.0, "platelet": pytest.approx(200 / 3), "all": 75.0}
    assert s["texture_consistent_strict_pct"] == {"first-year": 100.0, "platelet": pytest.approx(100 / 3), "all": 50.0}


def test_ice_mix_of_a_view_over_a_straight_boundary():
    """An up-looking camera centred over a boundary sees each side half; moved 10 m in, one type."""
    from icenav.core.geometry import se3
    from icenav.core.lens import CameraIntrinsics
    from icenav.evaluation.mapping_truth import TruthProjector

    K = CameraIntrinsics.from_fov(640, 480, 70.0)
    weights = lambda n, e: {"first-year": (n < 0).astype(float), "platelet": (n >= 0).astype(float)}  # noqa: E731
    pr = TruthProjector([], K, 3.0, ice_weights=weights)
    up = np.diag([1.0, -1.0, -1.0])  # camera z (optical axis) to world -z, toward the ice above
    mix = pr.ice_mix(se3(up, [0.0, 0.0, 5.5]))
    assert mix["first-year"] == pytest.approx(0.5, abs=0.04) and mix["platelet"] == pytest.approx(0.5, abs=0.04)
    assert pr.ice_mix(se3(up, [10.0, 0.0, 5.5])) == {"first-year": 0.0, "platelet": 1.0}
    assert pr.ice_mix(se3(np.eye(3), [0.0, 0.0, 5.5])) is None  # looking down: no ice in view
    assert TruthProjector([], K, 3.0).ice_mix(se3(up, [0.0, 0.0, 5.5])) is None  # layout unknown


def test_relief_context_needs_the_ice_own_relief_too():
    """Edges in most frames on ice whose large-scale relief is flat (first-year dense with cracks) are
    anomalies, not multi-year cell walls."""
    flat, domes = ReliefContext(10.0, 0.4, 0.022), ReliefContext(10.0, 0.4, 0.022)
    a, b = [], []
    for k in range(200):
        t = 0.1 * k
        a += flat.push(t, k % 4 != 0, k, 0.008)
        b += domes.push(t, k % 4 != 0, k, 0.05)
    a += flat.finish()
    b += domes.finish()
    assert not any(f for _, f in a) and all(f for _, f in b)


def test_boundary_crossing_settles_to_the_neighbouring_classes():
    """A short multi-year run between first-year and platelet is the footprint crossing the boundary:
    its first half takes the class before, the rest the class after; between two first-year frames it is
    first-year; a long run, or one not closed on both sides, stays multi-year."""
    from icenav.mapping.texture import settled_class

    t = [0.1 * i for i in range(12)]
    c = ["first-year"] * 3 + ["multi-year"] * 6 + ["platelet"] * 3  # run 0.3 .. 0.8 s, middle 0.55
    got = [settled_class(t, c, k, 2.0) for k in range(12)]
    assert got == ["first-year"] * 6 + ["platelet"] * 6
    c2 = ["first-year"] * 3 + ["multi-year"] * 6 + ["first-year"] * 3
    assert all(settled_class(t, c2, k, 2.0) == "first-year" for k in range(12))
    assert settled_class(t, c, 5, 0.4) == "multi-year"  # the run lasts 0.5 s
    assert settled_class(t, c, 5, 0.0) == "multi-year"  # off
    assert settled_class(t, c[3:], 2, 2.0) == "multi-year"  # not closed before
    assert settled_class(t, c, 1, 2.0) == "first-year"


def test_mapping_stream_settles_classes_as_frames_leave_its_window():
    from icenav.mapping.frame import FrameMap

    seq = ["first-year"] * 30 + ["multi-year"] * 20 + ["platelet"] * 30 + ["multi-year"] * 150 + ["frazil"] * 10

    class Mapper:
        cfg = MappingConfig(relief_window=20.0, boundary_run=5.0)

        def process(self, image, features=None):
            return FrameMap(True, "", 10.0, seq[image], 0.0, 5, {"features": []}, [], (48, 64), relief_sigma=0.01)

    stream = MappingStream(Mapper())
    out = []
    for k in range(len(seq)):
        out += stream.push(k, 0.1 * k, k)
    out += stream.finish()
    got = [fm.ice_class for _, _, fm in out]
    assert [i for i, _, _ in out] == list(range(len(seq)))
    assert got[:40] == ["first-year"] * 40 and got[40:80] == ["platelet"] * 40  # 2 s run settled at its middle
    assert got[80:230] == ["multi-year"] * 150  # 15 s: multi-year ice
    assert all(fm.texture_class == s for (_, _, fm), s in zip(out, seq))


def test_big_components_equal_labelling_the_whole_frame():
    # scattered pixels, and rings holding discs and other rings (components inside holes), at random
    # sizes and thresholds: the same components, areas, masks and order as OpenCV's whole-frame labelling
    rng = np.random.default_rng(5)
    for trial in range(400):
        h, w = (int(v) for v in rng.integers(5, 80, 2))
        m = (rng.random((h, w)) < rng.uniform(0.05, 0.7)).astype(np.uint8)
        if trial % 2:
            m[:] = 0
            for _ in range(int(rng.integers(1, 5))):
                c, r = (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(2, 20))
                cv2.circle(m, c, r, 1, int(rng.integers(1, 3)))
                cv2.circle(m, c, r // 3, 1, -1)
        min_area = int(rng.integers(1, 30))
        n, lab, stats, cents = cv2.connectedComponentsWithStatsWithAlgorithm(m, 8, cv2.CV_32S, cv2.CCL_BBDT)
        want = [j for j in range(1, n) if stats[j, cv2.CC_STAT_AREA] >= min_area]
        got = big_components(m, min_area)
        assert [tuple(int(v) for v in stats[j]) for j in want] == [(c.x, c.y, c.w, c.h, c.area) for c in got]
        for j, c in zip(want, got):
            assert np.allclose(cents[j], c.centroid, rtol=0, atol=1e-9)
            assert np.array_equal(c.mask, (lab[c.y:c.y + c.h, c.x:c.x + c.w] == j).astype(np.uint8))


def test_half_res_gaussian_is_the_gaussian_it_replaces():
    # an impulse at each of the 2x2 phases of the half-resolution grid: unit mass and the width sigma
    # (to 1 %); a smooth field: the exact blur's values to 1e-4 away from the borders; narrow: exact
    from icenav.core.blur import half_res_gaussian as wide_gaussian
    yy, xx = np.mgrid[:201, :241]
    for sigma in (4.0, 6.0, 9.0):
        var, mass = [], []
        for dy in (0, 1):
            for dx in (0, 1):
                x = np.zeros((201, 241), np.float32)
                x[100 + dy, 120 + dx] = 1
                y = wide_gaussian(x, sigma).astype(float)
                mass.append(y.sum())
                var.append([(y * (xx - 120 - dx) ** 2).sum() / y.sum(), (y * (yy - 100 - dy) ** 2).sum() / y.sum()])
        assert abs(np.mean(mass) - 1) < 1e-3
        assert np.allclose(np.sqrt(np.mean(var, 0)), sigma, rtol=0.01)
    f = cv2.GaussianBlur(np.random.default_rng(0).normal(100, 20, (240, 320)).astype(np.float32), (0, 0), 2)
    a, b = wide_gaussian(f, 6.0), cv2.GaussianBlur(f, (0, 0), 6.0)
    assert np.abs(a / b - 1)[20:-20, 20:-20].max() < 1e-4
    assert np.array_equal(wide_gaussian(f, 2.0), cv2.GaussianBlur(f, (0, 0), 2.0))
