"""Rendering speed on one core at the default sizes (640x480 camera, 256 beams x 748 bins sonar).

Two figures per sensor: steady (the same stretch of ice, tiles cached) and moving (along a reference
all-ice surge at 0.5 m/s: 5 cm between camera frames, 25 cm between sonar frames, so the cost of
making new world tiles is included).  Budget (DESIGN.md section 6): >= 15 frames/s each.

    .venv/bin/python benchmarks/bench_render.py [--frames N]
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from icenav.config import CameraConfig, SonarConfig  # noqa: E402
from icenav.core.geometry import se3  # noqa: E402
from icenav.sim.anomalies import place_along  # noqa: E402
from icenav.sim.camera import CameraRenderer  # noqa: E402
from icenav.sim.mission import camera_spec, sonar_spec  # noqa: E402
from icenav.sim.sonar import SonarRenderer  # noqa: E402
from icenav.sim.world import IceWorld  # noqa: E402
from machine import line as machine_line  # noqa: E402


def fps(render, poses):
    render(poses[0])  # warm-up
    t = time.perf_counter()
    for i, T in enumerate(poses):
        render(T, i)
    return len(poses) / (time.perf_counter() - t)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    n = args.frames
    rows = []
    world = IceWorld("all", 0, place_along(np.array([[0.0, 0.0], [400.0, 0.0]]), 0, 40, 0.5))
    z = world.ice_draft + 2.5
    for label, cam in (("camera up-looking 640x480", CameraConfig(id="up", tilt_deg=90)),
                       ("camera forward 640x480", CameraConfig(id="fwd", tilt_deg=0))):
        r = CameraRenderer(world, camera_spec(cam))
        still = [se3(np.eye(3), [100.0, 0.0, z])] * n
        moving = [se3(np.eye(3), [150.0 + 0.05 * i, 0.0, z]) for i in range(n)]
        rows.append((label, fps(lambda T, i=0: r.render(T, i), still), fps(lambda T, i=0: r.render(T, i), moving)))
    s = SonarRenderer(world, sonar_spec(SonarConfig()))
    g = s.spec.geometry
    still = [se3(np.eye(3), [100.0, 0.0, z])] * n
    moving = [se3(np.eye(3), [200.0 + 0.25 * i, 0.0, z]) for i in range(n)]
    rows.append((f"sonar {g.n_beams} beams x {g.n_bins} bins", fps(lambda T, i=0: s.render(T, i), still),
                 fps(lambda T, i=0: s.render(T, i), moving)))
    print(f"\n{machine_line()}")
    print(f"\nrendering on one core, {n} frames each (budget >= 15 frames/s)\n")
    print(f"| {'sensor':32s} | steady (fr/s) | moving (fr/s) | budget |")
    print(f"|{'-' * 34}|{'-' * 15}|{'-' * 15}|{'-' * 8}|")
    for label, a, b in rows:
        print(f"| {label:32s} | {a:13.1f} | {b:13.1f} | {'ok' if min(a, b) >= 15 else 'MISSED':6s} |")


if __name__ == "__main__":
    main()
