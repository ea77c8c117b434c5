"""The dataset folder (DESIGN.md section 4): writer and validating reader.

```
<dataset>/
  dataset.yaml            schema_version, name, sensors {id: {type: camera|fls, path}}, origin
  <camera_id>/  timestamps.csv, 000000.png ..., calibration.yaml
  <sonar_id>/   timestamps.csv, 000000.png ... (polar), sonar.yaml
  nav/          depth.csv, altitude.csv, heading.csv (optional)
  truth/        poses.tum, anomalies.geojson, labels.csv, world.yaml (optional)
```

The writer builds the dataset in ``<dataset>.partial-<pid>`` and renames it into place only when
complete, so an interrupted run never leaves a folder that looks complete.  The reader checks every
file it is asked about and raises :class:`DatasetError` naming the file and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import DatasetError, FileFormatError
from ..core.lens import CameraIntrinsics
from ..core.types import Trajectory
from ..sonar.geometry import SonarGeometry
from .files import StagedFolder, png_size, read_image, read_yaml, write_png, write_yaml
from .tables import read_csv, read_series, write_csv
from .tum import read_tum

SCHEMA_VERSION = 1
SENSOR_TYPES = ("camera", "fls")
NAV_FILES = {"depth": "depth", "altitude": "altitude", "heading": "heading"}


# --- writing -----------------------------------------------------------------------------------

def frame_name(idx: int) -> str:
    """File name of a sensor's frame ``idx`` in its folder (the one naming rule)."""
    return f"{idx:06d}.png"


def frame_file(root: Path, sensor_id: str, idx: int) -> Path:
    """A sensor's frame ``idx`` under a dataset folder."""
    return Path(root) / sensor_id / frame_name(idx)


class DatasetWriter:
    """Writes a dataset into a temporary folder; :meth:`commit` moves it into place."""

    def __init__(self, path: str | Path, overwrite: bool = False):
        self._stage = StagedFolder(path, overwrite)
        self.path, self.tmp = self._stage.path, self._stage.tmp
        self.sensors: dict[str, dict] = {}
        self._stamps: dict[str, list[float]] = {}

    def add_sensor(self, sensor_id: str, kind: str, meta_name: str, meta: dict, extra_files: dict | None = None) -> None:
        if kind not in SENSOR_TYPES:
            raise ValueError(kind)
        d = self.tmp / sensor_id
        d.mkdir()
        write_yaml(d / meta_name, meta)
        for name, img in (extra_files or {}).items():
            write_png(d / name, img)
        self.sensors[sensor_id] = {"type": kind, "path": sensor_id}
        self._stamps[sensor_id] = []

    def frame_file(self, sensor_id: str, idx: int) -> Path:
        """Where frame ``idx`` of a sensor goes while the dataset is being written."""
        return frame_file(self.tmp, sensor_id, idx)

    def add_frame(self, sensor_id: str, t: float, image: np.ndarray | None = None) -> int:
        """Record the sensor's next frame at time ``t``; with ``image`` None, the frame was already
        written to :meth:`frame_file` (by a worker process) and must be there."""
        idx = len(self._stamps[sensor_id])
        path = self.frame_file(sensor_id, idx)
        if image is not None:
            write_png(path, image)
        elif not path.is_file():
            raise FileNotFoundError(path)
        self._stamps[sensor_id].append(float(t))
        return idx

    def write_nav(self, name: str, header: list[str], rows) -> None:
        (self.tmp / "nav").mkdir(exist_ok=True)
        write_csv(self.tmp / "nav" / f"{name}.csv", header, rows)

    def truth_dir(self) -> Path:
        d = self.tmp / "truth"
        d.mkdir(exist_ok=True)
        return d

    def commit(self, name: str, origin: dict | None = None, extra: dict | None = None) -> Path:
        for sid, stamps in self._stamps.items():
            write_csv(self.tmp / sid / "timestamps.csv", ["index", "t"], ([i, t] for i, t in enumerate(stamps)))
        meta = {"schema_version": SCHEMA_VERSION, "name": name, "sensors": self.sensors}
        if origin:
            meta["origin"] = origin
        meta.update(extra or {})
        write_yaml(self.tmp / "dataset.yaml", meta)  # written last: its presence marks a whole dataset
        return self._stage.commit()

    def abort(self) -> None:
        self._stage.abort()


