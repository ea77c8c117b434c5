"""Camera odometry alone on the reference scenarios, full length, beside the dissertation's Table 11
(maximum accumulated error, all simulated data) and issue #4's targets.

Each scenario is simulated with its cameras only (no sonar), the camera odometry runs with what
``icenav run`` uses by default (a finished step is never redone), and the camera trajectory is the one
``icenav odometry camera`` writes (rejected pairs bridged, never integrated as measured).  Figures:

- ``yaw``: maximum accumulated yaw error, % of the total rotation (yaw-only and s-curve);
- ``x``, ``y`` (metric): % of distance, the camera's own scale (plane homography with the altitude);
- ``x``, ``y`` (true step): the dissertation's convention for a camera without scale: each valid pair's
  rotation and translation direction, with the true step's length
  (``icenav.evaluation.metrics.with_true_step_length``);
- ``valid``: share of frame pairs with a valid estimate (issue: >= 90 % on first-year ice).

    .venv/bin/python benchmarks/camera_reference.py [--data DIR] [--only NAME ...] [--drop-frames]
        [--json FILE] [--set key=value ...]   (CameraOdometryParams overrides: --set ice_min_elevation_deg=18;
                                               their odometry goes to runs-<overrides>/)

Names are the simulator's (``icenav simulate --list``), ``@N`` for another seed.  ``--drop-frames``
deletes each dataset's camera images once its odometry is written (a 600 m surge is ~7 GB of frames);
truth, nav and the odometry stay, which is all the table needs.
"""

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from fusion_data import config_of, exclusive  # noqa: E402

from icenav.config import RunConfig, parse_assignments  # noqa: E402
from icenav.evaluation.metrics import dissertation_errors, with_true_step_length  # noqa: E402
from icenav.io.dataset import Dataset  # noqa: E402
from icenav.io.odometry import read_camera_odometry  # noqa: E402
from icenav.pipeline import camera_estimator, integrate, odometry_out_of_date, run_camera_odometry  # noqa: E402
from icenav.sim.mission import simulate_unless_current  # noqa: E402

DATA = Path("/tmp/icenav-camera-reference")
ICE = ("firstyear", "multiyear", "platelet", "frazil")
DEFAULT = ([f"yaw-{ice}-{cam}" for cam in ("up", "fwd") for ice in ICE]
           + ["scurve-all-up", "scurve-all-fwd", "rectangle-all-up", "surge-all-up", "surge-all-fwd"]
           + [f"surge-{ice}-{cam}" for cam in ("fwd", "up") for ice in ICE])

#: Table 11 (dissertation, section 5.5): camera-alone maximum accumulated error, % of distance (x, y,
#: the true step length) or of rotation (yaw); its brash / platelet row is our platelet.
TABLE11 = {
    "rectangle-all-up": {"x": 1.30, "y": 2.08},
    "yaw-platelet-up": {"yaw": 0.22}, "yaw-firstyear-up": {"yaw": 0.39},
    "yaw-frazil-up": {"yaw": 0.10}, "yaw-multiyear-up": {"yaw": 0.06},
    "surge-all-fwd": {"x": 1.21, "y": 0.96},
    "yaw-platelet-fwd": {"yaw": 0.24}, "yaw-firstyear-fwd": {"yaw": 0.26},
    "yaw-frazil-fwd": {"yaw": 0.30}, "yaw-multiyear-fwd": {"yaw": 0.25},
    "surge-platelet-fwd": {"x": 0.04, "y": 0.11}, "surge-firstyear-fwd": {"x": 0.07, "y": 0.19},
    "surge-frazil-fwd": {"x": 0.01, "y": 0.08},
    "scurve-all-fwd": {"yaw": 0.29},
}


def target(name: str) -> dict:
    """Issue #4's targets for a scenario (% of rotation or distance)."""
    kind, ice, cam = name.split("@")[0].split("-")
    if kind == "yaw":
        return {"yaw": 0.2 if cam == "up" else 0.25}
    if kind == "scurve":
        return {"yaw": 0.3}
    if kind in ("surge", "rectangle"):
        out = {"x_metric": 1.5, "y_metric": 1.5}
        if kind == "surge":
            out.update(x_true=1.0, y_true=1.0)
        return out
    return {}


def _drop_frames(ds: Dataset) -> int:
    n = 0
    for s in ds.sensors.values():
        if s.type == "camera":
            for p in Path(s.path).glob("*.png"):
                p.unlink()
                n += 1
    return n


def runs_folder(data: Path, overrides: dict) -> Path:
    return data / "-".join(["runs", *(f"{k}_{v}" for k, v in sorted(overrides.items()))])


