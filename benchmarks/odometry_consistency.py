"""Do the odometry tables' covariances hold against the truth?  rms z per pair / over 10 pairs per
measured axis of every odometry table of each run (``icenav.evaluation.consistency``; what ``icenav
evaluate`` writes into metrics.md), one row per table; with ``--fused``, also the batch fusion of the
run's two tables (default FusionConfig, nav aiding as ``icenav fuse``): its nodes' x, y, yaw errors over
their marginal sigmas.

    .venv/bin/python benchmarks/odometry_consistency.py DATASET ODOMETRY_DIR [DATASET ODOMETRY_DIR ...] [--window 10] [--fused]

e.g. with the reference runs of fusion_data.py and camera_reference.py:

    benchmarks/odometry_consistency.py DATA/scurve-all-up-x1 DATA/runs/scurve-all-up-x1/odometry \\
        CAMDATA/scurve-all-fwd CAMDATA/runs/scurve-all-fwd/odometry
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from icenav.config import FusionConfig
from icenav.core.geometry import matrix_to_euler_zyx
from icenav.core.types import MOTION_AXES
from icenav.evaluation.consistency import covariance_consistency, node_consistency
from icenav.fusion import fuse
from icenav.pipeline import _nav_series
from icenav.io.dataset import Dataset
from icenav.io.odometry import read_camera_odometry, read_sonar_odometry


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pairs", nargs="+", help="DATASET ODOMETRY_DIR, repeated")
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--fused", action="store_true", help="also fuse the two tables and check the nodes' sigmas")
    args = ap.parse_args()
    if len(args.pairs) % 2:
        sys.exit("expected DATASET ODOMETRY_DIR pairs")
    print(f"rms z per pair / over {args.window} pairs (calibrated: 1 / 1; '-' not measured)\n")
    print("| dataset | table | " + " | ".join(MOTION_AXES) + " |")
    print("|---|---|" + "---|" * len(MOTION_AXES))
    for ds_path, odo in zip(args.pairs[::2], args.pairs[1::2]):
        ds = Dataset(ds_path, check_images=False)
        truth = ds.truth_poses()
        tables = {}
        for csv in sorted(Path(odo).glob("*.csv")):
            sonar = ds.sensors.get(csv.stem) is not None and ds.sensors[csv.stem].type == "fls"
            ms = tables["sonar" if sonar else "camera"] = (read_sonar_odometry if sonar else read_camera_odometry)(csv)
            c = covariance_consistency(ms, truth, args.window)
            cells = [f"{c[a].rms_z:.2f} / {'-' if c[a].window_rms_z is None else f'{c[a].window_rms_z:.2f}'}"
                     if a in c else "-" for a in MOTION_AXES]
            print(f"| {ds.name} | {csv.stem} | " + " | ".join(cells) + " |")
        if args.fused and len(tables) == 2:
            r = fuse(tables["sonar"], tables["camera"], FusionConfig(), _nav_series(ds))
            P = r.trajectory.poses
            xy_yaw = np.column_stack([P[:, 0, 3], P[:, 1, 3], [matrix_to_euler_zyx(T)[0] for T in P]])
            c = node_consistency(r.trajectory.stamps, xy_yaw, r.sigmas[:, [0, 1, 5]], truth)
            f = {a: 1e3 if a != "yaw" else 1e3 * np.degrees(1.0) for a in c}  # mm, mdeg
            cells = [f"{c[a].rms_z:.2f} (error rms {c[a].error_rms * f[a]:.1f} {'mm' if a != 'yaw' else 'mdeg'}, "
                     f"sd rms {c[a].claimed_sd_rms * f[a]:.1f})" if a in c else "-" for a in MOTION_AXES]
            print(f"| {ds.name} | fused nodes (rms z) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
