"""Table 21-style comparison of the sonar odometry methods on rendered frame pairs.

Moving pairs: random motions of the reference magnitudes (up to 0.25 m and 1 deg per frame) over
every ice type; accurate = translation error < 2 cm and yaw error < 0.2 deg.  Noise-only pairs (the
sonar without returns) and non-sequential pairs (two places 30 m apart) should be rejected.  The
dissertation's Table 21 (real lake data): sparse LK mean 90-100 % accurate, rejection 92-100 %.

    .venv/bin/python benchmarks/sonar_methods.py [--pairs N]
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from icenav.core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, se3  # noqa: E402
from icenav.sim.sonar import SonarRenderer, SonarSpec  # noqa: E402
from icenav.sim.world import IceWorld  # noqa: E402
from icenav.sonar.odometry import ESTIMATORS, make_estimator  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=40, help="pairs of each kind")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(7)
    w = IceWorld("all", 3)
    r = SonarRenderer(w, SonarSpec())
    g = r.spec.geometry
    z = w.ice_draft + 2.5
    moving, noise, jumps = [], [], []
    for k in range(args.pairs):
        x0, y0 = rng.uniform(0, 160), rng.uniform(-40, 40)  # all four ice types
        mot = (rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.25), np.radians(rng.uniform(-1, 1)))
        T0 = se3(euler_zyx_to_matrix(rng.uniform(-3, 3), 0, 0), [x0, y0, z])
        T1 = T0 @ se3(euler_zyx_to_matrix(mot[2], 0, 0), [mot[0], mot[1], 0])
        moving.append((r.render(T0, 3 * k)[0], r.render(T1, 3 * k + 1)[0], mot))
        noise.append((r.render(T0, 3 * k, no_returns=True)[0], r.render(T1, 3 * k + 1, no_returns=True)[0]))
        T2 = se3(np.eye(3), [x0 + 30, y0, z])
        jumps.append((moving[-1][0], r.render(T2, 3 * k + 2)[0]))
    print(f"\n{args.pairs} pairs of each kind, 256 beams x 748 bins, one core\n")
    print("| method | accurate moving pairs | rejected moving | rms error (mm, mm, deg) | noise-only rejected | non-sequential rejected | ms per pair |")
    print("|---|---|---|---|---|---|---|")
    for name in sorted(ESTIMATORS):
        est = make_estimator(name, g)
        t = time.perf_counter()
        errs, acc, rej = [], 0, 0
        for k, (a, b, mot) in enumerate(moving):
            m = est.estimate(a, b, 10.0 * k, 10.0 * k + 0.5, 2.5 + g.position[2])
            if not m.valid:
                rej += 1
                continue
            e = np.array([m.T[0, 3] - mot[0], m.T[1, 3] - mot[1], np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0] - mot[2])])
            errs.append(e)
            acc += (np.hypot(e[0], e[1]) < 0.02) and (abs(e[2]) < 0.2)
        dt = (time.perf_counter() - t) / len(moving)
        nrej = sum(not est.estimate(a, b, 1e4 + 10.0 * k, 1e4 + 10.0 * k + 0.5, 2.35).valid for k, (a, b) in enumerate(noise))
        jrej = sum(not est.estimate(a, b, 2e4 + 10.0 * k, 2e4 + 10.0 * k + 0.5, 2.35).valid for k, (a, b) in enumerate(jumps))
        e = np.array(errs) if errs else np.full((1, 3), np.nan)
        rms = np.sqrt(np.nanmean(e * e, axis=0))
        n = args.pairs
        print(f"| {name} | {100 * acc / n:.0f} % | {100 * rej / n:.0f} % | {rms[0] * 1000:.1f}, {rms[1] * 1000:.1f}, {rms[2]:.3f} | "
              f"{100 * nrej / n:.0f} % | {100 * jrej / n:.0f} % | {1000 * dt:.0f} |")


if __name__ == "__main__":
    main()
