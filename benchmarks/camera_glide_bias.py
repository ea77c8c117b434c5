"""The camera's heading drift on a straight line: an up camera glides level over one ice type at
10 cm per frame (1 m/s at 10 Hz), the default run configuration estimates every pair in stream order
(keyframes as in a run), and the per-pair yaw error (the truth is zero) is averaged, with the lamp's
sideways offset from the camera varied.  A mean of a fraction of a millidegree per pair is a heading
drift of several millidegrees per metre, which the per-pair covariance cannot show and which the
fusion then takes in as heading.

    .venv/bin/python benchmarks/camera_glide_bias.py [--ice platelet ...] [--pairs 2000] [--lamp-y 0.15 0 -0.15]
        [--relief 1] [--param key=value ...]

Measured 2026-12-24 (2000 pairs per row, standard error of the mean 0.35 mdeg): platelet, relief 1,
lamp y +0.15 (the simulator's) / 0 / -0.15: -1.28 / -0.03 / +1.75 mdeg per pair (-12.8 / -0.3 / +17.5
mdeg per metre), step ratio 0.984 in all three.  An earlier version of this loop (renderer seed 1
instead of 3) gave -0.93 / +0.61 / +1.99, and with flat ice (relief 0, 1500 pairs, se 0.57) +0.66 / - /
+0.71 with step ratio 0.997.  So on relief the lamp's sideways offset turns into a heading bias of
about 1.5 mdeg per pair (15 mdeg per metre) per 0.15 m of offset: the shading of relief lit from one
side changes as the lamp moves with the vehicle, and the tracks on the two sides are pulled unequally.
Seed 1, 1500 pairs: ``--param flatten_sigma=8`` -1.68 / +1.18, the same difference; no flattening (0)
-2.77 / -1.37 (se 0.7).  Multi-year -1.00 / -0.50 (se 0.73): not resolved.  On the surge reference
mission the camera's yaw error mean per pair was -0.84 mdeg on platelet, -0.46 frazil, -0.25
multi-year (benchmarks/odometry_by_ice.py), which is what keeps the fused error above the sonar's
there.
"""

import os
import sys
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from camera_track_bias import ALTITUDE, arguments, parsed, renderer  # noqa: E402

from icenav.camera.odometry import CameraOdometry  # noqa: E402
from icenav.config import RunConfig  # noqa: E402
from icenav.core.geometry import matrix_to_euler_zyx, se3  # noqa: E402
from icenav.sim.world import IceWorld  # noqa: E402

STEP = 0.1  # m per frame


def glide(ice: str, lamp_y: float, n: int, relief: float, params: dict) -> dict:
    world = IceWorld(ice, 3, [], relief_scale=relief)
    spec, r = renderer(world, "lamp", lamp_y)
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", **{**RunConfig().camera.params(), **params})
    poses = (se3(np.eye(3), [20.0 + STEP * k, 5.0, world.ice_draft + ALTITUDE]) for k in range(n + 1))
    prev, yaw, step, lateral = None, [], [], []
    for k, P in enumerate(poses):
        img = r.render(P, k)[0]
        if prev is not None:
            m = est.estimate(prev, img, STEP * (k - 1), STEP * k, ALTITUDE, index=k - 1)
            if m.valid:
                yaw.append(1e3 * np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]))
                step.append(m.T[0, 3])
                lateral.append(1e3 * m.T[1, 3])
        prev = img
    y = np.array(yaw)
    return {"valid": len(y), "mean": y.mean(), "se": y.std() / np.sqrt(len(y)), "per_m": y.mean() / STEP,
            "step": np.mean(step) / STEP, "lateral": np.mean(lateral)}


def main():
    ap = arguments(2000, 1.0, "relief scale (0: flat ice)")
    ap.add_argument("--lamp-y", type=float, nargs="*", default=[0.15, 0.0, -0.15], help="m, lamp's sideways offset")
    args, params = parsed(ap)
    print(f"\nstraight level glide, {STEP * 100:.0f} cm per frame, {args.pairs} pairs per row, relief {args.relief:g}"
          + (f", params {params}" if params else "") + "; true yaw 0\n")
    print("| ice | lamp y m | valid | yaw err mean mdeg per pair | se | heading drift mdeg/m | step ratio | lateral mm per pair |")
    print("|---|---|---|---|---|---|---|---|")
    for ice in args.ice:
        for ly in args.lamp_y:
            g = glide(ice, ly, args.pairs, args.relief, params)
            print(f"| {ice} | {ly:+.2f} | {g['valid']}/{args.pairs} | {g['mean']:+.2f} | {g['se']:.2f} | {g['per_m']:+.1f} | "
                  f"{g['step']:.4f} | {g['lateral']:+.3f} |", flush=True)


if __name__ == "__main__":
    main()
