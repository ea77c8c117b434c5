"""Sonar odometry speed on one core at 256 beams x 748 bins (budget: >= 30 frame pairs/s; the
dissertation measured 35 ms per pair for sparse LK).  Frames are rendered first, then timed.

    .venv/bin/python benchmarks/bench_sonar_odometry.py [--pairs N]
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from icenav.core.geometry import se3  # noqa: E402
from icenav.sim.sonar import SonarRenderer, SonarSpec  # noqa: E402
from icenav.sim.world import IceWorld  # noqa: E402
from icenav.sonar.odometry import ESTIMATORS, make_estimator  # noqa: E402
from machine import line as machine_line  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=60)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    w = IceWorld("all", 0)
    r = SonarRenderer(w, SonarSpec())
    g = r.spec.geometry
    frames = [r.render(se3(np.eye(3), [100 + 0.25 * i, 0.0, w.ice_draft + 2.5]), i)[0] for i in range(args.pairs + 1)]
    print(f"\n{machine_line()}")
    print(f"\nsonar odometry on one core, {args.pairs} pairs of {g.n_beams} beams x {g.n_bins} bins (budget >= 30 pairs/s)\n")
    print("| method | pairs/s | ms per pair | valid | budget (speed and >= 90 % valid) |")
    print("|---|---|---|---|---|")
    for name in sorted(ESTIMATORS):
        est = make_estimator(name, g)
        t = time.perf_counter()
        valid = sum(est.estimate(frames[i], frames[i + 1], i * 0.5, (i + 1) * 0.5, 2.35).valid for i in range(args.pairs))
        dt = time.perf_counter() - t
        pps = args.pairs / dt
        ok = pps >= 30 and valid >= 0.9 * args.pairs
        print(f"| {name} | {pps:.1f} | {1000 / pps:.1f} | {valid}/{args.pairs} | {'ok' if ok else 'MISSED'} |")


if __name__ == "__main__":
    main()
