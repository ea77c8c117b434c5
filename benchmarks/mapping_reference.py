"""Mapping on the dissertation's upward all-ice mission (rectangle, 600 m, all four ice types, 12 000
frames at 10 Hz), against the simulator's labels, beside Tables 14-20: with the truth trajectory and
with the fused one (sonar + camera, factor graph).  Uses the fusion benchmarks' cached datasets and
odometry (``fusion_data.py`` makes them).

    .venv/bin/python benchmarks/mapping_reference.py [--mission rectangle-all-up] [--every N] [--calibrate] [--rescore [DATASET FRAMES_CSV]]

``--calibrate [DATASET]`` prints the texture statistics of the surge-all-up mission (or of the dataset
given) that the ice-class thresholds (``smooth_cover_max``, ``rough_cover_min``, ``frazil_features``)
were chosen on, so they are not fitted to the mission they are scored on.
"""

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from fusion_data import DATA, prepare  # noqa: E402

OUT = DATA / "mapping"


def map_one(args):
    import cv2

    from icenav.map_run import run_mapping

    cv2.setNumThreads(1)
    ds, run, trajectory, every = args
    t = time.perf_counter()
    res = run_mapping(ds, run, trajectory, every=every)
    return trajectory, res["scores_full"], time.perf_counter() - t, res["frames"]


def fused_run(name: str) -> Path:
    """The fusion reference's odometry run, fused (covariance noise), in a mapping run folder."""
    import shutil

    from icenav.config import FusionConfig
    from icenav.pipeline import run_fusion

    ds, run = prepare(name)
    dst = OUT / f"{name}-fused"
    if not (dst / "trajectories" / "fused.tum").exists():
        shutil.rmtree(dst, ignore_errors=True)
        shutil.copytree(run, dst)
        run_fusion(dst, ds, FusionConfig(noise="covariance"))
    return dst


def calibrate(every: int, ds_path: Path | None = None) -> None:
    """Texture statistics per ice type and the Table 15 threshold sweep on the calibration mission
    (surge-all-up, or the dataset given), from its truth mapping run (made here when missing)."""
    from icenav.io.dataset import Dataset

    if ds_path is None:
        ds_path, _ = prepare("surge-all-up")
    ds = Dataset(ds_path, check_images=False)
    run = OUT / f"{Path(ds_path).name}-truth-calibration"
    frames = run / "mapping" / "frames.csv"
    if not frames.exists():
        _, _, dt, n = map_one((ds_path, run, "truth", every))
        print(f"mapped {n} frames of {ds_path} in {dt:.0f} s")
    cam = next(s.id for s in ds.sensors.values() if s.type == "camera")
    lab = {int(r[1]): r[3] for r in ds.truth_labels()[1] if r[0] == cam}
    threshold_sweep(lab, frames)


def threshold_sweep(lab: dict, frames: Path) -> None:
    """Texture per ice type, and Table 15 consistency for a grid of ``smooth_cover_max`` x
    ``rough_cover_min``, from the per-frame texture, relief and feature count of a truth mapping run."""
    import csv

    from icenav.config import MappingConfig
    from icenav.mapping.texture import ice_class

    rows = [r for r in csv.DictReader(frames.open()) if r["valid"] == "1"]
    vals: dict[str, list] = {}
    for r in rows:
        vals.setdefault(lab[int(r["index"])], []).append((float(r["texture_pct"]), int(r["features"])))
    print(f"\ntexture on {frames} ({len(rows)} frames)\n")
    print("| ice | frames | point cover % p1 / p5 / p50 / p95 / p99 | features p1 / p50 / p99 |")
    print("|---|---|---|---|")
    for k, v in sorted(vals.items()):
        v = np.array(v, float)
        c, n = np.percentile(v[:, 0], [1, 5, 50, 95, 99]), np.percentile(v[:, 1], [1, 50, 99])
        print(f"| {k} | {len(v)} | {' / '.join(f'{x:.2f}' for x in c)} | {n[0]:.0f} / {n[1]:.0f} / {n[2]:.0f} |")
    print("\nTable 15 consistency by smooth_cover_max x rough_cover_min\n")
    print("| smooth_cover_max | rough_cover_min | all % | first-year | multi-year | platelet | frazil |\n|---|---|---|---|---|---|---|")
    for thr in (10, 15, 20, 25):
        for rough in (50, 55, 60, 65):
            cfg = MappingConfig(smooth_cover_max=thr, rough_cover_min=rough)
            ok: dict[str, list] = {}
            for r in rows:
                rs = float(r["relief_sigma"]) if r["relief_sigma"] else float("nan")
                c = ice_class(float(r["texture_pct"]), int(r["features"]), rs, cfg)
                ok.setdefault(lab[int(r["index"])], []).append(c == lab[int(r["index"])])
            every = [v for vs in ok.values() for v in vs]
            per = " | ".join(f"{100 * np.mean(ok[k]):.1f}" for k in ("first-year", "multi-year", "platelet", "frazil"))
            print(f"| {thr} | {rough} | {100 * np.mean(every):.2f} | {per} |")


