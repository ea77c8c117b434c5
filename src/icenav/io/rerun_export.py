"""A rerun recording (``.rrd``) of a run for interactive review (``pip install 'icenav[rerun]'``; open
it with ``rerun FILE.rrd``): the trajectories (truth, each sensor, fused) and the mapped anomalies in
the world (NED, z down), and on the dive's timeline the vehicle's fused pose, camera frames with their
detections, sonar fans, and the odometry inlier counts.  Written from the run folder's files after the
run, so it never slows the run down."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..core.geometry import matrix_to_quat
from .rosbag import MissingExtraError

COLOURS = {"truth": (20, 20, 20), "fused": (214, 39, 40), "sonar": (31, 119, 180), "camera": (44, 160, 44)}


def _rr():
    try:
        import rerun as rr
    except ImportError:
        raise MissingExtraError("--rerun needs the rerun SDK: pip install 'icenav[rerun]'") from None
    return rr


def write_recording(run: str | Path, rrd: str | Path, dataset: str | Path | None = None, every: int = 5,
                    jpeg_quality: int = 80) -> Path:
    """Every ``every``-th camera and sonar frame goes into the recording (all poses and detections)."""
    from ..evaluate_run import _dataset_of
    from ..io.dataset import Dataset
    from ..io.tum import read_tum
    from ..pipeline import _odometry_tables
    from .odometry import read_camera_odometry, read_sonar_odometry

    rr = _rr()
    run, rrd = Path(run), Path(rrd)
    dpath = dataset or _dataset_of(run)
    ds = Dataset(dpath, check_images=False) if dpath and Path(dpath).is_dir() else None
    rec = rr.RecordingStream("icenav", recording_id=f"icenav-{run.resolve().name}")
    rrd.parent.mkdir(parents=True, exist_ok=True)
    tmp = rrd.with_name(rrd.name + ".partial")
    rec.save(tmp)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)  # x north, y east, z down
    t0 = None
    trajs = {}
    if ds is not None and ds.has_truth:
        trajs["truth"] = ds.truth_poses()
    for p in sorted((run / "trajectories").glob("*.tum")) if (run / "trajectories").is_dir() else []:
        if not p.name.endswith(".unscaled.tum"):
            trajs[p.stem] = read_tum(p)
    for name, tr in trajs.items():
        kind = name if name in COLOURS else ("sonar" if ds is not None and name in ds.sensors and ds.sensors[name].type == "fls" else "camera")
        rec.log(f"world/trajectories/{name}", rr.LineStrips3D([tr.positions], colors=[COLOURS[kind]], radii=0.03), static=True)
        t0 = tr.stamps[0] if t0 is None else min(t0, tr.stamps[0])
    t0 = t0 or 0.0
    gj = run / "mapping" / "anomalies.geojson"
    if gj.is_file():
        feats = json.loads(gj.read_text()).get("features", [])
        if feats:
            P = np.array([[f["properties"]["north"], f["properties"]["east"], 0.0] for f in feats])
            if "fused" in trajs:
                P[:, 2] = float(np.median(trajs["fused"].positions[:, 2])) - 2.5  # drawn on the ice, above the vehicle
            rec.log("world/anomalies", rr.Points3D(P, radii=[f["properties"]["radius_m"] for f in feats],
                                                   labels=[f"#{f['properties']['id']}" for f in feats],
                                                   colors=[(255, 160, 0)] * len(feats)), static=True)
    fused = trajs.get("fused")
    if fused is not None:
        for t, T in zip(fused.stamps, fused.poses):
            rec.set_time("dive", duration=float(t - t0))
            q = matrix_to_quat(T[:3, :3])  # (x, y, z, w)
            rec.log("world/vehicle", rr.Transform3D(translation=T[:3, 3], quaternion=q))
    if (run / "odometry").is_dir():
        for kind, paths in _odometry_tables(run).items():
            for p in paths:
                for m in (read_sonar_odometry if kind == "fls" else read_camera_odometry)(p):
                    rec.set_time("dive", duration=float(m.t1 - t0))
                    rec.log(f"odometry/{p.stem}/inliers", rr.Scalars(float(m.inliers)))
    if ds is not None:
        dets: dict[int, list] = {}
        coco = run / "mapping" / "detections.coco.json"
        if coco.is_file():
            doc = json.loads(coco.read_text())
            fused_id = {c["name"]: c["id"] for c in doc.get("categories", [])}.get("fused")
            for a in doc.get("annotations", []):
                if a.get("category_id") == fused_id:
                    dets.setdefault(int(a["image_id"]) - 1, []).append(a)
        cam_id = None
        if (run / "mapping" / "config.yaml").is_file():
            from .files import read_yaml

            cam_id = read_yaml(run / "mapping" / "config.yaml").get("camera")
        for s in ds.sensors.values():
            maps = s.geometry.fan_maps(width=400) if s.type == "fls" else None
            for i in range(0, len(s), max(1, every)):
                try:
                    img = s.read(i)
                except Exception:  # noqa: BLE001 - an unreadable frame is simply not in the recording
                    continue
                rec.set_time("dive", duration=float(s.stamps[i] - t0))
                if s.type == "camera":
                    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
                    rec.log(f"{s.id}/image", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
                    if s.id == cam_id:
                        fused_d = dets.get(i, [])
                        rec.log(f"{s.id}/image/detections", rr.Boxes2D(
                            array=np.array([a["bbox"] for a in fused_d], float).reshape(-1, 4),
                            array_format=rr.Box2DFormat.XYWH, labels=[",".join(a["attributes"]["evidence"][:3]) for a in fused_d]))
                else:
                    fan = s.geometry.to_fan(img if img.dtype == np.uint8 else cv2.convertScaleAbs(img), maps=maps)
                    rec.log(f"{s.id}/fan", rr.Image(fan))
    rec.flush()
    rec.disconnect()
    tmp.replace(rrd)
    return rrd
