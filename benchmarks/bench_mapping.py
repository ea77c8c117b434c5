"""Mapping speed on one core at 640x480 (budget: all detectors together >= 60 frames/s with the
features reused from odometry), and the per-algorithm table.  Frames are rendered first (each ice
type, with anomalies in view), then timed.

    .venv/bin/python benchmarks/bench_mapping.py [--frames N]
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from icenav.config import MappingConfig  # noqa: E402
from icenav.mapping import clusters, fused, hue, texture  # noqa: E402
from icenav.mapping.flatfield import region_candidates  # noqa: E402
from icenav.mapping.frame import FrameMapper  # noqa: E402
from machine import line as machine_line  # noqa: E402


def frames(n: int) -> list[np.ndarray]:
    """Frames along the all-ice surge mission: its four ice types and its anomalies."""
    from icenav.sim.camera import CameraRenderer
    from icenav.sim.mission import build
    from icenav.sim.scenarios import scenario

    m = build(scenario("surge-all-up"))
    r = CameraRenderer(m.world, m.cameras[0])
    t = m.times[m.cameras[0].id]
    pick = np.linspace(0, len(t) - 1, n).astype(int)
    poses = m.trajectory.poses(t[pick])
    return [r.render(T, int(k))[0] for T, k in zip(poses, pick)]


def timed(fn, items, reps=1):
    t = time.perf_counter()
    for _ in range(reps):
        for it in items:
            fn(it)
    return (time.perf_counter() - t) / (reps * len(items))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=120)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    imgs = frames(args.frames)
    cfg = MappingConfig()
    fm = FrameMapper(cfg, imgs[0].shape[:2])
    grays = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in imgs]
    clahe = [fm.clahe.apply(g) for g in grays]
    feats = [fm.extractor.extract(c) for c in clahe]
    hsvs = [cv2.cvtColor(i, cv2.COLOR_BGR2HSV) for i in imgs]
    small = fm.small_cfg
    f = cfg.fused_scale
    half = [cv2.resize(g, (g.shape[1] // f, g.shape[0] // f), interpolation=cv2.INTER_AREA) for g in grays]
    half_c = [cv2.resize(i, (i.shape[1] // f, i.shape[0] // f), interpolation=cv2.INTER_AREA) for i in imgs]
    for im, F in zip(imgs[:10], feats[:10]):  # warm up (and the lamp pattern)
        fm.process(im, F)
    rows = [
        ("features: CLAHE + Shi-Tomasi + SIFT (odometry's, when shared)", timed(lambda k: fm.extractor.extract(fm.clahe.apply(grays[k])), range(len(imgs)))),
        ("texture: point cover (Figure 61)", timed(lambda k: texture.point_cover(feats[k].points, grays[k].shape, cfg.cover_radius), range(len(imgs)))),
        ("feature anomalies: k-means (Figure 62)", timed(lambda k: clusters.dense_clusters(feats[k].points, cfg.n_cluster, cfg.box, cfg.t_cluster, cfg.cluster_min_points), range(len(imgs)))),
        ("HSV conversion", timed(lambda k: cv2.cvtColor(imgs[k], cv2.COLOR_BGR2HSV), range(len(imgs)))),
        ("non-blue % (Figure 64)", timed(lambda k: hue.non_blue_percent(hsvs[k][..., 0], cfg.blue_low, cfg.blue_high), range(len(imgs)))),
        ("local-max hue (Figure 67)", timed(lambda k: hue.local_max_detections(hsvs[k][..., 0], cfg), range(len(imgs)))),
        ("blue-threshold hue (Figure 68)", timed(lambda k: hue.blue_threshold_detections(hsvs[k][..., 0], cfg), range(len(imgs)))),
        ("fused: colour cue", timed(lambda k: fused.colour_mask(half_c[k], small), range(len(imgs)))),
        ("fused: brightness cue", timed(lambda k: fused.brightness_candidates(fused.brightness_z(half[k], small), small), range(len(imgs)))),
        ("fused: lamp flat-field regions", timed(lambda k: region_candidates(fm.flat.ratio(fm.flat.small(grays[k])), fm.flat.scale, cfg), range(len(imgs)))),
    ]
    # the budget line: the median of 5 passes, with their spread (this machine's speed varies by 10-20 %
    # from one minute to the next, mostly in memory-bound work that the speed index does not see)
    passes = sorted(timed(lambda k: fm.process(imgs[k], feats[k]), range(len(imgs))) for _ in range(5))
    both = passes[2]
    own = timed(lambda k: fm.process(imgs[k]), range(len(imgs)))
    n_pts = np.array([len(F) for F in feats])
    print(f"\n{machine_line()}")
    print(f"\nmapping on one core, {len(imgs)} frames of {imgs[0].shape[1]}x{imgs[0].shape[0]} across the four ice types "
          f"(features per frame: median {int(np.median(n_pts))}, max {n_pts.max()})\n")
    print("| stage | ms per frame | frames/s |")
    print("|---|---|---|")
    for name, dt in rows:
        print(f"| {name} | {dt * 1e3:.2f} | {1 / dt:.0f} |")
    print(f"| **all detectors, features reused** (budget >= 60 frames/s; median of 5 passes, "
          f"{1 / passes[-1]:.0f}-{1 / passes[0]:.0f} frames/s) | {both * 1e3:.2f} | {1 / both:.0f} "
          f"{'ok' if 1 / both >= 60 else 'MISSED'} |")
    print(f"| everything, features extracted here (`icenav map`) | {own * 1e3:.2f} | {1 / own:.0f} |")


if __name__ == "__main__":
    main()
