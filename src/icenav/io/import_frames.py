"""``icenav import-frames``: a folder of images or a video file (with a calibration, and a timestamps
file or a frame rate) -> a dataset folder whose camera reads the frames where they are (nothing is
copied; the dataset's ``dataset.yaml`` names the source, see ``io.frames``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import DatasetError, FileFormatError
from ..core.geometry import rotation_body_camera
from ..core.lens import CameraIntrinsics
from .files import StagedFolder, read_yaml, write_yaml
from .frames import IMAGE_SUFFIXES, ImageList, VideoFrames
from .tables import read_csv, write_csv

MOUNTS = {"up": 90.0, "fwd": 0.0}


def read_timestamps(path: Path) -> np.ndarray:
    """Seconds per frame: a CSV with a ``t`` column (``index,t`` as icenav writes it), or one number a line."""
    path = Path(path)
    try:
        header, rows = read_csv(path)
    except DatasetError:
        raise
    try:
        if "t" in header:
            k = header.index("t")
            t = np.array([float(r[k]) for r in rows])
        else:  # no header: the first line is a stamp too
            t = np.array([float(header[0])] + [float(r[0]) for r in rows])
    except (ValueError, IndexError):
        raise FileFormatError(path, "expected a 't' column of seconds, or one number per line") from None
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise FileFormatError(path, f"stamps must increase (line {int(np.argmin(np.diff(t) > 0)) + 3})")
    return t


def import_frames(source: str | Path, out: str | Path, calibration: str | Path, sensor_id: str = "cam_up",
                  mount: str = "up", tilt_deg: float | None = None, rate: float | None = None,
                  timestamps: str | Path | None = None, start: float = 0.0, altitude: float | None = None,
                  overwrite: bool = False) -> Path:
    source, calibration = Path(source).resolve(), Path(calibration)
    cal = read_yaml(calibration)
    try:
        K = CameraIntrinsics.from_dict(cal)
    except (KeyError, ValueError, TypeError) as e:
        raise FileFormatError(calibration, f"not a camera calibration ({e})") from None
    if source.is_dir():
        src = ImageList(source, "*")
        if not src.files:
            raise DatasetError(source, f"no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        entry = {"images": str(source / "*")}
        n, first = len(src.files), src.read(0)
    elif source.is_file():
        src = VideoFrames(source)
        entry = {"video": str(source)}
        n, first = src.count(), src.read(0)
        if rate is None and timestamps is None:
            if src.fps <= 0:
                raise FileFormatError(source, "the video gives no frame rate: pass --rate or --timestamps")
            rate = src.fps
    else:
        raise DatasetError(source, "no such folder or video file")
    if first.shape[:2] != (K.height, K.width):
        raise FileFormatError(source, f"frames are {first.shape[1]}x{first.shape[0]}, the calibration "
                                      f"{calibration.name} is for {K.width}x{K.height}")
    if timestamps is not None:
        t = read_timestamps(Path(timestamps))
        if entry.get("images") and len(t) != n:
            raise FileFormatError(Path(timestamps), f"{len(t)} stamps for {n} images in {source}")
    elif rate is not None:
        if rate <= 0:
            raise FileFormatError(Path("--rate"), "must be > 0 Hz")
        t = start + np.arange(n) / rate
    else:
        raise DatasetError(source, "pass --rate HZ or --timestamps FILE for an image folder")
    meta = K.to_dict()
    if "T_body_sensor" in cal:
        meta["T_body_sensor"] = cal["T_body_sensor"]
    else:
        if mount not in MOUNTS:
            raise FileFormatError(Path("--mount"), f"{mount!r}: expected up or fwd")
        tilt = np.radians(MOUNTS[mount] if tilt_deg is None else tilt_deg)
        T = np.eye(4)
        T[:3, :3] = rotation_body_camera(tilt)
        meta["T_body_sensor"] = T.tolist()
        meta["tilt"] = float(tilt)
    meta["source"] = str(source)
    stage = StagedFolder(out, overwrite)
    try:
        d = stage.tmp / sensor_id
        d.mkdir()
        write_yaml(d / "calibration.yaml", meta)
        write_csv(d / "timestamps.csv", ["index", "t"], ([i, f"{v:.9f}"] for i, v in enumerate(t)))
        if altitude is not None:
            (stage.tmp / "nav").mkdir()
            write_csv(stage.tmp / "nav" / "altitude.csv", ["t", "altitude"], [[t[0], altitude], [t[-1] + 1e-3, altitude]])
        write_yaml(stage.tmp / "dataset.yaml", {"schema_version": 1, "name": source.stem,
                                                "sensors": {sensor_id: {"type": "camera", "path": sensor_id, **entry}},
                                                "generator": f"icenav import-frames {source.name}"})
        return stage.commit()
    except BaseException:
        stage.abort()
        raise
