"""Small file primitives: atomic writes (temp name + rename) and cheap image header reads."""

from __future__ import annotations

import os
import shutil
import struct
from pathlib import Path

import cv2
import numpy as np
import yaml

from ..core.errors import DatasetError, FileFormatError


class StagedFolder:
    """A folder built under ``<name>.partial-<pid>`` and renamed into place by :meth:`commit`, so an
    interrupted writer never leaves a folder that looks complete."""

    def __init__(self, path: str | Path, overwrite: bool = False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise DatasetError(self.path, "already exists (use --force to replace it)")
        parent = self.path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise DatasetError(parent, f"cannot create output folder ({e.strerror})") from None
        if not os.access(parent, os.W_OK):
            raise DatasetError(parent, "output folder is not writable")
        self.tmp = parent / f"{self.path.name}.partial-{os.getpid()}"
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        try:
            self.tmp.mkdir()
        except OSError as e:
            raise DatasetError(parent, f"output folder is not writable ({e.strerror})") from None

    def commit(self) -> Path:
        if self.path.exists():
            shutil.rmtree(self.path)
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write to ``path.tmp-<pid>`` then rename, so a crash never leaves a half-written file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def plain(obj):
    """numpy scalars and arrays (recursively) as plain Python values, for YAML and JSON."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def write_yaml(path: str | Path, data) -> None:
    atomic_write_text(path, yaml.safe_dump(plain(data), sort_keys=False, default_flow_style=None, width=120))


def read_yaml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "missing file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise FileFormatError(path, f"unreadable YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise FileFormatError(path, "expected a YAML mapping")
    return data


#: lossless PNG for noisy sensor frames: each row differenced from its left neighbour (the "sub"
#: filter) and Huffman-coded without the LZ77 match search, which finds little in noise.  On a 640x480
#: camera frame: 20-30 ms to encode, 550 kB, against 42-66 ms and 600 kB with zlib level 1's defaults;
#: ~25 % faster to decode.  Measured with OpenCV 5.1 on the 2-core machine (2026-12-18).
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
              cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]


def write_png(path: str | Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image, PNG_PARAMS)
    if not ok:  # pragma: no cover - cv2 fails only on unsupported dtypes
        raise FileFormatError(path, "could not encode PNG")
    atomic_write_bytes(path, buf.tobytes())


def read_bytes(path: str | Path, n: int | None = None) -> bytes:
    """The first ``n`` bytes of a file (all when None); a one-line error naming it when unreadable."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return f.read() if n is None else f.read(n)
    except OSError as e:
        raise FileFormatError(path, f"unreadable ({e.strerror})") from None


def png_size(path: str | Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, channels) from a PNG header, without decoding the image."""
    path = Path(path)
    head = read_bytes(path, 26)
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise FileFormatError(path, "not a PNG file")
    w, h = struct.unpack(">II", head[16:24])
    depth, colour = head[24], head[25]
    channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(colour, 0)
    return int(w), int(h), int(depth), channels


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise FileFormatError(path, "missing or unreadable image")
    return img


class StreamedFile:
    """A result written as it is produced: to ``<final>.partial``, renamed to ``final`` by ``close()``,
    so a file that looks whole is whole, and a crash keeps the rows already written.  ``writerow`` writes
    one CSV row, ``write`` raw text.  It pickles as (path, byte offset): unpickling reopens the partial
    file cut back to that offset, so a run resumed from a checkpoint continues the same file."""

    def __init__(self, final: str | Path, header: list[str] | None = None):
        self.final = Path(final)
        self.part = self.final.with_name(self.final.name + ".partial")
        self.final.parent.mkdir(parents=True, exist_ok=True)
        self._open("w")
        if header is not None:
            self.writerow(header)

    def _open(self, mode: str) -> None:
        import csv

        self._fh = open(self.part, mode, newline="")
        self._w = csv.writer(self._fh, lineterminator="\n")

    def writerow(self, row) -> None:
        self._w.writerow(row)

    def write(self, text: str) -> None:
        self._fh.write(text)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> Path:
        self._fh.close()
        os.replace(self.part, self.final)
        return self.final

    def __getstate__(self):
        self._fh.flush()
        return {"final": self.final, "part": self.part, "offset": self._fh.tell()}

    def __setstate__(self, st):
        self.final, self.part = st["final"], st["part"]
        size = self.part.stat().st_size if self.part.is_file() else None
        if size is None or size < st["offset"]:  # r+ would fail, truncate would pad with zero bytes
            have = "missing" if size is None else f"{size} bytes"
            raise DatasetError(self.part, f"{have}, the checkpoint says {st['offset']} were written: "
                                          "run again without --resume")
        self._open("r+")
        self._fh.truncate(st["offset"])
        self._fh.seek(st["offset"])
