"""What ``icenav map`` leaves behind once the frames are done: mapped anomalies (GeoJSON), detections
(COCO), frames of interest, thumbnails, figures, scores against the truth, and the summary."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .core.robust import MAD_TO_SIGMA
from .io.files import atomic_write_text, write_png, write_yaml
from .io.geo import anomalies_feature_collection, coco_document, write_geojson
from .io.tables import number_or_dash as _f, write_csv

#: The dissertation's figures for the upward all-ice dataset (Tables 14, 15, 17, 20) to put ours beside.
DISSERTATION = {
    "texture_pct": {"first-year": 0.179, "first-year with features": 8.331, "multi-year": 48.038, "platelet": 48.647,
                    "frazil": 94.551},
    "texture_consistent_pct": {"first-year": 97, "multi-year": 100, "platelet": 100, "frazil": 100, "all": 98.9},
    "local-max": {"found_pct": 100, "false_frames_pct": 0.67},
    "blue-threshold": {"found_pct": 100, "false_frames_pct": 7},
    "features": {"found_pct": 83.3, "false_frames_pct": 1.0},
    "frame_accuracy_pct": {"features": {"first-year": 93.89, "multi-year": 95.83, "platelet": 57.21, "frazil": 100},
                           "local-max": {"first-year": 98.33, "multi-year": 100, "platelet": 80.18, "frazil": 0},
                           "blue-threshold": {"first-year": 93.89, "multi-year": 100, "platelet": 81.53, "frazil": 0}},
}


def _align(traj, truth):
    """2-D rigid transform taking the trajectory's frame to the truth's at the trajectory's first stamp."""
    from .core.geometry import se3_inverse

    Tt = truth.at(float(traj.stamps[0]))
    if Tt is None:
        return np.eye(4)
    A = Tt @ se3_inverse(traj.poses[0])
    yaw = np.arctan2(A[1, 0], A[0, 0])
    c, s_ = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s_], [s_, c]]
    T[:2, 3] = A[:2, 3]
    return T


def _apply(T, ne):
    ne = np.asarray(ne, float).reshape(-1, 2)
    return ne @ T[:2, :2].T + T[:2, 3]


def thumbnail(img: np.ndarray, bbox, size: int) -> np.ndarray:
    x, y, w, h = bbox
    c = max(w, h) * 1.4 + 16
    cx, cy = x + w / 2, y + h / 2
    x0, y0 = int(max(cx - c / 2, 0)), int(max(cy - c / 2, 0))
    x1, y1 = int(min(cx + c / 2, img.shape[1])), int(min(cy + c / 2, img.shape[0]))
    crop = img[y0:y1, x0:x1]
    out = cv2.resize(crop, (size, int(round(size * crop.shape[0] / max(crop.shape[1], 1)))), interpolation=cv2.INTER_AREA)
    cv2.rectangle(out, (int((x - x0) * size / crop.shape[1]), int((y - y0) * size / crop.shape[1])),
                  (int((x + w - x0) * size / crop.shape[1]), int((y + h - y0) * size / crop.shape[1])), (0, 0, 255), 1)
    return out


