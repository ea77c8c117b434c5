"""``icenav report``: a run folder -> one self-contained ``report.html`` (figures in ``figures/`` too).

What the run holds decides what the page shows: trajectories (and, with truth, the truth, the error
over distance and the metrics tables), inlier counts with the rejected stretches, the texture, colour
and anomaly maps, the anomalies' thumbnails and the frames of interest.  Reads files, draws figures,
writes the page; no algorithm lives here.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
from pathlib import Path

import numpy as np

from .core.errors import DatasetError
from .evaluation.report_html import esc, markdown_html, page, png_data_uri, table_html
from .io.files import atomic_write_text, read_yaml
from .io.tum import read_tum


def _img(path: Path, alt: str) -> str:
    return f'<img class="fig" alt="{esc(alt)}" src="{png_data_uri(path.read_bytes())}">' if path.is_file() else ""


def _cards(items: list[tuple[str, str]]) -> str:
    return '<div class="cards">' + "".join(f'<div class="card"><div class="v">{esc(v)}</div><div class="k">{esc(k)}</div></div>'
                                           for k, v in items) + "</div>"


def _altitude_section(run: Path, ds, figs: Path) -> str:
    """The altitude to the ice the odometry used over the dive (``altitude.csv``), with the dataset's
    altimeter beside it when the run took its altitude from elsewhere (the sonar's near edge)."""
    from .evaluation.figures import altitude_figure
    from .io.tables import read_csv
    from .pipeline import ALTITUDE_TABLE

    header, rows = read_csv(run / ALTITUDE_TABLE)
    if not rows:
        return "<p>No altitude was used.</p>"
    t = np.array([float(r[0]) for r in rows])
    v = np.array([float(r[1]) for r in rows])
    source = rows[0][header.index("source")] if "source" in header else "used"
    series = {f"used: {source}": (t, v)}
    nav = ds.nav("altitude") if ds is not None else None
    if nav is not None and source != "nav/altitude.csv" and len(nav["t"]):
        series["altimeter (nav/altitude.csv)"] = (nav["t"], nav["altitude"])
    altitude_figure(series, figs / "altitude.png")
    text = (f"<p>Source: {esc(source)}; {len(v)} value{'s' if len(v) != 1 else ''}, "
            f"{v.min():.2f}-{v.max():.2f} m (median {np.median(v):.2f} m).</p>")
    return _img(figs / "altitude.png", "altitude to the ice") + text


def write_report(run: str | Path, truth: str | Path | None = None, max_thumbnails: int = 60) -> Path:
    from .evaluate_run import _dataset_of, adaptation_text, evaluate_run, frames_paired_text
    from .evaluation.figures import error_figure, odometry_figure, trajectory_figure
    from .io.dataset import Dataset
    from .io.odometry import read_camera_odometry, read_sonar_odometry
    from .pipeline import ALTITUDE_TABLE, _odometry_tables

    run = Path(run)
    if not (run / "trajectories").is_dir() and not (run / "mapping").is_dir():
        raise DatasetError(run, "not a run folder: no trajectories/ or mapping/ (icenav run DATASET --out RUN first)")
    figs = run / "figures"
    figs.mkdir(exist_ok=True)
    dpath = truth or _dataset_of(run)
    ds = Dataset(dpath, check_images=False) if dpath and Path(dpath).is_dir() else None
    has_truth = ds is not None and ds.has_truth
    metrics = None
    series: dict = {}
    if has_truth:
        metrics = evaluate_run(run, ds.path, series)
    elif (run / "metrics.json").is_file():
        metrics = json.loads((run / "metrics.json").read_text())
    summary = read_yaml(run / "run.yaml") if (run / "run.yaml").is_file() else {}
    sections: list[tuple[str, str, str]] = []

    # --- summary cards
    cards: list[tuple[str, str]] = []
    if metrics and "fused" in metrics["trajectories"] and "error" not in metrics["trajectories"]["fused"]:
        f = metrics["trajectories"]["fused"]
        cards += [("distance travelled (truth)", f"{f['distance_m']:.1f} m"), ("fused APE rmse", f"{f['ape']['rmse']:.3f} m"),
                  ("fused final drift", f"{f['final_drift_pct']:.2f} % of distance" if f["final_drift_pct"] is not None else "-")]
    for name in ("sonar", "camera"):
        if name in summary:
            s = summary[name]
            paired = frames_paired_text(s) if name == "sonar" else None
            cards.append((f"{name} pairs valid ({s['sensor']}, {s['method']}{f'; {paired}' if paired else ''})",
                          f"{100 * s['valid'] / max(s['pairs'], 1):.1f} %"))
    if bias := adaptation_text(summary):
        cards.append(("camera against the sonar (fitted)", bias))
    for name, lp in ((metrics or {}).get("loops") or {}).items():
        cards.append((f"loop closures ({name})", f"{lp['valid']} of {lp['candidates']} valid"
                      + (f", {lp['wrong']} wrong" if lp["wrong"] else "")))
    if summary.get("altitude"):
        cards.append(("altitude to the ice from", str(summary["altitude"])))
    if "real_time_factor" in summary:
        cards.append(("processing speed", f"{summary['real_time_factor']:.1f}x real time"))
    mscores = (metrics or {}).get("mapping")
    if mscores:
        fd = mscores["detectors"].get("fused", {})
        cards.append(("truth anomalies found (fused)", f"{fd.get('found', 0)} / {mscores['anomalies_visible']}"))
    if "mapping" in summary:
        cards.append(("mapped anomalies (fused)", str(summary["mapping"]["mapped_anomalies"].get("fused", 0))))
    if cards:
        sections.append(("summary", "Summary", _cards(cards)))

    # --- trajectories and errors
    tums = sorted((run / "trajectories").glob("*.tum"), key=lambda p: (p.stem != "fused", p.stem)) \
        if (run / "trajectories").is_dir() else []
    trajs = {}
    if has_truth:
        trajs["truth"] = ds.truth_poses()
    for p in tums:
        if not p.name.endswith(".unscaled.tum"):
            trajs[p.stem] = read_tum(p)
    if len(trajs) > (1 if has_truth else 0):
        label = {"truth": "truth", "fused": "fused"}
        named = {label.get(k, k if k == "truth" else f"{_kind(k, ds)} {k}"): v for k, v in trajs.items()}
        trajectory_figure(named, figs / "trajectories.png", f"{ds.name if ds else run.name}: odometry and fusion")
        note = ("Each trajectory relative to its own first pose; camera trajectories without metric scale are "
                "not drawn (see the metrics).")
        sections.append(("trajectories", "Trajectories and yaw", _img(figs / "trajectories.png", "trajectories") + f"<p>{note}</p>"))
    if series:
        error_figure(series, figs / "error_over_distance.png", "position error (evo APE, horizontal, origin-aligned)")
        sections.append(("errors", "Error over distance", _img(figs / "error_over_distance.png", "error over distance")))

    # --- odometry quality
    if (run / "odometry").is_dir():
        tabs = {}
        for kind, paths in _odometry_tables(run).items():
            for p in paths:
                tabs[p.stem] = (read_sonar_odometry if kind == "fls" else read_camera_odometry)(p)
        if tabs:
            odometry_figure(tabs, figs / "odometry_inliers.png")
            rows = []
            od = (metrics or {}).get("odometry") or {}
            for name, ms in tabs.items():
                rej = od.get(name, {}).get("rejected") or {}
                rows.append([name, len(ms), sum(m.valid for m in ms), "; ".join(f"{k} ({v})" for k, v in list(rej.items())[:5]) or "-"])
            sections.append(("odometry", "Odometry: inliers and rejected stretches",
                             _img(figs / "odometry_inliers.png", "inliers") +
                             table_html(["table", "pairs", "valid", "rejected (why)"], rows)))

    # --- the altitude the odometry used
    if (run / ALTITUDE_TABLE).is_file():
        sections.append(("altitude", "Altitude to the ice", _altitude_section(run, ds, figs)))

    # --- loop closures
    loop_tables = sorted((run / "loops").glob("*.csv")) if (run / "loops").is_dir() else []
    if loop_tables:
        fsum = run / "fusion" / "summary.yaml"
        calibration = ((summary.get("loops") or {}).get("calibration")
                       or ((read_yaml(fsum) or {}).get("loop_calibration") if fsum.is_file() else None) or [])
        sections.append(("loops", "Loop closures", _loops_section(run, loop_tables, trajs, figs, metrics, calibration)))

    # --- maps
    mf = run / "mapping" / "figures"
    if mf.is_dir():
        inner = "".join(f"<h3>{esc(t)}</h3>{_img(mf / f, t)}" for f, t in (
            ("anomaly_map.png", "Anomaly map (mapped anomalies per detector over the truth outlines)"),
            ("texture_map.png", "Texture map (% point cover along the trajectory)"),
            ("colour_map.png", "Colour map (% non-blue along the trajectory)"),
            ("texture_colour_frames.png", "Texture and colour by frame")) if (mf / f).is_file())
        sections.append(("maps", "Texture, colour and anomaly maps", inner))

    # --- anomalies with thumbnails
    gj = run / "mapping" / "anomalies.geojson"
    if gj.is_file():
        feats = json.loads(gj.read_text()).get("features", [])
        cells = []
        for f in feats[:max_thumbnails]:
            pr = f["properties"]
            th = run / "mapping" / pr.get("thumbnail", "")
            img = f'<img alt="anomaly {pr["id"]}" src="{png_data_uri(th.read_bytes())}">' if th.is_file() and pr.get("thumbnail") else ""
            cells.append(f'<div class="thumb">{img}<br><b>#{pr["id"]}</b> N {pr["north"]:.1f} E {pr["east"]:.1f} m, '
                         f'r {pr["radius_m"]:.2f} m<br>frames {pr["first_frame"]}-{pr["last_frame"]} ({pr["frames"]}), best {pr["best_frame"]}'
                         f'<br>{esc(", ".join(pr.get("evidence", [])))}</div>')
        more = f"<p>{len(feats) - max_thumbnails} more in mapping/anomalies.geojson.</p>" if len(feats) > max_thumbnails else ""
        sections.append(("anomalies", f"Mapped anomalies ({len(feats)})",
                         ('<div class="thumbs">' + "".join(cells) + "</div>" + more) if cells else "<p>None mapped.</p>"))

    # --- frames of interest
    foi = run / "mapping" / "frames_of_interest.csv"
    if foi.is_file():
        with open(foi, newline="") as fh:
            rows = list(csv.reader(fh))
        if rows:
            sections.append(("frames", "Frames of interest", table_html(rows[0], rows[1:41]) +
                             (f"<p>{len(rows) - 41} more in mapping/frames_of_interest.csv.</p>" if len(rows) > 41 else "")))

    # --- metrics
    if (run / "metrics.md").is_file():
        sections.append(("metrics", "Metrics", markdown_html((run / "metrics.md").read_text().split("\n", 1)[1], shift=1)))
    elif not has_truth:
        sections.append(("metrics", "Metrics", "<p>No truth for this run: no errors to show.</p>"))

    sub = [f"run {run.resolve()}", f"dataset {ds.path if ds else dpath or '-'}",
           f"written {_dt.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')} by icenav"]
    title = f"icenav report: {ds.name if ds else run.name}"
    out = run / "report.html"
    atomic_write_text(out, page(title, sub, sections))
    return out


_ON = {"fused_loops": "fused trajectory with the loops", "fused": "fused trajectory"}


def _loops_section(run: Path, tables: list[Path], trajs: dict, figs: Path, metrics: dict | None,
                   calibration: list[dict] = ()) -> str:
    """Each loop table drawn on the trajectory that used it (``fused_loops``, else the fused, else the
    sonar's own) and listed: what the sonar measured and, with truth, how far off it was; and what each
    loop said of the sensors' yaw claims (``calibration``: ``fusion.loops.LoopCalibration.as_dict()``)."""
    from .evaluation.figures import loops_figure
    from .io.odometry import read_sonar_odometry

    html = ""
    checked = (metrics or {}).get("loops") or {}
    for p in tables:
        loops = read_sonar_odometry(p)
        on = next((k for k in ("fused_loops", "fused", p.stem) if k in trajs), None)
        if on is not None and loops:
            fig = figs / f"loops_{p.stem}.png"
            loops_figure(trajs[on], loops, fig, f"{p.stem} loop closures on the {_ON.get(on, 'sonar dead reckoning')}: "
                         f"{sum(m.valid for m in loops)} valid of {len(loops)}", trajs.get("truth"))
            html += _img(fig, f"loop closures {p.stem}")
        ev = {(round(c["t0"], 6), round(c["t1"], 6)): c for c in checked.get(p.stem, {}).get("loops", [])}
        rows = []
        for k, m in enumerate(sorted(loops, key=lambda m: m.t1)):
            c = ev.get((round(m.t0, 6), round(m.t1, 6)), {})
            err = c.get("error")
            rows.append([k + 1, f"{m.t0:.2f}", f"{m.t1:.2f}", "yes" if m.valid else "no", m.inliers,
                         f"{m.T[0, 3]:.3f}", f"{m.T[1, 3]:.3f}", f"{math.degrees(math.atan2(m.T[1, 0], m.T[0, 0])):.3f}",
                         "-" if not err else f"{1e3 * math.hypot(err[0], err[1]):.1f} mm, {1e3 * err[2]:.1f} mdeg"
                         + (" (wrong match)" if c.get("wrong") else ""), m.reason or ""])
        html += table_html(["#", "t0 s", "t1 s", "valid", "inliers", "dx m", "dy m", "dyaw deg", "error (truth)",
                            "rejected because"], rows)
    if calibration:
        from .evaluate_run import sensor_judgement

        html += ("<h3>What the loops said of each sensor's heading</h3>" + table_html(
            ["loop span s", "sonar's own chain", "camera's own chain", "note"],
            [[f"{c['t0']:.1f}-{c['t1']:.1f}", sensor_judgement(c, "sonar", 3), sensor_judgement(c, "camera", 3),
              c.get("note", "")] for c in calibration]))
    return html + ("<p>Loops come from <code>icenav loops</code> or the loop pass of <code>icenav run</code>: each "
                   "registers two sonar frames of one place visited twice; a valid one ties the two nodes of the "
                   "fused trajectory together (trajectories/fused_loops.tum).</p>")


def _kind(name: str, ds) -> str:
    if ds is not None and name in ds.sensors:
        return "sonar" if ds.sensors[name].type == "fls" else "camera"
    return "sonar" if name.startswith("fls") else "camera"
