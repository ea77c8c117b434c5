"""`icenav map` on a short simulated dive: the files it writes, read back, scored against the truth;
bad frames skipped with reasons; a grayscale camera."""

import json
import shutil

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from icenav.cli import app
from icenav.config import CameraConfig, SimulationConfig
from icenav.io.tables import read_csv
from icenav.map_run import FRAME_COLUMNS

runner = CliRunner()


@pytest.fixture(scope="module")
def map_dataset(tmp_path_factory):
    """9 m of first-year / all-ice surge at 5 Hz with a full-size up-looking camera, no sonar."""
    from icenav.sim.mission import simulate

    cfg = SimulationConfig(name="map", seed=3)
    cfg.trajectory.kind = "surge"
    cfg.trajectory.distance = 9.0
    cfg.cameras = [CameraConfig(id="cam_up", rate=5.0)]
    cfg.sonar.enabled = False
    cfg.world.min_anomalies = 3
    return simulate(cfg, tmp_path_factory.mktemp("mapds") / "ds")


@pytest.fixture(scope="module")
def mapped(map_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("maprun") / "run"
    r = runner.invoke(app, ["map", str(run), "--dataset", str(map_dataset), "--trajectory", "truth"])
    assert r.exit_code == 0, r.output
    return run, r.output


def test_map_writes_every_product(mapped, map_dataset):
    run, out = mapped
    m = run / "mapping"
    header, rows = read_csv(m / "frames.csv")
    assert header == FRAME_COLUMNS
    n = len(list((map_dataset / "cam_up").glob("*.png")))
    assert len(rows) == n and [int(r[0]) for r in rows] == list(range(n))
    assert all(r[2] == "1" for r in rows)
    for name in ("anomalies.geojson", "anomalies.wgs84.geojson", "detections.coco.json", "frames_of_interest.csv",
                 "scores.json", "scores.md", "summary.yaml", "config.yaml",
                 "figures/anomaly_map.png", "figures/texture_map.png", "figures/colour_map.png",
                 "figures/texture_colour_frames.png"):
        assert (m / name).is_file(), name
    assert not list(m.glob("*.partial"))
    img = cv2.imread(str(m / "figures" / "anomaly_map.png"))
    assert img is not None and img.shape[0] > 500


def test_geojson_and_coco_are_well_formed(mapped, map_dataset):
    run, _ = mapped
    m = run / "mapping"
    local = json.loads((m / "anomalies.geojson").read_text())
    wgs = json.loads((m / "anomalies.wgs84.geojson").read_text())
    assert local["type"] == "FeatureCollection" and len(local["features"]) == len(wgs["features"]) >= 1
    origin = json.loads(json.dumps(__import__("yaml").safe_load((map_dataset / "dataset.yaml").read_text())["origin"]))
    for f, g in zip(local["features"], wgs["features"]):
        p = f["properties"]
        assert p["frames"] >= 1 and p["first_frame"] <= p["best_frame"] <= p["last_frame"]
        assert (m / p["thumbnail"]).is_file()
        ring = np.array(g["geometry"]["coordinates"][0] if g["geometry"]["type"] == "Polygon" else [g["geometry"]["coordinates"]])
        assert np.all(np.abs(ring[:, 0] - origin["lon"]) < 0.01) and np.all(np.abs(ring[:, 1] - origin["lat"]) < 0.01)
    coco = json.loads((m / "detections.coco.json").read_text())
    assert {c["name"] for c in coco["categories"]} == {"features", "local-max", "blue-threshold", "fused"}
    ids = {i["id"] for i in coco["images"]}
    assert coco["annotations"] and all(a["image_id"] in ids and len(a["bbox"]) == 4 and a["area"] > 0 for a in coco["annotations"])


def test_mapped_anomalies_land_on_the_truth(mapped):
    run, out = mapped
    sc = json.loads((run / "mapping" / "scores.json").read_text())
    assert sc["anomalies_visible"] >= 3
    assert sc["detectors"]["fused"]["found_pct"] == 100.0
    m = sc["mapped"]
    assert m["matched"] == sc["anomalies_visible"] and m["median_error_m"] < 0.5
    assert "fused" in out and "mapped centroids" in out


def test_bad_frames_are_skipped_with_a_reason(map_dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(map_dataset, ds)
    (ds / "cam_up" / "000003.png").write_bytes(b"not a png")
    cv2.imwrite(str(ds / "cam_up" / "000005.png"), np.zeros((480, 640, 3), np.uint8))
    run = tmp_path / "run"
    r = runner.invoke(app, ["map", str(run), "--dataset", str(ds), "--trajectory", "none"])
    assert r.exit_code == 0, r.output
    _, rows = read_csv(run / "mapping" / "frames.csv")
    why = {int(x[0]): x[3] for x in rows if x[2] == "0"}
    assert set(why) == {3, 5}
    assert "unreadable" in why[3] and "black" in why[5]
    assert len(rows) == len(list((ds / "cam_up").glob("*.png")))


def test_grayscale_camera_warns_once_and_keeps_texture(map_dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(map_dataset, ds)
    for p in (ds / "cam_up").glob("*.png"):
        g = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(p), g)
    run = tmp_path / "run"
    r = runner.invoke(app, ["map", str(run), "--dataset", str(ds), "--trajectory", "truth"])
    assert r.exit_code == 0, r.output
    assert r.output.count("grayscale camera") == 1
    header, rows = read_csv(run / "mapping" / "frames.csv")
    assert all(x[header.index("non_blue_pct")] == "" and float(x[header.index("texture_pct")]) >= 0 for x in rows)
    assert all(x[header.index("local_max_det")] == "" for x in rows)


def test_map_errors_are_one_line(tmp_path, map_dataset):
    r = runner.invoke(app, ["map", str(tmp_path / "run"), "--dataset", str(tmp_path / "nowhere")])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1
    r = runner.invoke(app, ["map", str(tmp_path / "run"), "--dataset", str(map_dataset), "--trajectory", "fused"])
    assert r.exit_code == 2 and "no trajectory 'fused'" in r.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("mapping:\n  cover_radius: -3\n")
    r = runner.invoke(app, ["map", str(tmp_path / "run"), "--dataset", str(map_dataset), "--config", str(bad)])
    assert r.exit_code == 2 and "cover_radius" in r.output