def frames_of_interest(fused_anoms, per_frame, top: int) -> list[list]:
    """Best view of each mapped anomaly (score: cues + log10 of frames seen), plus frames where the
    non-ice colour or the texture jumps above its running baseline (Figures 73 and 81's local maxima)."""
    rows = []
    for a in fused_anoms:
        score = len(a.detectors) + np.log10(len(a.frames) + 1)
        rows.append([a.best[1], None, round(float(score), 3),
                     f"anomaly {a.id}: {', '.join(sorted(a.detectors))}; seen in {len(a.frames)} frames"])
    if per_frame:
        arr = np.array([(i, t, tex, nb) for i, t, tex, nb, *_ in per_frame], float)
        for col, what, floor in ((3, "non-ice colour", 0.3), (2, "texture", 5.0)):
            v = arr[:, col]
            if not np.isfinite(v).any():
                continue
            v = np.nan_to_num(v, nan=np.nanmedian(v))
            n = len(v)
            half = max(5, n // 100)
            base = np.array([np.median(v[max(0, k - 10 * half):k + 10 * half]) for k in range(0, n, half)])
            base = np.repeat(base, half)[:n]
            mad = MAD_TO_SIGMA * np.median(np.abs(v - base)) + 1e-9
            hi = v - base > max(floor, 6 * mad)
            for k in np.flatnonzero(hi):
                lo_, up_ = max(0, k - half), min(n, k + half + 1)
                if v[k] == v[lo_:up_].max():
                    rows.append([int(arr[k, 0]), float(arr[k, 1]), round(float((v[k] - base[k]) / max(floor, 6 * mad)), 3),
                                 f"{what} peak {v[k]:.2f} % (baseline {base[k]:.2f} %)"])
    t_of = {int(i): t for i, t, *_ in per_frame}
    by_frame: dict[int, list] = {}
    for i, t, sc, why in rows:  # one row per frame: the best score, every reason
        r = by_frame.setdefault(int(i), [int(i), t if t is not None else t_of.get(int(i), float("nan")), sc, why])
        if r[3] != why:
            r[2], r[3] = max(r[2], sc), f"{r[3]}; {why}" if sc <= r[2] else f"{why}; {r[3]}"
    rows = sorted(by_frame.values(), key=lambda r: -r[2])
    return [[k + 1, *r] for k, r in enumerate(rows[:top])]


def write_products(out: Path, ds, s, cfg, mapped, coco_images, coco_anns, per_frame, traj, traj_name, scorer,
                   warnings, counts, ice_of: dict | None = None) -> dict:
    from .mapping.frame import DETECTORS

    mdir = out / "mapping"
    origin = ds.origin
    # thumbnails of the fused anomalies
    for a in mapped["fused"]:
        f = a.best[1]
        if f >= 0:
            try:
                write_png(mdir / "thumbnails" / f"anomaly_{a.id:04d}.png", thumbnail(s.read(f), a.best[2], cfg.thumbnail_px))
            except Exception:  # a frame that cannot be re-read costs its thumbnail only
                pass

    def as_dicts(anoms, det):
        return [{"id": a.id, "detector": det, "position": a.position, "outline": a.outline,
                 "radius_m": round(a.radius, 3), "frames": len(a.frames), "first_frame": a.frames[0],
                 "last_frame": a.frames[-1], "t_first": round(a.stamps[0], 3), "t_last": round(a.stamps[-1], 3),
                 "best_frame": a.best[1], "evidence": sorted(a.detectors),
                 "thumbnail": f"thumbnails/anomaly_{a.id:04d}.png" if det == "fused" else None}
                for a in anoms]

    for det in DETECTORS:
        name = "anomalies" if det == "fused" else f"anomalies_{det}"
        write_geojson(mdir / f"{name}.geojson", anomalies_feature_collection(as_dicts(mapped[det], det)))
        if origin and det == "fused":
            write_geojson(mdir / f"{name}.wgs84.geojson", anomalies_feature_collection(as_dicts(mapped[det], det), origin))
    atomic_write_text(mdir / "detections.coco.json", json.dumps(coco_document(
        coco_images, coco_anns, list(DETECTORS),
        {"description": f"icenav detections, {ds.name} / {s.id}", "trajectory": traj_name}), separators=(",", ":")))
    foi = frames_of_interest(mapped["fused"], per_frame, cfg.top_frames)
    write_csv(mdir / "frames_of_interest.csv", ["rank", "index", "t", "score", "why"], foi)

    scores = None
    truth_map = None
    align = np.eye(4)
    if scorer is not None:
        truth = ds.truth_poses()
        if traj is not None and traj_name != "truth":
            align = _align(traj, truth)
        scores = scorer.summary()
        scores["mapped"] = centroid_errors(mapped["fused"], scorer, align, 0.5 if traj_name == "truth" else 5.0)
        scores["trajectory"] = traj_name
        scores["dissertation"] = DISSERTATION
        atomic_write_text(mdir / "scores.json", json.dumps(scores, indent=1))
        atomic_write_text(mdir / "scores.md", scores_markdown(scores))
        truth_map = scorer.anoms
    from .mapping.figures import map_figures

    figs = map_figures(mdir / "figures", per_frame, {d: [(_apply(align, a.position)[0], a.radius) for a in mapped[d]]
                                                     for d in DETECTORS}, truth_map, traj is not None, align, ice_of)
    summary = {"frames": counts["frames"], "valid": counts["valid"], "skipped": counts["skipped"],
               "trajectory": traj_name, "mapped_anomalies": {d: len(mapped[d]) for d in DETECTORS},
               "frames_of_interest": len(foi), "warnings": warnings, "figures": [str(f.name) for f in figs]}
    if scores:
        summary["scores"] = {d: {k: scores["detectors"][d][k] for k in ("found_pct", "false_frames_pct")}
                             for d in DETECTORS}
        summary["scores"]["texture_consistent_pct"] = scores["texture_consistent_pct"].get("all")
        summary["scores"]["centroid_error_m"] = scores["mapped"].get("median_error_m")
    write_yaml(mdir / "summary.yaml", summary)
    return {**summary, "scores_full": scores, "dir": mdir}


def centroid_errors(fused, scorer, align, gate_m: float = 0.5) -> dict:
    """Each visible truth anomaly against the nearest mapped anomaly whose extent comes within
    ``gate_m`` of its own (0.5 m on the truth trajectory; a few metres on an estimated one, whose drift
    moves the whole map)."""
    pos = np.array([_apply(align, a.position)[0] for a in fused]).reshape(-1, 2)
    return match_errors(pos, np.array([a.radius for a in fused]), [a.id for a in fused], scorer, gate_m)


def match_errors(pos: np.ndarray, rad: np.ndarray, ids: list, scorer, gate_m: float) -> dict:
    used = set()
    errs, rows = [], []
    for i in sorted(scorer.visible):
        t = scorer.anoms[i]
        if not len(pos):
            break
        d = np.linalg.norm(pos - t.centre, axis=1)
        j = int(np.argmin(d - rad))
        if d[j] <= t.radius + rad[j] + gate_m:
            errs.append(float(d[j]))
            used.add(j)
            rows.append({"truth": i, "kind": t.kind, "mapped": ids[j], "error_m": round(float(d[j]), 3)})
        else:
            rows.append({"truth": i, "kind": t.kind, "mapped": None, "error_m": None})
    e = np.array(errs)
    return {"gate_m": gate_m, "matched": len(errs), "truth_visible": len(scorer.visible), "mapped": len(pos),
            "unmatched_mapped": len(pos) - len(used),
            "median_error_m": float(np.median(e)) if len(e) else None,
            "p90_error_m": float(np.percentile(e, 90)) if len(e) else None,
            "max_error_m": float(e.max()) if len(e) else None,
            "within_0_5_m_pct": 100.0 * float((e <= 0.5).mean()) if len(e) else None, "per_anomaly": rows}




def scores_markdown(sc: dict) -> str:
    D = sc["dissertation"]
    L = [f"# Mapping scores ({sc['frames']} frames, {sc['anomalies_visible']} anomalies in view; trajectory: {sc['trajectory']})", "",
         "## Texture (Table 14): % point cover", "", "| ice | icenav mean | median | frames | dissertation |", "|---|---|---|---|---|"]
    for g, v in sc["texture"].items():
        L.append(f"| {g} | {v['mean']:.2f} | {v['median']:.2f} | {v['frames']} | {D['texture_pct'].get(g, '')} |")
    share = sc.get("mixed_share", 1 / 3)
    L += ["", "## Texture consistent with the ice type (Table 15), % of frames", "",
          f"Consistent: the frame's ice class is its ice type, or an ice type making at least {100 * share:.0f} % of "
          "its view (over a boundary a view holds two types, and its texture lies between theirs). Strict: the class "
          "is the type with the larger share.", "",
          "| ice | icenav | strict | dissertation |", "|---|---|---|---|"]
    strict = sc.get("texture_consistent_strict_pct") or {}
    for g, v in sc["texture_consistent_pct"].items():
        L.append(f"| {g} | {_f(v, 1)} | {_f(strict.get(g), 1)} | {D['texture_consistent_pct'].get(g, '')} |")
    st = sc.get("texture_consistent_steady_pct") or {}
    if st:
        L += ["", f"Away from ice-type transitions ({st['frames_excluded']} frames within 2.5 m of one left out): " +
              ", ".join(f"{k} {v:.1f} %" for k, v in st.items() if k != "frames_excluded" and v is not None)]
    L += ["", "## Detectors (Tables 17 and 20)", "",
          "| detector | anomalies found | coloured found | false frames % | frame accuracy % (FY / MY / platelet / frazil) | dissertation found / false % |",
          "|---|---|---|---|---|---|"]
    for d, v in sc["detectors"].items():
        acc = " / ".join(_f(v['frame_accuracy_pct'].get(k), 1) for k in ("first-year", "multi-year", "platelet", "frazil"))
        ref = D.get(d, {})
        L.append(f"| {d} | {v['found']}/{sc['anomalies_visible']} ({_f(v['found_pct'], 1)} %) | {v['coloured_found']}/{v['coloured']} | "
                 f"{_f(v['false_frames_pct'], 2)} | {acc} | {ref.get('found_pct', '-')} / {ref.get('false_frames_pct', '-')} |")
    L += ["", "Found by kind:", ""]
    for d, v in sc["detectors"].items():
        L.append(f"- {d}: " + ", ".join(f"{k} {n}" for k, n in v["found_by_kind"].items()))
    m = sc["mapped"]
    L += ["", "## Mapped anomalies (fused detector)", "",
          f"{m['matched']} of {m['truth_visible']} truth anomalies matched (within {m['gate_m']} m of their extent) by {m['mapped']} mapped ones "
          f"({m['unmatched_mapped']} unmatched); centroid error median {_f(m['median_error_m'])} m, p90 {_f(m['p90_error_m'])} m, "
          f"max {_f(m['max_error_m'])} m; within 0.5 m: {_f(m['within_0_5_m_pct'], 1)} %.", ""]
    return "\n".join(L)
