"""Where a sensor's frames come from: numbered PNGs (the dataset format's own), a folder of images
with any names, or a video file.  ``read(i)`` gives frame ``i`` or raises ``FileFormatError`` naming
the file and the frame, so the pipeline turns it into a rejected frame and goes on.

A ``dataset.yaml`` sensor entry picks the source (paths relative to the sensor folder, or absolute)::

    cam_up: {type: camera, path: cam_up}                              # 000000.png, 000001.png ...
    cam_up: {type: camera, path: cam_up, images: "frames/*.jpg"}     # sorted by name
    cam_up: {type: camera, path: cam_up, video: /data/dive42.mp4}    # decoded by OpenCV's FFmpeg

Timestamps come from the sensor folder's ``timestamps.csv``; without one, an entry may give ``rate``
(Hz) and ``start`` (s, default 0) and the frames are stamped ``start + i / rate``.
"""

from __future__ import annotations

import glob
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import FileFormatError
from .files import read_image

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


class NumberedPngs:
    kind = "png"

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def path(self, i: int) -> Path:
        return self.folder / f"{i:06d}.png"

    def count(self) -> int | None:
        return None  # the timestamps table says how many

    def read(self, i: int) -> np.ndarray:
        return read_image(self.path(i))


class ImageList:
    kind = "images"

    def __init__(self, folder: Path, pattern: str):
        self.pattern = pattern
        pat = pattern if Path(pattern).is_absolute() else str(Path(folder) / pattern)
        self.files = sorted(Path(p) for p in glob.glob(pat) if Path(p).suffix.lower() in IMAGE_SUFFIXES)

    def path(self, i: int) -> Path:
        return self.files[i]

    def count(self) -> int:
        return len(self.files)

    def read(self, i: int) -> np.ndarray:
        if not 0 <= i < len(self.files):
            raise FileFormatError(Path(self.pattern), f"frame {i}: only {len(self.files)} images match")
        return read_image(self.files[i])


class VideoFrames:
    """Sequential decoding with a cursor (seeking only when asked out of order); a frame past the
    decodable end (a truncated file) is an error for that frame, not for the run."""

    kind = "video"

    def __init__(self, path: Path):
        self.file = Path(path)
        if not self.file.is_file():
            raise FileFormatError(self.file, "video file does not exist")
        self._cap = None
        self._next = 0
        self._ended_at: int | None = None
        cap = self._open()
        self.frames_in_header = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)

    def _open(self):
        cap = cv2.VideoCapture(str(self.file))
        if not cap.isOpened():
            raise FileFormatError(self.file, "cannot be decoded as video (unknown container or codec)")
        self._cap, self._next = cap, 0
        return cap

    def path(self, i: int) -> Path:
        return self.file

    def count(self) -> int:
        return self.frames_in_header

    def read(self, i: int) -> np.ndarray:
        if self._ended_at is not None and i >= self._ended_at:
            raise FileFormatError(self.file, f"frame {i}: the video ends after {self._ended_at} frames (truncated?)")
        if i < self._next:
            self._open()
        if i > self._next + 50:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            self._next = int(self._cap.get(cv2.CAP_PROP_POS_FRAMES))
        while self._next < i:
            if not self._cap.grab():
                self._ended_at = self._next
                raise FileFormatError(self.file, f"frame {i}: the video ends after {self._next} frames (truncated?)")
            self._next += 1
        ok, img = self._cap.read()
        if not ok or img is None:
            self._ended_at = i
            raise FileFormatError(self.file, f"frame {i}: the video ends after {i} frames (truncated?)")
        self._next = i + 1
        return img

    def __getstate__(self):
        st = self.__dict__.copy()
        st["_cap"], st["_next"] = None, 0
        return st

    def __setstate__(self, st):
        self.__dict__.update(st)
        self._open()


def open_source(folder: Path, entry: dict, where: Path):
    """The frame source a ``dataset.yaml`` sensor entry names (``where``: the file, for errors)."""
    if "video" in entry and "images" in entry:
        raise FileFormatError(where, f"sensor folder {folder.name}: give 'video' or 'images', not both")
    if "video" in entry:
        v = Path(str(entry["video"]))
        return VideoFrames(v if v.is_absolute() else folder / v)
    if "images" in entry:
        src = ImageList(folder, str(entry["images"]))
        if not src.files:
            raise FileFormatError(where, f"sensor folder {folder.name}: no images match {entry['images']!r}")
        return src
    return NumberedPngs(folder)
