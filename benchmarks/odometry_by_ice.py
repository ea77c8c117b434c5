"""Where along a reference mission each sensor's odometry goes wrong: per ice section (from the
simulator's labels), the accumulated yaw error of sonar alone, camera alone and fused; and per ice
type, each odometry's valid share, yaw ratio (sum estimated / sum true over valid pairs), yaw error
rms and mean per pair, step-length ratio, and NEES (each pair's error normalised by its own
covariance: whether the covariance the fusion weighs by is right).  Uses the datasets and odometry of ``fusion_data.py``.

    .venv/bin/python benchmarks/odometry_by_ice.py [--data DIR] [--mission scurve-all-up] [--noise covariance]

Camera alone integrates rejected pairs as no motion, so its section errors include its gaps; the
per-pair ratios are over valid pairs only.
"""

import argparse
import os
import sys
from collections import defaultdict
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from fusion_data import DATA, prepare  # noqa: E402

from icenav.config import FusionConfig  # noqa: E402
from icenav.core.geometry import matrix_to_euler_zyx, se3_inverse  # noqa: E402
from icenav.core.types import SONAR_AXES  # noqa: E402
from icenav.evaluation.by_ice import labels_table  # noqa: E402
from icenav.fusion import fuse  # noqa: E402
from icenav.io.dataset import Dataset  # noqa: E402
from icenav.io.odometry import read_camera_odometry, read_sonar_odometry  # noqa: E402
from icenav.pipeline import _nav_series, integrate, pick_camera  # noqa: E402


def labels(ds: Dataset):
    """The labels of the camera a run takes (the up-looking one: the ice above the vehicle)."""
    t, ice, _ = labels_table(*ds.truth_labels(), camera=pick_camera(ds).id)
    return t, ice


def sections(t, ice, min_s=5.0):
    out, s0 = [], 0
    for i in range(1, len(ice) + 1):
        if i == len(ice) or ice[i] != ice[s0]:
            if t[i - 1] - t[s0] >= min_s:
                out.append((ice[s0], t[s0], t[i - 1]))
            s0 = i
    return out


def unwrapped_yaw(traj):
    return np.asarray(traj.stamps), np.unwrap([matrix_to_euler_zyx(P[:3, :3])[0] for P in traj.poses])


XY_YAW_IDX = tuple(int(i) for i in np.flatnonzero(SONAR_AXES))
XY_YAW = np.ix_(XY_YAW_IDX, XY_YAW_IDX)


def per_pair(motions, truth, t_lab, ice):
    ts = np.asarray(truth.stamps)

    def pose(t):
        return truth.poses[int(np.clip(np.searchsorted(ts, t), 0, len(ts) - 1))]

    S = defaultdict(lambda: defaultdict(list))
    for m in motions:
        kind = ice[int(np.clip(np.searchsorted(t_lab, m.t0), 0, len(t_lab) - 1))]
        S[kind]["pairs"].append(1)
        if not m.valid:
            continue
        T = se3_inverse(pose(m.t0)) @ pose(m.t1)
        S[kind]["ye"].append(matrix_to_euler_zyx(m.T[:3, :3])[0])
        S[kind]["yt"].append(matrix_to_euler_zyx(T[:3, :3])[0])
        S[kind]["se"].append(float(np.linalg.norm(m.T[:2, 3])))
        S[kind]["st"].append(float(np.linalg.norm(T[:2, 3])))
        if m.covariance is not None and m.scale_known:
            C = np.asarray(m.covariance, float)[XY_YAW]
            e = np.array([m.T[0, 3] - T[0, 3], m.T[1, 3] - T[1, 3], S[kind]["ye"][-1] - S[kind]["yt"][-1]])
            keep = np.asarray(m.axes, bool)[list(XY_YAW_IDX)]
            if keep.any() and np.isfinite(C[np.ix_(keep, keep)]).all():
                Ck = C[np.ix_(keep, keep)]
                S[kind]["nees"].append(float(e[keep] @ np.linalg.solve(Ck, e[keep])) / keep.sum())
                if keep[2]:
                    S[kind]["nees_yaw"].append(float(e[2] ** 2 / C[2, 2]))
    return S


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--mission", default="scurve-all-up")
    ap.add_argument("--noise", default="covariance")
    args = ap.parse_args()
    ds_path, run = prepare(args.mission, args.data, log=lambda s: print(s, file=sys.stderr, flush=True))
    ds = Dataset(ds_path, check_images=False)
    truth = ds.truth_poses()
    son = read_sonar_odometry(run / "odometry" / "fls.csv")
    cam = read_camera_odometry(next((run / "odometry").glob("cam_*.csv")))
    fused = fuse(son, cam, FusionConfig(noise=args.noise), _nav_series(ds), covariances=False).trajectory
    trajs = {"sonar": integrate(son, son[0].t0), "camera": integrate(cam, cam[0].t0), f"fused ({args.noise})": fused}
    yaws = {k: unwrapped_yaw(v) for k, v in {**trajs, "truth": truth}.items()}

    def at(k, t):
        ts, y = yaws[k]
        return float(np.interp(t, ts, y))

    t_lab, ice = labels(ds)
    print(f"\n{args.mission}: accumulated yaw error over each ice section, deg\n")
    print("| ice | from s | to s | true turn deg | " + " | ".join(trajs) + " |")
    print("|---|---|---|---|" + "---|" * len(trajs))
    for kind, a, b in sections(t_lab, ice):
        turn = at("truth", b) - at("truth", a)
        errs = [np.degrees((at(k, b) - at(k, a)) - turn) for k in trajs]
        print(f"| {kind} | {a:.0f} | {b:.0f} | {np.degrees(turn):.2f} | " + " | ".join(f"{e:+.3f}" for e in errs) + " |")
    print("\nper pair, valid pairs only: yaw ratio = sum estimated / sum true; step ratio likewise\n")
    print("NEES: each valid metric pair's error against the truth normalised by its own covariance, per axis\n"
          "(x, y, yaw; 1 when the covariance is right, mean over pairs; the fusion inflates on top)\n")
    print("| odometry | ice | valid | yaw ratio | true turn deg | yaw err rms mdeg | yaw err mean mdeg | step ratio "
          "| NEES x y yaw | NEES yaw | NEES p90 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, ms in (("sonar", son), ("camera", cam)):
        for kind, d in per_pair(ms, truth, t_lab, ice).items():
            ye, yt = np.array(d["ye"]), np.array(d["yt"])
            if not len(ye):
                print(f"| {name} | {kind} | 0/{len(d['pairs'])} |" + " - |" * 8)
                continue
            ratio = f"{ye.sum() / yt.sum():.4f}" if abs(yt.sum()) > 1e-6 else "-"
            rms = 1e3 * np.degrees(np.sqrt(np.mean((ye - yt) ** 2)))
            step = f"{np.sum(d['se']) / np.sum(d['st']):.4f}" if np.sum(d["st"]) > 1e-6 else "-"
            bias = 1e3 * np.degrees(np.mean(ye - yt))
            nees = [f"{np.mean(d[k]):.2f}" if d[k] else "-" for k in ("nees", "nees_yaw")]
            p90 = f"{np.percentile(d['nees'], 90):.2f}" if d["nees"] else "-"
            print(f"| {name} | {kind} | {len(ye)}/{len(d['pairs'])} | {ratio} | {np.degrees(yt.sum()):.1f} | {rms:.1f} "
                  f"| {bias:+.2f} | {step} | {nees[0]} | {nees[1]} | {p90} |")


if __name__ == "__main__":
    main()