def rescore_table15(ds_path: Path, frames: Path) -> None:
    """Table 15 re-scored from a finished truth mapping run's ``frames.csv`` (texture, features, relief
    per frame) with the classes and scorer of the code as it is now: each frame's ice class, the
    boundary settling ``MappingStream`` applies, and the view's ice-type mix from the simulated layout."""
    import csv

    from icenav.config import MappingConfig
    from icenav.evaluation.mapping import MappingScorer
    from icenav.evaluation.mapping_truth import TruthProjector, simulated_ice_weights
    from icenav.io.dataset import Dataset
    from icenav.mapping.texture import ice_class, settled_class

    ds = Dataset(ds_path, check_images=False)
    cam = next(s for s in ds.sensors.values() if s.type == "camera")
    lab = {int(r[1]): r[3] for r in ds.truth_labels()[1] if r[0] == cam.id}
    rows = [r for r in csv.DictReader(frames.open()) if r["valid"] == "1"]
    cfg = MappingConfig()
    t = [float(r["t"]) for r in rows]
    raw = [ice_class(float(r["texture_pct"]), int(r["features"]), float(r["relief_sigma"]) if r["relief_sigma"] else float("nan"), cfg)
           for r in rows]
    pr = TruthProjector([], cam.calibration, float(ds.truth_world()["ice_draft"]), ice_weights=simulated_ice_weights(ds_path / "truth"))
    truth = ds.truth_poses()
    sc = MappingScorer([], ())
    for k, r in enumerate(rows):
        T = truth.at(t[k])
        mix = pr.ice_mix(T @ cam.T_body_sensor) if T is not None else None
        sc.add(lab[int(r["index"])], float(r["texture_pct"]), settled_class(t, raw, k, cfg.boundary_run), {}, {}, mix=mix)
    s = sc.summary()
    print(f"\nTable 15 re-scored from {frames} ({len(rows)} frames)\n")
    print("| ice | consistent % (a type with >= 1/3 of the view) | strict % (the larger share) |\n|---|---|---|")
    for g, v in s["texture_consistent_pct"].items():
        print(f"| {g} | {v:.2f} | {s['texture_consistent_strict_pct'][g]:.2f} |")


def fused_map_errors(mission: str, run: Path, gate_m: float = 5.0) -> dict:
    """The fused run's mapped anomalies against the truth, from its files: nearest within ``gate_m``,
    after aligning the fused trajectory to the truth at its first pose; and the fused trajectory's own
    position error at each matched anomaly's best view (the map can be no better than the navigation)."""
    from types import SimpleNamespace

    from icenav.evaluation.mapping_truth import truth_anomalies
    from icenav.io.dataset import Dataset
    from icenav.io.tum import read_tum
    from icenav.map_products import _align, _apply, match_errors

    ds_path, _ = prepare(mission)
    ds = Dataset(ds_path, check_images=False)
    truth = ds.truth_poses()
    traj = read_tum(run / "trajectories" / "fused.tum")
    A = _align(traj, truth)
    fc = json.loads((run / "mapping" / "anomalies.geojson").read_text())
    feats = fc["features"]
    pos = np.array([_apply(A, [f["properties"]["north"], f["properties"]["east"]])[0] for f in feats]).reshape(-1, 2)
    rad = np.array([f["properties"]["radius_m"] for f in feats])
    anoms = {a.id: a for a in truth_anomalies(ds.truth_anomalies())}
    sc = json.loads((OUT / f"{mission}-truth" / "mapping" / "scores.json").read_text())
    visible = set(anoms) - set()  # every truth anomaly the truth run saw
    visible = {i for i in anoms if i not in sc["detectors"]["fused"]["missed"]} if sc else visible
    out = match_errors(pos, rad, [f["id"] for f in feats], SimpleNamespace(visible=visible, anoms=anoms), gate_m)
    best = {f["id"]: f["properties"]["best_frame"] for f in feats}
    stamps = ds.sensors["cam_up"].stamps
    nav = []
    for r in out["per_anomaly"]:
        if r["mapped"] is None:
            continue
        t = float(stamps[best[r["mapped"]]])
        Te, Tt = traj.at(t), truth.at(t)
        if Te is not None and Tt is not None:
            nav.append(float(np.linalg.norm((A @ Te)[:2, 3] - Tt[:2, 3])))
    out["fused_position_error_at_best_view_m"] = {"median": float(np.median(nav)), "max": float(np.max(nav))} if nav else None
    return out