# --- reading -----------------------------------------------------------------------------------

@dataclass
class SensorStream:
    id: str
    type: str
    path: Path
    stamps: np.ndarray
    meta: dict
    width: int
    height: int
    calibration: CameraIntrinsics | None = None
    geometry: SonarGeometry | None = None
    T_body_sensor: np.ndarray = field(default_factory=lambda: np.eye(4))
    static_mask: Path | None = None
    source: object = None  # io.frames: numbered PNGs, an image list or a video

    def __len__(self) -> int:
        return len(self.stamps)

    def frame_path(self, i: int) -> Path:
        return self.source.path(i) if self.source is not None else self.path / frame_name(i)

    def read(self, i: int) -> np.ndarray:
        img = self.source.read(i) if self.source is not None else read_image(self.frame_path(i))
        if img.shape[0] != self.height or img.shape[1] != self.width:
            raise FileFormatError(self.frame_path(i), f"image is {img.shape[1]}x{img.shape[0]}, expected {self.width}x{self.height}")
        return img

    @property
    def rate(self) -> float:
        return float(1.0 / np.median(np.diff(self.stamps))) if len(self.stamps) > 1 else 0.0


class Dataset:
    """A validated dataset folder.  ``Dataset(path)`` checks the structure, the metadata, every
    timestamp table and every image header (size), and raises DatasetError on the first problem."""

    def __init__(self, path: str | Path, check_images: bool = True):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetError(self.path, "not a dataset folder (no such directory)")
        meta = read_yaml(self.path / "dataset.yaml")
        self.meta = meta
        f = self.path / "dataset.yaml"
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise FileFormatError(f, f"schema_version {meta.get('schema_version')!r}, expected {SCHEMA_VERSION}")
        sensors = meta.get("sensors")
        if not isinstance(sensors, dict) or not sensors:
            raise FileFormatError(f, "'sensors' must map sensor ids to {type, path}")
        self.name = str(meta.get("name", self.path.name))
        self.origin = meta.get("origin")
        self.sensors: dict[str, SensorStream] = {}
        for sid, s in sensors.items():
            if not isinstance(s, dict) or s.get("type") not in SENSOR_TYPES or "path" not in s:
                raise FileFormatError(f, f"sensor {sid!r}: expected type camera|fls and a path")
            self.sensors[sid] = self._open_sensor(str(sid), s["type"], self.path / s["path"], check_images, s)

    def _open_sensor(self, sid: str, kind: str, d: Path, check_images: bool, entry: dict | None = None) -> SensorStream:
        from .frames import NumberedPngs, open_source

        entry = entry or {}
        if not d.is_dir():
            raise DatasetError(d, f"missing folder of sensor {sid!r}")
        source = open_source(d, entry, self.path / "dataset.yaml")
        if (d / "timestamps.csv").is_file() or "rate" not in entry:
            stamps = read_series(d / "timestamps.csv", ["index", "t"])
        else:  # a frame rate instead of a timestamps table
            n_src = source.count() if not isinstance(source, NumberedPngs) else len(list(d.glob("[0-9]" * 6 + ".png")))
            try:
                rate, start = float(entry["rate"]), float(entry.get("start", 0.0))
            except (TypeError, ValueError):
                raise FileFormatError(self.path / "dataset.yaml", f"sensor {sid!r}: rate and start must be numbers") from None
            if rate <= 0:
                raise FileFormatError(self.path / "dataset.yaml", f"sensor {sid!r}: rate must be > 0 Hz")
            stamps = {"index": np.arange(n_src), "t": start + np.arange(n_src) / rate}
        n = len(stamps["t"])
        if n and not np.array_equal(stamps["index"], np.arange(n)):
            raise FileFormatError(d / "timestamps.csv", "index column must count 0, 1, 2, ...")
        calib = geom = None
        mask = None
        mf = d / ("calibration.yaml" if kind == "camera" else "sonar.yaml")
        m = read_yaml(mf)
        try:
            parsed = (CameraIntrinsics if kind == "camera" else SonarGeometry).from_dict(m)
        except (KeyError, ValueError, TypeError) as e:
            raise FileFormatError(mf, f"bad {'calibration' if kind == 'camera' else 'sonar geometry'} ({e})") from None
        if kind == "camera":
            calib = parsed
            width, height = calib.width, calib.height
            if m.get("static_mask"):
                mask = d / m["static_mask"]
                if not mask.is_file():
                    raise FileFormatError(mf, f"static_mask {m['static_mask']!r} does not exist")
        else:
            geom = parsed
            if geom.n_bins < 2 or np.any(np.diff(geom.ranges) <= 0):
                raise FileFormatError(mf, "ranges must be increasing")
            if geom.n_beams < 2 or np.any(np.diff(geom.bearings) <= 0):
                raise FileFormatError(mf, "bearings must be increasing (column 0 port-most)")
            width, height = geom.n_beams, geom.n_bins
        try:
            T = np.asarray(m.get("T_body_sensor", np.eye(4)), dtype=float).reshape(4, 4)
        except (ValueError, TypeError):
            raise FileFormatError(mf, "T_body_sensor must be a 4x4 matrix") from None
        stream = SensorStream(sid, kind, d, stamps["t"], m, width, height, calib, geom, T, mask, source)
        if not isinstance(source, NumberedPngs):
            if source.kind == "images" and source.count() != n:
                raise FileFormatError(d / "timestamps.csv", f"{n} stamps for {source.count()} images matching {entry['images']!r}")
            return stream  # a video's frames are checked as they are decoded
        if check_images:
            for i in range(n):
                p = stream.frame_path(i)
                if not p.is_file():
                    raise DatasetError(p, f"missing frame {i} of {n} listed in timestamps.csv")
                w, h, _, _ = png_size(p)
                if (w, h) != (width, height):
                    raise FileFormatError(p, f"image is {w}x{h}, expected {width}x{height} from {mf.name}")
        return stream

    # --- optional parts ---------------------------------------------------------------------------
    def nav(self, name: str) -> dict[str, np.ndarray] | None:
        p = self.path / "nav" / f"{name}.csv"
        if not p.exists():
            return None
        return read_series(p, ["t", NAV_FILES.get(name, name)])

    @property
    def nav_files(self) -> list[str]:
        d = self.path / "nav"
        return sorted(p.stem for p in d.glob("*.csv")) if d.is_dir() else []

    @property
    def has_truth(self) -> bool:
        return (self.path / "truth" / "poses.tum").is_file()

    def truth_poses(self) -> Trajectory:
        return read_tum(self.path / "truth" / "poses.tum")

    def truth_labels(self) -> tuple[list[str], list[list[str]]] | None:
        p = self.path / "truth" / "labels.csv"
        return read_csv(p) if p.is_file() else None

    def truth_anomalies(self) -> dict | None:
        import json

        p = self.path / "truth" / "anomalies.geojson"
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise FileFormatError(p, f"not valid JSON ({e.msg} at line {e.lineno})") from None

    def truth_world(self) -> dict | None:
        p = self.path / "truth" / "world.yaml"
        return read_yaml(p) if p.is_file() else None

    def summary(self) -> dict:
        """What the dataset holds, for ``icenav info``."""
        out = {"name": self.name, "path": str(self.path), "sensors": [], "nav": {}, "truth": {}}
        t_all = []
        for s in self.sensors.values():
            t_all += [s.stamps[0], s.stamps[-1]] if len(s) else []
            out["sensors"].append({
                "id": s.id, "type": s.type, "frames": len(s), "rate_hz": round(s.rate, 3),
                "size": f"{s.width}x{s.height}",
                "start": float(s.stamps[0]) if len(s) else None,
                "duration": float(s.stamps[-1] - s.stamps[0]) if len(s) > 1 else 0.0,
            })
        for name in self.nav_files:
            d = self.nav(name)
            if d is not None:
                n = len(d["t"])
                out["nav"][name] = {"samples": n, "rate_hz": round(float(1 / np.median(np.diff(d["t"]))), 3) if n > 1 else 0.0}
        out["duration"] = float(max(t_all) - min(t_all)) if t_all else 0.0
        if self.has_truth:
            out["truth"]["poses"] = len(self.truth_poses())
            a = self.truth_anomalies()
            if a is not None:
                out["truth"]["anomalies"] = len(a.get("features", []))
            lab = self.truth_labels()
            if lab is not None:
                out["truth"]["labels"] = len(lab[1])
        return out
