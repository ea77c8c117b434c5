"""Fusion on the reference scenarios, full length, beside the dissertation (section 8.4.3, Appendix A).

Uses the datasets and odometry of ``benchmarks/fusion_data.py`` (made on the fly when missing), fuses
them with each noise model, and prints the maximum accumulated errors of sonar alone, camera alone and
fused; then iSAM2 against batch, and the dropout mission against the same mission without dropouts.

    .venv/bin/python benchmarks/fusion_reference.py [--data DIR] [--only NAME ...] [--noise inliers covariance] [--isam2]
        [--loops] [--set key=value ...]   (FusionConfig overrides, YAML values: --set camera_gate=12.59)

``--loops``: also the sonar's loop closures (``icenav loops``; found once per run folder and kept in
``loops/fls.csv`` while the odometry table and the loop parameters are unchanged): columns
``fused-<noise>+loops`` and ``sonar+loops`` (the sonar's pairs and its loops alone in the graph).
"""

import argparse
import json
import os
import sys
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from fusion_data import DATA, DEFAULT, prepare  # noqa: E402

from icenav.config import FusionConfig, parse_assignments  # noqa: E402
from icenav.evaluation.loops import loop_checks, loop_summary  # noqa: E402
from icenav.evaluation.metrics import dissertation_errors  # noqa: E402
from icenav.fusion import fuse  # noqa: E402
from icenav.io.dataset import Dataset  # noqa: E402
from icenav.io.odometry import read_camera_odometry, read_sonar_odometry  # noqa: E402
from icenav.io.files import read_yaml  # noqa: E402
from icenav.pipeline import _nav_series, find_sonar_loops, integrate, loops_table  # noqa: E402
from icenav.sonar.loops import LoopParams  # noqa: E402

#: the dissertation's fused / sonar / camera figures where it gives them (% of distance or rotation)
DISSERTATION = {
    "yaw": {"yaw": (0.11, 0.06, 0.22)},
    "surge-all-up": {"y": (0.31, 0.61, 0.11)},
    "scurve-all-up": {"x": (2.61, 0.55, None), "yaw": (0.18, 0.04, 0.33)},
    "rectangle-all-up": {"x": (0.72, 2.54, 1.3)},
}
TARGET = {"x": 0.3, "y": 0.3, "yaw": 0.05}


def _pct(e, k):
    a = e.max_accumulated[k]
    return a.percent


def loops_of(ds_path: Path, run: Path) -> list:
    """The run's sonar loop closures, found again when missing, older than the odometry table or made
    with other loop parameters."""
    table, odo = loops_table(run, "fls"), run / "odometry" / "fls.csv"
    meta = table.with_name("fls.config.yaml")
    if (not table.is_file() or not meta.is_file() or table.stat().st_mtime < odo.stat().st_mtime
            or read_yaml(meta).get("loops") != LoopParams().to_dict()):
        r = find_sonar_loops(ds_path, run)
        print(f"{run.name}: {r['valid']} of {r['candidates']} revisits registered as loops", file=sys.stderr, flush=True)
    return read_sonar_odometry(table)


