"""Camera odometry speed on one core at 640 x 480 (budget: >= 30 frames/s for ``auto``), with the
per-stage table the issue asks for (preprocessing = grey + flattening + CLAHE, features, LK, model
fitting).  Frames of an up-looking camera are rendered first over each ice type (0.5 m/s at 10 Hz
with a slow turn, the reference missions' motion), then timed in stream order, so a frame's
preprocessing is done once as in a run.

    .venv/bin/python benchmarks/bench_camera_odometry.py [--frames N] [--param key=value ...]
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from icenav.camera.odometry import CameraOdometry  # noqa: E402
from icenav.config import CameraConfig, parse_assignments  # noqa: E402
from icenav.core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, se3, se3_inverse  # noqa: E402
from icenav.sim.camera import CameraRenderer  # noqa: E402
from icenav.sim.mission import camera_spec  # noqa: E402
from icenav.sim.world import IceWorld  # noqa: E402
from machine import line as machine_line  # noqa: E402

ICE = ("first-year", "multi-year", "platelet", "frazil")
STAGES = ("preprocess", "features", "LK", "homography", "essential", "GRIC", "dense")


def frames(ice: str, n: int):
    w = IceWorld(ice, 3, [])
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    r = CameraRenderer(w, spec, seed=3)
    poses, imgs = [], []
    for i in range(n + 1):
        yaw = np.radians(0.95) * 0.1 * i  # 0.95 deg/s
        T = se3(euler_zyx_to_matrix(yaw, 0, 0), [50.0 + 0.05 * i * np.cos(yaw / 2), 0.05 * i * np.sin(yaw / 2), w.ice_draft + 2.5])
        poses.append(T)
        imgs.append(r.render(T, i)[0])
    return spec, poses, imgs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60, help="frames per ice type")
    ap.add_argument("--param", action="append", default=[], help="CameraOdometryParams override, key=value (YAML value: 1.3, plane, [1, 2])")
    ap.add_argument("--methods", nargs="*", default=["auto", "homography", "essential"])
    args = ap.parse_args()
    cv2.setNumThreads(1)
    params = parse_assignments(args.param)
    data = {ice: frames(ice, args.frames) for ice in ICE}
    print(f"\n{machine_line()}")
    print(f"\ncamera odometry on one core, 640 x 480, {args.frames} pairs per ice type in stream order"
          f"{' ' + json.dumps(params) if params else ''} (budget: auto >= 30 frames/s)\n")
    print("| method | ice | frames/s | ms per frame | " + " | ".join(f"{s} ms" for s in STAGES)
          + " | valid | yaw err rms mdeg | step err rms mm | budget |")
    print("|---|---|---|---|" + "---|" * len(STAGES) + "---|---|---|---|")
    for method in args.methods:
        total = 0.0
        for ice, (spec, poses, imgs) in data.items():
            est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, method, **params)
            ey, et, valid = [], [], 0
            t = time.perf_counter()
            for i in range(args.frames):
                m = est.estimate(imgs[i], imgs[i + 1], 0.1 * i, 0.1 * (i + 1), 2.5, index=i)
                if m.valid:
                    valid += 1
                    T = se3_inverse(poses[i]) @ poses[i + 1]
                    ey.append(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0] - matrix_to_euler_zyx(T[:3, :3])[0]))
                    if m.scale_known:
                        et.append(np.linalg.norm(m.T[:2, 3] - T[:2, 3]))
            dt = time.perf_counter() - t
            total += dt
            fps = args.frames / dt
            st = " | ".join(f"{1e3 * est.seconds[s] / args.frames:.1f}" for s in STAGES)
            rms = lambda v, u: f"{u * np.sqrt(np.mean(np.square(v))):.1f}" if v else "-"  # noqa: E731
            ok = "" if method != "auto" else ("ok" if fps >= 30 else "MISSED")
            print(f"| {method} | {ice} | {fps:.1f} | {1e3 / fps:.1f} | {st} | {valid}/{args.frames} | {rms(ey, 1e3)} | {rms(et, 1e3)} | {ok} |")
        n = args.frames * len(data)
        print(f"| {method} | all | {n / total:.1f} | {1e3 * total / n:.1f} |" + " |" * len(STAGES) + " | | | "
              + ("" if method != "auto" else "ok" if n / total >= 30 else "MISSED") + " |")


if __name__ == "__main__":
    main()
