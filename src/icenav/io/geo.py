"""GeoJSON of mapped anomalies (local metres, and WGS84 about the dataset's origin) and COCO JSON of
per-frame detections (so they open in annotation tools: CVAT, Label Studio, FiftyOne).

Local coordinates follow the truth files: ``[east, north]`` metres (x = east, as GIS tools expect).
WGS84 uses the local tangent plane about the origin with the ellipsoid's meridional and prime-vertical
radii of curvature (WGS84 a = 6378137 m, f = 1/298.257223563); over a dive's few kilometres the error
is millimetres.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .files import atomic_write_text

A_WGS84 = 6378137.0
F_WGS84 = 1 / 298.257223563


def local_to_wgs84(north: np.ndarray, east: np.ndarray, lat0: float, lon0: float) -> tuple[np.ndarray, np.ndarray]:
    """(lat, lon) degrees of local (north, east) metres about (lat0, lon0)."""
    e2 = F_WGS84 * (2 - F_WGS84)
    phi = np.radians(lat0)
    s2 = np.sin(phi) ** 2
    M = A_WGS84 * (1 - e2) / (1 - e2 * s2) ** 1.5
    N = A_WGS84 / np.sqrt(1 - e2 * s2)
    lat = lat0 + np.degrees(np.asarray(north, float) / M)
    lon = lon0 + np.degrees(np.asarray(east, float) / (N * np.cos(phi)))
    return lat, lon


def _ring(outline_ne: np.ndarray, to) -> list:
    pts = [to(p) for p in outline_ne]
    return pts + pts[:1] if pts else pts


def anomalies_feature_collection(anoms: list[dict], origin: dict | None = None) -> dict:
    """``anoms``: dicts with ``position`` (north, east), ``outline`` (N, 2) (north, east) and properties.
    With ``origin`` ({lat, lon}) the coordinates are WGS84 ``[lon, lat]``; else local ``[east, north]``."""
    if origin is not None:
        lat0, lon0 = float(origin["lat"]), float(origin["lon"])

        def to(p):
            la, lo = local_to_wgs84(p[0], p[1], lat0, lon0)
            return [round(float(lo), 9), round(float(la), 9)]
    else:
        def to(p):
            return [round(float(p[1]), 4), round(float(p[0]), 4)]

    feats = []
    for a in anoms:
        outline = np.asarray(a["outline"], float).reshape(-1, 2)
        geom = ({"type": "Polygon", "coordinates": [_ring(outline, to)]} if len(outline) >= 3
                else {"type": "Point", "coordinates": to(a["position"])})
        props = {k: v for k, v in a.items() if k not in ("outline", "position")}
        props["north"], props["east"] = round(float(a["position"][0]), 4), round(float(a["position"][1]), 4)
        feats.append({"type": "Feature", "id": a["id"], "geometry": geom, "properties": props})
    fc = {"type": "FeatureCollection", "features": feats}
    if origin is None:
        fc["icenav_frame"] = "local metres [east, north] about the trajectory's origin"
    return fc


def write_geojson(path: str | Path, fc: dict) -> None:
    atomic_write_text(path, json.dumps(fc, indent=1))


def coco_document(images: list[dict], annotations: list[dict], categories: list[str], info: dict | None = None) -> dict:
    """A COCO detection document.  ``images``: {id, file_name, width, height}; ``annotations``:
    {image_id, category (name), bbox [x, y, w, h], area, segmentation (flat polygon) , score}."""
    cat_id = {c: k + 1 for k, c in enumerate(categories)}
    anns = []
    for k, a in enumerate(annotations):
        anns.append({"id": k + 1, "image_id": a["image_id"], "category_id": cat_id[a["category"]],
                     "bbox": [float(v) for v in a["bbox"]], "area": float(a["area"]), "iscrowd": 0,
                     "segmentation": [a["segmentation"]] if a.get("segmentation") else [],
                     "score": float(a.get("score", 1.0)), "attributes": a.get("attributes", {})})
    return {"info": info or {}, "images": images, "annotations": anns,
            "categories": [{"id": cat_id[c], "name": c, "supercategory": "anomaly"} for c in categories]}