def evaluate(name, noises, isam2=False, figures=None, data=DATA, overrides=None, loops=False):
    ds_path, run = prepare(name, data, log=lambda s: print(s, file=sys.stderr, flush=True))
    ds = Dataset(ds_path, check_images=False)
    truth = ds.truth_poses()
    son = read_sonar_odometry(run / "odometry" / "fls.csv")
    cam_csv = next(p for p in (run / "odometry").glob("cam_*.csv"))
    cam = read_camera_odometry(cam_csv)
    out = {"sonar": dissertation_errors(integrate(son, son[0].t0), truth),
           "camera": dissertation_errors(integrate(cam, cam[0].t0), truth)}
    nav = _nav_series(ds)
    extra = {}
    trajs = {"truth": truth, "sonar": integrate(son, son[0].t0), "camera": integrate(cam, cam[0].t0)}
    loop_list = loops_of(ds_path, run) if loops else None
    if loops:
        r = fuse(son, [], FusionConfig(**(overrides or {})), nav, covariances=False, loops=loop_list)
        out["sonar+loops"] = dissertation_errors(r.trajectory, truth)
        extra["loops"] = sum(m.valid for m in loop_list)
        checked = loop_summary(loop_checks(loop_list, truth))  # the registrations against the truth
        extra["loops wrong"] = checked["wrong"]
        if "position_error_max_m" in checked:
            extra["loop error max mm"] = 1e3 * checked["position_error_max_m"]
            extra["loop error max mdeg"] = 1e3 * checked["yaw_error_max_deg"]
    for noise in noises:
        if loops:
            r = fuse(son, cam, FusionConfig(**{**(overrides or {}), "noise": noise}), nav, covariances=False, loops=loop_list)
            out[f"fused-{noise}+loops"] = dissertation_errors(r.trajectory, truth)
            if r.loop_calibration:  # the largest factor each sensor's yaw variances got from a loop
                extra[f"loop sonar yaw var x {noise}"] = max(c.sonar_scale for c in r.loop_calibration)
                extra[f"loop camera yaw var x {noise}"] = max(c.camera_scale for c in r.loop_calibration)
            trajs[f"fused {noise} + loops"] = r.trajectory
            if isam2:
                ri = fuse(son, cam, FusionConfig(**{**(overrides or {}), "noise": noise, "smoother": "isam2"}), nav,
                          covariances=False, loops=loop_list)
                extra[f"isam2-batch mm {noise}+loops"] = 1000 * float(np.abs(ri.trajectory.positions - r.trajectory.positions).max())
        r = fuse(son, cam, FusionConfig(**{**(overrides or {}), "noise": noise}), nav, covariances=False)
        trajs[f"fused {noise}"] = r.trajectory
        out[f"fused-{noise}"] = dissertation_errors(r.trajectory, truth)
        extra[f"camera gated {noise}"] = sum(v for k, v in r.dropped.items() if "gated" in k and "kept" not in k)
        kept = sum(v for k, v in r.dropped.items() if "kept" in k)
        if kept:
            extra[f"camera rotation only {noise}"] = kept
        extra[f"nodes/s {noise}"] = r.nodes / r.seconds
        if isam2:
            ri = fuse(son, cam, FusionConfig(**{**(overrides or {}), "noise": noise, "smoother": "isam2"}), nav, covariances=False)
            extra[f"isam2-batch mm {noise}"] = 1000 * float(np.abs(ri.trajectory.positions - r.trajectory.positions).max())
    if figures is not None:
        from icenav.evaluation.figures import trajectory_figure

        trajectory_figure(trajs, figures / f"{name}.png", f"{name}: sonar, camera and fused against the truth")
    return out, extra


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--noise", nargs="*", default=["inliers", "covariance"])
    ap.add_argument("--isam2", action="store_true", help="also run iSAM2 and report its distance to batch")
    ap.add_argument("--loops", action="store_true", help="also fuse with the sonar's loop closures")
    ap.add_argument("--data", type=Path, default=DATA, help="datasets and odometry of fusion_data.py")
    ap.add_argument("--json", type=Path, default=None, help="default: DATA/fusion_reference.json")
    ap.add_argument("--figures", type=Path, default=None, help="one trajectory plot per scenario (default: DATA/figures)")
    ap.add_argument("--set", action="append", default=[], help="FusionConfig override, key=value (YAML value: 1.3, plane, [1, 2])")
    args = ap.parse_args()
    overrides = parse_assignments(args.set)
    args.json = args.json or args.data / "fusion_reference.json"
    args.figures = args.figures or args.data / "figures"
    names = args.only or DEFAULT
    results = {}
    for name in names:
        results[name] = evaluate(name, args.noise, args.isam2, args.figures, args.data, overrides, args.loops)
    cols = (["sonar", "camera"] + (["sonar+loops"] if args.loops else []) + [f"fused-{n}" for n in args.noise]
            + ([f"fused-{n}+loops" for n in args.noise] if args.loops else []))
    if overrides:
        print(f"\nfusion config overrides: {json.dumps(overrides)}")
    print("\nmax accumulated error, % of distance (x, y) or of rotation (yaw); dissertation fused/sonar/camera in brackets;"
          f" targets: fused <= best single sensor, x,y <= {TARGET['x']} %, yaw <= {TARGET['yaw']} %\n")
    fcols = [c for c in cols if c.startswith("fused")]
    print("| scenario | axis | " + " | ".join(cols) + " | dissertation | best single | " + " | ".join(f"{c} <= best" for c in fcols) + " |")
    print("|---|---|" + "---|" * len(cols) + "---|---|" + "---|" * len(fcols))
    blob = {}
    for name, (errs, extra) in results.items():
        axes = ["yaw"] if name.startswith("yaw") else ["x", "y", "yaw"]
        key = "yaw" if name.startswith("yaw") else name.split("+")[0]
        for k in axes:
            vals = {c: _pct(errs[c], k) for c in cols}
            if any(v is None for v in vals.values()):  # no rotation to speak of: degrees, not %
                vals = {c: errs[c].max_accumulated[k].metres_or_deg for c in cols}
                k = f"{k} (deg)"
            best = min(v for c, v in vals.items() if c in ("sonar", "camera"))
            d = DISSERTATION.get(key, {}).get(k)
            ds = "/".join("-" if x is None else f"{x:.2f}" for x in d) if d else ""
            oks = " | ".join("yes" if vals[c] <= best + 1e-9 else "no" for c in fcols)
            print(f"| {name} | {k} | " + " | ".join(f"{vals[c]:.3f}" for c in cols) + f" | {ds} | {best:.3f} | {oks} |")
        blob[name] = {c: errs[c].as_dict() for c in errs} | {"extra": extra}
        if extra:
            print(f"| {name} | | " + "; ".join(f"{k} {v:.1f}" for k, v in extra.items()) + " |" + " |" * (len(cols) + len(fcols)))
    if "scurve-all-up" in results and "scurve-all-up+dropouts" in results:
        print("\ndropouts (camera blind 20 s, later sonar silent 20 s) against the same mission without:")
        for c in cols:
            a, b = results["scurve-all-up"][0][c], results["scurve-all-up+dropouts"][0][c]
            ratio = max(b.max_accumulated[k].metres_or_deg / max(a.max_accumulated[k].metres_or_deg, 1e-9) for k in ("x", "y"))
            print(f"  {c}: worst x/y growth x{ratio:.2f} {'(<= 1.5 ok)' if ratio <= 1.5 else '(> 1.5)'}")
    args.json.write_text(json.dumps(blob, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
