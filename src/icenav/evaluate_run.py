"""``icenav evaluate``: a run folder against a dataset's truth -> ``metrics.json`` and ``metrics.md``.

Per trajectory in ``trajectories/`` (each sensor's dead reckoning and the fused one): APE and RPE
through evo (``evaluation.trajectory_metrics``), drift as % of distance, and the dissertation's maximum
accumulated and average frame-to-frame errors (Tables 22-23); per odometry table the valid share and
why pairs were rejected; and the mapping scores when the run mapped.  No algorithm lives here.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

from .core.errors import DatasetError, EvaluationError, FileFormatError
from .io.dataset import Dataset
from .io.files import atomic_write_text, read_yaml
from .io.tables import number_or_dash as _n
from .io.tum import read_tum


def _dataset_of(run: Path) -> str | None:
    for meta in (run / "run.yaml", *sorted((run / "odometry").glob("*.config.yaml")), run / "fusion" / "config.yaml"):
        if meta.is_file():
            d = (read_yaml(meta) or {}).get("dataset")
            if d:
                return d
    return None


#: pairs per window of the covariance-consistency figures (``evaluation.consistency``): a camera
#: keyframe's span at most (``CameraOdometryParams.keyframe_max``)
CONSISTENCY_WINDOW = 10


def _odometry_summary(run: Path, truth=None) -> dict:
    """Per odometry table: the valid share and why pairs were rejected, and, given the ``truth``
    trajectory, how the pairs' errors compare with their claimed covariances."""
    from .evaluation.consistency import covariance_consistency
    from .pipeline import _odometry_tables
    from .io.odometry import read_camera_odometry, read_sonar_odometry
    from .streaming import reason_kind

    out = {}
    if not (run / "odometry").is_dir():
        return out
    for kind, paths in _odometry_tables(run).items():
        for p in paths:
            ms = (read_sonar_odometry if kind == "fls" else read_camera_odometry)(p)
            why = Counter(reason_kind(m.reason) for m in ms if not m.valid)
            out[p.stem] = {"kind": "sonar" if kind == "fls" else "camera", "pairs": len(ms),
                           "valid": sum(m.valid for m in ms),
                           "valid_pct": round(100.0 * sum(m.valid for m in ms) / max(len(ms), 1), 2),
                           "median_inliers": float(sorted(m.inliers for m in ms)[len(ms) // 2]) if ms else None,
                           "rejected": dict(why.most_common())}
            if truth is not None:
                out[p.stem]["consistency"] = {k: a.as_dict() for k, a in
                                              covariance_consistency(ms, truth, CONSISTENCY_WINDOW).items()}
    return out


def loops_evaluation(run: Path, truth) -> dict:
    """Per loop-closure table of the run (``loops/<sonar>.csv``): ``evaluation.loops`` checks of every
    candidate against the ``truth`` trajectory, and their summary (empty without loops)."""
    from .evaluation.loops import loop_checks, loop_summary
    from .io.odometry import read_sonar_odometry

    out = {}
    for p in sorted((run / "loops").glob("*.csv")) if (run / "loops").is_dir() else []:
        checks = loop_checks(read_sonar_odometry(p), truth)
        out[p.stem] = {"file": str(p.relative_to(run)), **loop_summary(checks), "loops": [c.as_dict() for c in checks]}
    return out


def _fused_node_consistency(run: Path, truth) -> dict | None:
    """``evaluation.consistency.node_consistency`` of ``fusion/nodes.csv`` (None without one)."""
    import numpy as np

    from .evaluation.consistency import node_consistency
    from .io.tables import read_csv

    path = run / "fusion" / "nodes.csv"
    if not path.is_file():
        return None
    header, rows = read_csv(path)
    cols = ["t", "x", "y", "yaw", "sd_x", "sd_y", "sd_yaw"]
    if not rows or not all(c in header for c in cols):
        return None
    idx = [header.index(c) for c in cols]
    try:
        a = np.array([[float(r[i]) if r[i] != "" else np.nan for i in idx] for r in rows])
    except (ValueError, IndexError):
        raise FileFormatError(path, f"expected numbers in columns {', '.join(cols)}") from None
    return {k: v.as_dict() for k, v in node_consistency(a[:, 0], a[:, 1:4], a[:, 4:7], truth).items()}


def reference_scenario(name: str) -> str | None:
    """The dissertation Table 22 scenario a dataset name belongs to (``scurve-all-both`` -> ``scurve-all-up``)."""
    from .evaluation.metrics import TABLE22

    parts = name.split("-")
    key = "-".join(parts[:2]) + "-up" if len(parts) >= 2 else name
    return key if key in TABLE22 else None


def evaluate_run(run: str | Path, truth: str | Path | None = None, series: dict | None = None) -> dict:
    """``series``: filled with each metric trajectory's error over distance (for the report's figure)."""
    from .evaluation.metrics import TABLE22, dissertation_errors
    from .evaluation.trajectory_metrics import evo_trajectory_metrics

    run = Path(run)
    if not (run / "trajectories").is_dir():
        raise DatasetError(run, "not a run folder: no trajectories/ (icenav run DATASET --out RUN first)")
    truth = truth or _dataset_of(run)
    if truth is None:
        raise DatasetError(run, "which dataset holds the truth? give --truth DATASET")
    ds = Dataset(truth, check_images=False)
    if not ds.has_truth:
        raise DatasetError(ds.path / "truth" / "poses.tum", "no truth trajectory in this dataset")
    truth_tum = ds.path / "truth" / "poses.tum"
    truth_traj = ds.truth_poses()
    tums = sorted((run / "trajectories").glob("*.tum"), key=lambda p: (p.stem != "fused", p.stem))
    if not tums:
        raise DatasetError(run / "trajectories", "no .tum trajectories to evaluate")
    scen = reference_scenario(ds.name)
    sonar_ids = {s.id for s in ds.sensors.values() if s.type == "fls"}
    trajectories, metric = {}, {}
    for p in tums:
        scale_known = not p.name.endswith(".unscaled.tum")
        name = p.name[: -len(".unscaled.tum")] if not scale_known else p.stem
        try:
            tm = evo_trajectory_metrics(truth_tum, p, name, scale_known)
            m = tm.as_dict()
            if scale_known:
                metric[name] = read_tum(p)
                m["dissertation"] = dissertation_errors(metric[name], truth_traj).as_dict()
            if series is not None and scale_known:
                series[name] = tm.series
        except EvaluationError as e:  # one trajectory that cannot be compared does not stop the others
            trajectories[name] = {"file": str(p.relative_to(run)), "error": str(e)}
            continue
        m["file"] = str(p.relative_to(run))
        m["sensor"] = "fused" if name == "fused" else ("sonar" if name in sonar_ids else "camera")
        if scale_known and scen and m["sensor"] == "sonar":
            m["dissertation"]["table22_pct"] = TABLE22[scen]
        trajectories[name] = m
    metrics = {"run": str(run), "truth": str(ds.path), "dataset": ds.name, "reference_scenario": scen,
               "trajectories": trajectories, "odometry": _odometry_summary(run, truth_traj)}
    by_ice = errors_by_ice_of(ds, metric, truth_traj)
    if by_ice:
        metrics["by_ice"] = by_ice
    loops = loops_evaluation(run, truth_traj)
    if loops:
        metrics["loops"] = loops
    fused = _fused_node_consistency(run, truth_traj)
    if fused:
        metrics["fused_consistency"] = fused
    scores = run / "mapping" / "scores.json"
    if scores.is_file():
        metrics["mapping"] = json.loads(scores.read_text())
    atomic_write_text(run / "metrics.json", json.dumps(metrics, indent=1))
    atomic_write_text(run / "metrics.md", metrics_markdown(metrics, run))
    return metrics


def errors_by_ice_of(ds: Dataset, trajectories: dict, truth) -> dict | None:
    """metrics.json's ``by_ice``: what each metric trajectory gained over each ice type
    (``evaluation.by_ice``), by the labels of the camera a run takes (the up-looking one: the ice above
    the vehicle); None without labelled frames."""
    from .evaluation.by_ice import errors_by_ice, labels_table
    from .pipeline import pick_camera, up_looking

    lab = ds.truth_labels()
    if lab is None or not lab[1] or not trajectories:
        return None
    try:
        cam = pick_camera(ds).id
    except DatasetError:
        cam = None
    try:
        t, ice, cam = labels_table(*lab, camera=cam)
    except EvaluationError:
        return None
    sensor = ds.sensors.get(cam)
    seen = "the ice above the vehicle" if sensor is not None and up_looking(sensor) else "the ice in that camera's view"
    out = {"labels_of": cam, "labels_see": seen, "trajectories": {}}
    for name, traj in trajectories.items():
        try:
            shares = errors_by_ice(traj, truth, t, ice)
        except EvaluationError as e:
            out["trajectories"][name] = {"error": str(e)}
            continue
        out["trajectories"][name] = {k: v.as_dict() for k, v in shares.items()}
    return out


def by_ice_line(name: str, shares: dict) -> str:
    """One terminal line: the heading error a trajectory gained under each ice type."""
    parts = ", ".join(f"{k} {v['yaw_deg']:+.2f}" for k, v in shares.items())
    return f"{name:<12} heading error gained by ice type (deg): {parts}"


def by_ice_markdown(b: dict | None) -> list[str]:
    """metrics.md's section on where each trajectory gained its heading and distance errors."""
    if not b:
        return []
    tr = {k: v for k, v in b["trajectories"].items() if "error" not in v}
    if not tr:
        return []
    kinds = list(dict.fromkeys(k for v in tr.values() for k in v))
    first = next(iter(tr.values()))
    L = ["", "## Where the errors came from, by ice type", "",
         f"Heading error (deg) and path-length error (% of the true length) each trajectory gained while under each "
         f"ice type (the labels of `{b['labels_of']}`: {b.get('labels_see', 'the ice above the vehicle')}); a trajectory's "
         "heading errors add up "
         "to its final heading error. Time, distance and turn are the truth's over the first trajectory's intervals.", "",
         "| | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds),
         "| time s / m / deg turned | " + " | ".join(
             f"{first[k]['seconds']:.0f} / {first[k]['distance_m']:.1f} / {first[k]['turn_deg']:.1f}" if k in first else "-"
             for k in kinds) + " |"]
    for name, v in tr.items():
        cells = [f"{v[k]['yaw_deg']:+.3f} deg / {_n(v[k]['distance_error_pct'], 2)} %" if k in v else "-" for k in kinds]
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    return L


def frames_paired_text(summary: dict) -> str | None:
    """How many of the sonar stream's frames its odometry paired, from a sonar summary holding
    ``frames`` (max_rate, taken, of; ``icenav run`` and ``icenav odometry sonar``); None when every
    frame was paired or the summary does not say."""
    f = summary.get("frames") or {}
    if not f or f["taken"] >= f["of"]:
        return None
    return f"{f['taken']} of {f['of']} frames, at most {f['max_rate']:g} Hz{' (auto)' if f.get('auto') else ''}"


def adaptation_text(summary: dict) -> str | None:
    """One line of the camera biases fitted against the sonar and the inflation of each sensor's
    covariance, from a summary holding ``FusionResult.adaptation_summary()`` (None when it does not)."""
    if "camera_step_scale" not in summary:
        return None
    text = (f"heading drift {summary['camera_heading_drift_mdeg_per_m']:+.1f} mdeg/m, step scale "
            f"{summary['camera_step_scale']:.4f}, sideways {summary.get('camera_sideways_mm_per_m', 0.0):+.1f} mm/m")
    if "camera_covariance_inflation" in summary:  # runs written before 2026-12-24 lack these
        peak = lambda k: f" (at most x{summary[k + '_max']:.2f})" if k + "_max" in summary else ""  # noqa: E731
        text += (f"; camera covariance x{summary['camera_covariance_inflation']:.2f}{peak('camera_covariance_inflation')}, "
                 f"sonar yaw on turns on the spot x{summary['sonar_spin_yaw_inflation']:.2f}{peak('sonar_spin_yaw_inflation')}")
    return text


def sensor_judgement(c: dict, sensor: str, digits: int = 2) -> str:
    """What one loop (``fusion.loops.LoopCalibration.as_dict()``) said of one sensor's chain ("sonar" |
    "camera"): how far off, against what claimed sd, and the factor it gave its yaw variances; "-" when
    that chain was not judged."""
    if c.get(f"{sensor}_off_deg") is None:
        return "-"
    return (f"{c[f'{sensor}_off_deg']:+.{digits}f} deg off (claimed sd {c[f'{sensor}_sd_deg']:.{digits}f}), "
            f"yaw variance x{c[f'{sensor}_yaw_variance_scale']:.1f}")


def loop_calibration_text(calibration: list[dict] | None) -> str | None:
    """One line of what the loops said of each sensor's heading claims (``fusion.loops.LoopCalibration``
    dicts; None without any)."""
    if not calibration:
        return None
    parts = []
    for c in calibration:
        one = [f"{k} {sensor_judgement(c, k)}" for k in ("sonar", "camera") if c.get(f"{k}_off_deg") is not None]
        parts.append(f"{c['t0']:.0f}-{c['t1']:.0f} s: " + (", ".join(one) or "no chain to judge") + (f" ({c['note']})" if c.get("note") else ""))
    return "; ".join(parts)


def trajectory_line(name: str, t: dict) -> str:
    """One line of a trajectory's evaluation, for the terminal."""
    if "error" in t:
        return f"{name:12s} not evaluated: {t['error']}"
    return (f"{name:12s} APE rmse {t['ape']['rmse']:.3f} m ({t['alignment']}), RPE/frame {t['rpe_frame']['rmse']:.4f} m, "
            f"final drift {_n(t['final_drift_pct'], 2)} % of {t['distance_m']:.1f} m")


def consistency_markdown(odometry: dict, fused: dict | None = None) -> list[str]:
    """The covariance-consistency table of the odometry summaries that have one and of the fused
    nodes' marginal sigmas (``fused``), as markdown lines (none when there is nothing; the report shows
    it with the rest of metrics.md)."""
    rows = [(name, a) for name, o in odometry.items() for a in o.get("consistency", {}).values()]
    rows += [("fused nodes", a) for a in (fused or {}).values()]
    if not rows:
        return []
    w = CONSISTENCY_WINDOW
    L = ["", "### Do the claimed covariances hold?", "",
         "Each valid pair's error against the true motion over the standard deviation it claimed (z), per measured "
         f"axis; also over windows of {w} consecutive pairs (errors and variances summed: a camera's keyframe pairs "
         "cancel pairwise, so one pair's z overstates). Calibrated: rms z 1, 95 % of |z| below 2; above 1 the fusion "
         "trusts that axis too much, below 1 too little; a window z well above the pair z is a bias (errors of one sign). "
         "Fused nodes: each node's error from the start over its marginal sd (drift against the uncertainty the "
         "fusion claims for it).", "",
         f"| table | axis | pairs | error rms | claimed sd rms | rms z | within 2 sd % | rms z, {w} pairs | within 2 sd %, {w} pairs |",
         "|---|---|---|---|---|---|---|---|---|"]
    for name, a in rows:
        unit, f = ("mm", 1e3) if a["axis"] in ("x", "y", "z") else ("mdeg", 1e3 * 180.0 / math.pi)
        L.append(f"| {name} | {a['axis']} | {a['pairs']} | {a['error_rms'] * f:.3f} {unit} | {a['claimed_sd_rms'] * f:.3f} {unit} | "
                 f"{a['rms_z']:.2f} | {a['within_2sd_pct']:.1f} | {_n(a['window_rms_z'], 2)} | {_n(a['window_within_2sd_pct'], 1)} |")
    return L


def loops_line(name: str, lp: dict) -> str:
    """One line of a loop table's checks (``loops_evaluation``), for the terminal and metrics.md."""
    s = f"loops {name}: {lp['candidates']} candidates, {lp['valid']} valid, {lp['wrong']} wrong, {lp['rejected']} rejected"
    if "position_error_rms_m" in lp:
        s += (f"; the right ones off by {1e3 * lp['position_error_rms_m']:.1f} mm rms (at most "
              f"{1e3 * lp['position_error_max_m']:.1f}) and {1e3 * lp['yaw_error_rms_deg']:.1f} mdeg rms (at most "
              f"{1e3 * lp['yaw_error_max_deg']:.1f}), rms z x / y / yaw "
              + " / ".join(_n(lp[f"rms_z_{a}"], 2) for a in ("x", "y", "yaw")))
    return s


def loops_markdown(loops: dict) -> list[str]:
    """The loop closures' checks against the truth (``loops_evaluation``), as markdown lines (none
    without loops)."""
    if not loops:
        return []
    from .evaluation.loops import WRONG_DEG, WRONG_M

    L = ["", "## Loop closures", "",
         "Each candidate revisit the sonar's loop search registered (`icenav loops`), against the true motion between "
         f"its two frames. A valid loop off by more than {WRONG_M:g} m or {WRONG_DEG:g} deg is a wrong match (another "
         "place taken for this one); for a rejected one, the true separation says whether a real revisit was lost.", ""]
    for name, lp in loops.items():
        L += [loops_line(name, lp) + ".", "", "| t0 s | t1 s | true distance m | true turn deg | valid | inliers | error x mm | error y mm | "
              "error yaw mdeg | wrong | rejected because |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for c in lp["loops"]:
            e = c["error"] or (None, None, None)
            f = lambda v, k=1e3: _n(None if v is None else k * v, 1)  # noqa: E731
            L.append(f"| {c['t0']:.2f} | {c['t1']:.2f} | {_n(c['true_distance_m'], 3)} | {_n(c['true_turn_deg'], 2)} | "
                     f"{'yes' if c['valid'] else 'no'} | {c['inliers']} | {f(e[0])} | {f(e[1])} | {f(e[2])} | "
                     f"{'yes' if c['wrong'] else ''} | {c['reason'] or ''} |")
    return L


def metrics_markdown(m: dict, run: Path) -> str:
    L = [f"# {m['dataset']}: navigation and mapping against the truth", "",
         f"Run `{m['run']}`, truth `{m['truth']}`.", "",
         "## Trajectories (evo, horizontal plane)", "",
         "APE after aligning the first pose on the truth's (Sim(3) for a trajectory without metric scale); RPE per "
         "frame pair and per 10 m travelled; drift = position error / distance travelled.", "",
         "| trajectory | poses | distance m | alignment | APE rmse m | APE max m | RPE 10 m rmse m | RPE frame rmse m | "
         "RPE frame rmse deg | final drift % | max drift % |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, t in m["trajectories"].items():
        if "error" in t:
            L.append(f"| {name} | not evaluated: {t['error']} |||||||||| ")
            continue
        L.append(f"| {name} | {t['poses']} | {t['distance_m']:.1f} | {t['alignment']} | {t['ape']['rmse']:.3f} | "
                 f"{t['ape']['max']:.3f} | {_n((t['rpe_10m'] or {}).get('rmse'))} | {t['rpe_frame']['rmse']:.4f} | "
                 f"{t['rpe_frame_deg']['rmse']:.4f} | {_n(t['final_drift_pct'], 2)} | {_n(t['max_drift_pct'], 2)} |")
    L += ["", "## The dissertation's figures (Tables 22-23)", "",
          "Maximum accumulated error (x, y % of distance; yaw % of total rotation) and average frame-to-frame error.", "",
          "| trajectory | distance m | rotation deg | max x % | max y % | max yaw % | f2f x m | f2f y m | f2f yaw deg | Table 22 (x / y / yaw %) |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for name, t in m["trajectories"].items():
        if "error" in t:
            continue
        d = t.get("dissertation")
        if d is None:
            L.append(f"| {name} | no metric scale: not comparable in metres | | | | | | | | |")
            continue
        ma, ff = d["max_accumulated"], d["frame_to_frame"]
        ref = d.get("table22_pct")
        ref_s = " / ".join(_n(ref.get(k), 2) for k in ("x", "y", "yaw")) if ref else "-"
        L.append(f"| {name} | {d['distance_m']:.1f} | {d['rotation_deg']:.1f} | {_n(ma['x']['percent'])} | "
                 f"{_n(ma['y']['percent'])} | {_n(ma['yaw']['percent'])} | {ff['x']['value']:.4f} | {ff['y']['value']:.4f} | "
                 f"{ff['yaw']['value']:.4f} | {ref_s} |")
    outside = {name: t["dissertation"]["poses_outside_truth"] for name, t in m["trajectories"].items()
               if (t.get("dissertation") or {}).get("poses_outside_truth")}
    if outside:
        L += ["", "Not judged, outside the truth's time span: "
              + ", ".join(f"{name} {n} poses" for name, n in outside.items()) + "."]
    if m["odometry"]:
        L += ["", "## Odometry", "", "| table | kind | pairs | valid % | median inliers | rejected (why) |", "|---|---|---|---|---|---|"]
        for name, o in m["odometry"].items():
            why = "; ".join(f"{k} ({v})" for k, v in list(o["rejected"].items())[:4]) or "-"
            L.append(f"| {name} | {o['kind']} | {o['pairs']} | {o['valid_pct']:.1f} | {_n(o['median_inliers'], 0)} | {why} |")
        L += consistency_markdown(m["odometry"], m.get("fused_consistency"))
    L += by_ice_markdown(m.get("by_ice"))
    L += loops_markdown(m.get("loops") or {})
    md = run / "mapping" / "scores.md"
    if "mapping" in m and md.is_file():
        body = md.read_text().split("\n")
        L += ["", "## Mapping", ""] + ["#" + x if x.startswith("#") else x for x in body[1:]]
    L += ["", "## Reproduce with evo", ""]
    for t in m["trajectories"].values():
        L += [f"    {c}" for c in t.get("evo_commands", [])]
    return "\n".join(L) + "\n"