def table(results: dict) -> str:
    from icenav.map_products import DISSERTATION

    L = []
    truth = results.get("truth")
    if truth:
        L.append("\n| Table 14: texture % (median) | icenav | dissertation |\n|---|---|---|")
        for g, v in truth["texture"].items():
            L.append(f"| {g} | {v['median']:.2f} (mean {v['mean']:.2f}, {v['frames']} frames) | {DISSERTATION['texture_pct'].get(g, '-')} |")
        L.append("\n| Table 15: ice class consistent with the ice type (an ice type making >= 1/3 of the view), % "
                 "| icenav | strict (the larger share) | dissertation |\n|---|---|---|---|")
        strict = truth.get("texture_consistent_strict_pct") or {}
        for g, v in truth["texture_consistent_pct"].items():
            L.append(f"| {g} | {v:.2f} | {strict.get(g, float('nan')):.2f} | {DISSERTATION['texture_consistent_pct'].get(g, '-')} |")
        st = truth.get("texture_consistent_steady_pct") or {}
        if st:
            L.append(f"\naway from ice-type transitions ({st['frames_excluded']} frames within 2.5 m of one left out): " +
                     ", ".join(f"{k} {v:.1f} %" for k, v in st.items() if k != "frames_excluded" and v is not None))
        L.append("\n| detector | found | coloured found | false frames % | frame accuracy % FY / MY / platelet / frazil | dissertation |\n|---|---|---|---|---|---|")
        for d, v in truth["detectors"].items():
            acc = " / ".join(f"{v['frame_accuracy_pct'].get(k, float('nan')):.1f}" for k in ("first-year", "multi-year", "platelet", "frazil"))
            ref = DISSERTATION.get(d, {})
            ra = DISSERTATION["frame_accuracy_pct"].get(d)
            ref_s = f"found {ref.get('found_pct', '-')} %, false {ref.get('false_frames_pct', '-')} %" + (
                f", accuracy {' / '.join(str(ra[k]) for k in ('first-year', 'multi-year', 'platelet', 'frazil'))}" if ra else "")
            L.append(f"| {d} | {v['found']}/{truth['anomalies_visible']} ({v['found_pct']:.1f} %) | {v['coloured_found']}/{v['coloured']} | "
                     f"{v['false_frames_pct']:.2f} | {acc} | {ref_s} |")
        L.append("\nfound by kind (fused): " + ", ".join(f"{k} {n}" for k, n in truth["detectors"]["fused"]["found_by_kind"].items()))
    L.append("\n| trajectory | truth anomalies matched | centroid error median / p90 / max (m) | within 0.5 m |\n|---|---|---|---|")
    for name, sc in results.items():
        m = sc["mapped"]
        if m["median_error_m"] is None:
            continue
        nav = m.get("fused_position_error_at_best_view_m")
        L.append(f"| {name} (gate {m.get('gate_m', 0.5)} m) | {m['matched']}/{m['truth_visible']} | {m['median_error_m']:.3f} / {m['p90_error_m']:.3f} / "
                 f"{m['max_error_m']:.3f} | {m['within_0_5_m_pct']:.1f} % |"
                 + (f" navigation error at those views: median {nav['median']:.3f} m, max {nav['max']:.3f} m" if nav else ""))
    return "\n".join(L)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mission", nargs="+", default=["rectangle-all-up", "surge-all-up"])
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--calibrate", nargs="?", const="surge-all-up", default=None, metavar="DATASET",
                    help="threshold sweep on the calibration mission (surge-all-up) or on the dataset folder given")
    ap.add_argument("--fused", nargs="*", default=["rectangle-all-up"], help="missions also mapped on the fused trajectory")
    ap.add_argument("--rescore", nargs="*", metavar="DATASET FRAMES_CSV", default=None,
                    help="Table 15 only, from the missions' finished truth mapping runs (or from the dataset and frames.csv given)")
    a = ap.parse_args()
    if a.rescore is not None:
        if a.rescore:
            rescore_table15(Path(a.rescore[0]), Path(a.rescore[1]))
        for m in [] if a.rescore else a.mission:
            rescore_table15(prepare(m)[0], OUT / f"{m}-truth" / "mapping" / "frames.csv")
        return
    if a.calibrate:
        calibrate(a.every, None if a.calibrate == "surge-all-up" else Path(a.calibrate))
        return
    OUT.mkdir(parents=True, exist_ok=True)
    jobs = []
    for m in a.mission:
        ds, _ = prepare(m)
        jobs.append((m, (ds, OUT / f"{m}-truth", "truth", a.every)))
        if m in (a.fused or []):
            jobs.append((m, (ds, fused_run(m), "fused", a.every)))
    results: dict = {}
    timing = {}
    with ProcessPoolExecutor(max_workers=2) as ex:
        for (m, _), (traj, sc, dt, n) in zip(jobs, ex.map(map_one, [j for _, j in jobs])):
            results.setdefault(m, {})[traj] = sc
            timing[(m, traj)] = (dt, n)
    for m, res in results.items():
        if "fused" in res:
            res["fused"]["mapped"] = fused_map_errors(m, OUT / f"{m}-fused")
        (OUT / f"{m}.json").write_text(json.dumps(res, indent=1))
        print(f"\n## mapping reference: {m}, every {a.every} frame(s)")
        for (mm, k), (dt, n) in timing.items():
            if mm == m:
                print(f"  {k}: {n} frames in {dt:.0f} s ({n / dt:.1f} frames/s, one core each)")
        print(table(res))


if __name__ == "__main__":
    main()
