"""Sonar odometry on the reference scenarios, full length, beside the dissertation's Table 22.

Simulates each scenario rendering the sonar alone (``sensors=[sonar]``: the world stays the whole
scenario's, whose anomalies are placed along the cameras' views, so the sonar frames are the bytes the
fusion benchmarks' datasets hold; dropping the cameras from the config instead moved the anomalies,
and the 600 m rectangle read x / y 0.359 / 0.219 % on that world), runs the odometry and prints the
maximum accumulated and average frame-to-frame errors, and pairs/s.

    .venv/bin/python benchmarks/sonar_reference.py [--method lk-rigid] [--data DIR] [--distance-scale F]
        [--only NAME ...] [--param key=value ...]
"""

import argparse
import json
import os
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402

from icenav.config import parse_assignments  # noqa: E402
from icenav.evaluation.metrics import dissertation_errors  # noqa: E402
from icenav.evaluation.metrics import TABLE22  # noqa: E402
from icenav.io.dataset import Dataset  # noqa: E402
from icenav.pipeline import run_sonar_odometry  # noqa: E402
from icenav.sim.mission import simulate_unless_current  # noqa: E402
from icenav.sim.scenarios import scenario  # noqa: E402

TARGET = {
    "surge-all-up": {"x": 0.4, "y": 0.7},
    "rectangle-all-up": {"x": 0.25, "y": 0.25},
    "scurve-all-up": {"x": 0.5, "y": 0.5, "yaw": 0.04},
    "yaw-firstyear-up": {"yaw": 0.06}, "yaw-multiyear-up": {"yaw": 0.06},
    "yaw-platelet-up": {"yaw": 0.06}, "yaw-frazil-up": {"yaw": 0.06},
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--method", default="lk-rigid")
    ap.add_argument("--data", type=Path, default=Path("/tmp/icenav-sonar-reference"))
    ap.add_argument("--distance-scale", type=float, default=1.0, help="shorten every scenario (1 = full length)")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--param", action="append", default=[], help="estimator parameter, key=value (YAML value: 1.3, plane, [1, 2])")
    args = ap.parse_args()
    params = parse_assignments(args.param)
    tag = "".join(f"-{k}{v}" for k, v in params.items())
    cv2.setNumThreads(1)
    rows = []
    for name in args.only or TABLE22:
        cfg = scenario(name)
        cfg.trajectory.distance *= args.distance_scale
        cfg.trajectory.angle_deg *= args.distance_scale
        ds_path = args.data / f"{name}-x{args.distance_scale:g}"
        why = simulate_unless_current(cfg, ds_path, [cfg.sonar.id])
        if why:  # missing, or made by other simulator code, libraries or settings
            print(f"{name}: simulated ({why})", flush=True)
        ds = Dataset(ds_path)
        t = time.perf_counter()
        res = run_sonar_odometry(ds, args.data / "runs" / f"{name}-{args.method}{tag}", args.method, params=params)
        pps = res["pairs"] / (time.perf_counter() - t)
        e = dissertation_errors(res["trajectory"], ds.truth_poses())
        rows.append((name, e, res, pps))
    print(f"\nsonar odometry '{args.method}'{' ' + json.dumps(params) if params else ''}, max accumulated error (% of distance; yaw % of rotation), "
          "ours / dissertation Table 22 / issue target\n")
    print("| scenario | distance | valid pairs | x | y | yaw | frame-to-frame x, y (mm), yaw (deg) | pairs/s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, e, res, pps in rows:
        cells = []
        for k in ("x", "y", "yaw"):
            ours = e.max_accumulated[k]
            if k not in TABLE22[name]:
                cells.append(f"{ours.metres_or_deg:.2f} {'m' if k != 'yaw' else 'deg'}")
                continue
            ok = ours.percent is not None and ours.percent <= TARGET[name][k]
            cells.append(f"{ours.percent:.3f} / {TABLE22[name][k]:.2f} / {TARGET[name][k]:.2f} {'ok' if ok else 'MISSED'}")
        f = e.frame_to_frame
        print(f"| {name} | {e.distance:.0f} m, {e.rotation_deg:.0f} deg | {res['valid']}/{res['pairs']} | "
              f"{' | '.join(cells)} | {f['x'].metres_or_deg * 1000:.1f}, {f['y'].metres_or_deg * 1000:.1f}, "
              f"{f['yaw'].metres_or_deg:.3f} | {pps:.1f} |")


if __name__ == "__main__":
    main()