def prepare(name: str, data: Path, drop_frames: bool = False, log=print, overrides: dict | None = None
            ) -> tuple[Path, Path, list[str]]:
    """(dataset folder, run folder, camera ids) of one scenario, cameras only."""
    tag = name
    ds_path, run = data / tag, runs_folder(data, overrides or {}) / tag
    with exclusive(data / "locks" / f"{tag}.lock"):  # one simulation per dataset; runs of other overrides wait
        cfg = config_of(name)
        cfg.sonar.enabled = False
        t = time.perf_counter()
        why = simulate_unless_current(cfg, ds_path)
        if why:  # missing, or made by other simulator code, libraries or settings: every run of it goes too
            for runs in data.glob("runs*"):
                shutil.rmtree(runs / tag, ignore_errors=True)
            log(f"{tag}: simulated ({why}) in {time.perf_counter() - t:.0f} s")
    ds = Dataset(ds_path, check_images=False)
    cams = sorted(s.id for s in ds.sensors.values() if s.type == "camera")
    with exclusive(data / "locks" / f"{run.parent.name}-{tag}.lock"):  # one odometry writer per run folder
        for cam in cams:
            c = RunConfig().camera  # what icenav run does by default
            params = {**c.params(), **(overrides or {})}
            stale = odometry_out_of_date(run, cam, camera_estimator(ds.sensors[cam], c.method, params))
            if stale:  # missing, or made by other parameters than these (an older default)
                t = time.perf_counter()
                r = run_camera_odometry(ds, run, cam, c.method, params=params)
                log(f"{tag}: {cam} odometry ({stale}) {r['valid']}/{r['pairs']} valid in {time.perf_counter() - t:.0f} s")
    if drop_frames:
        n = _drop_frames(ds)
        if n:
            log(f"{tag}: {n} camera frames deleted")
    return ds_path, run, cams


def evaluate(name: str, data: Path, drop_frames: bool = False, overrides: dict | None = None) -> dict:
    ds_path, run, cams = prepare(name, data, drop_frames, lambda s: print(s, file=sys.stderr, flush=True), overrides)
    truth = Dataset(ds_path, check_images=False).truth_poses()
    out = {}
    for cam in cams:
        motions = read_camera_odometry(run / "odometry" / f"{cam}.csv")
        own = dissertation_errors(integrate(motions, motions[0].t0), truth)
        true_step = dissertation_errors(integrate(with_true_step_length(motions, truth), motions[0].t0), truth)
        n_valid = sum(m.valid for m in motions)
        metric_share = sum(m.valid and m.scale_known for m in motions) / max(n_valid, 1)
        out[cam] = {
            "yaw": own.max_accumulated["yaw"].percent,
            "yaw_deg": own.max_accumulated["yaw"].metres_or_deg,
            "x_metric": own.max_accumulated["x"].percent, "y_metric": own.max_accumulated["y"].percent,
            "x_true": true_step.max_accumulated["x"].percent, "y_true": true_step.max_accumulated["y"].percent,
            "valid": n_valid / max(len(motions), 1), "metric_share": metric_share,
            "pairs": len(motions), "distance_m": own.distance, "rotation_deg": own.rotation_deg,
        }
    return out


def _fmt(v, digits=3):
    return "-" if v is None else f"{v:.{digits}f}"


def table(results: dict) -> str:
    head = ("| scenario | camera | valid % | yaw % (Table 11) | x / y % true step (Table 11) | "
            "x / y % metric | target | met |")
    lines = [head, "|" + "---|" * 8]
    for name, per_cam in results.items():
        diss = TABLE11.get(name.split("@")[0], {})
        tg = target(name)
        kind = name.split("-")[0]
        for cam, r in per_cam.items():
            checks = [r[k] is not None and r[k] <= v for k, v in tg.items()]
            yaw = f"{_fmt(r['yaw'])} ({_fmt(diss.get('yaw'), 2)})" if kind in ("yaw", "scurve") else "-"
            xy_true = (f"{_fmt(r['x_true'])} / {_fmt(r['y_true'])} ({_fmt(diss.get('x'), 2)} / {_fmt(diss.get('y'), 2)})"
                       if kind in ("surge", "rectangle") else "-")
            xy_metric = (f"{_fmt(r['x_metric'])} / {_fmt(r['y_metric'])}" if kind in ("surge", "rectangle", "scurve")
                         else "-")
            tgt = ", ".join(f"{k} <= {v:g}" for k, v in tg.items())
            lines.append(f"| {name} | {cam} | {100 * r['valid']:.1f} | {yaw} | {xy_true} | {xy_metric} | {tgt} | "
                         f"{'yes' if all(checks) else 'no'} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--drop-frames", action="store_true", help="delete camera frames once their odometry is written")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="camera odometry parameter overrides")
    args = ap.parse_args()
    overrides = parse_assignments(args.set, "--set")
    cv2.setNumThreads(1)
    results = {}
    for name in args.only or DEFAULT:
        results[name] = evaluate(name, args.data, args.drop_frames, overrides)
        if args.json:
            args.json.write_text(json.dumps(results, indent=1))
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
