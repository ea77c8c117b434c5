"""Vendor sonar recordings: Sound Metrics ARIS (``.aris``) and Blueprint Oculus raw pings.

Both become a :class:`SonarRecording` in icenav's conventions: polar uint8 frames with rows = range
bins (row 0 nearest) and columns = beams (column 0 port-most), explicit range and bearing tables, and
timestamps in seconds.  Layouts follow the vendors' published definitions:

- ARIS: a 1024-byte file header, then per frame a 1024-byte frame header and ``beams x samples``
  bytes, sample-major.  Beam count comes from the ping mode; ranges from ``SampleStartDelay``,
  ``SamplePeriod``, ``SoundSpeed`` and ``SamplesPerBeam`` (Sound Metrics, aris-file-sdk,
  docs/understanding-aris-data.md).  ARIS numbers beams right to left, so columns are reversed.
  The telephoto-lens 48-beam bearing table is the SDK's measured composite (beam-width-metrics,
  MIT licence); other lens/beam combinations fall back to uniform spacing over the nominal field of
  view, and the geometry says so (``bearing_table: uniform-approximation``).
- Oculus: a stream of messages, each a 16-byte header (id 0x4f53) and a payload; simple ping results
  (message 0x23, version 0) carry range resolution, range and beam counts, an int16 bearing table in
  0.01 deg and the image at ``imageOffset``.  The ping time field's unit is not documented, so frames
  are stamped at a nominal rate (``rate``) from their ping ids.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import FileFormatError
from ..sonar.geometry import SonarGeometry
from .files import read_bytes

ARIS_SIGNATURE = 0x05464444
ARIS_HEADER = 1024

#: byte offsets of the ARIS frame-header fields used here (from the SDK's FrameHeader definition)
_ARIS_FRAME_FIELDS = {
    "FrameIndex": (0, "<I"), "FrameTime": (4, "<Q"), "Version": (12, "<I"),
    "WindowStart": (52, "<f"), "WindowLength": (56, "<f"),
    "Depth": (128, "<f"), "Altitude": (132, "<f"), "Pitch": (136, "<f"), "Roll": (144, "<f"), "Heading": (152, "<f"),
    "CompassHeading": (160, "<f"), "BeamTilt": (196, "<f"), "WaterTemp": (224, "<f"),
    "PingMode": (436, "<I"), "SamplePeriod": (452, "<I"), "FrameRate": (460, "<f"), "SoundSpeed": (464, "<f"),
    "SamplesPerBeam": (468, "<I"), "SampleStartDelay": (476, "<I"), "LargeLens": (480, "<I"),
    "TheSystemType": (484, "<I"), "ReorderedSamples": (516, "<I"),
}
#: Sound Metrics composite beam centres (deg) for the telephoto lens with 48 beams, beam 0 first
#: (beam 0 is the right-most beam); the table is antisymmetric.
_ARIS_TELEPHOTO_48 = (
    -6.742, -6.473, -6.204, -5.934, -5.665, -5.396, -5.126, -4.839, -4.552, -4.265, -3.978, -3.690,
    -3.403, -3.116, -2.829, -2.541, -2.254, -1.967, -1.680, -1.374, -1.069, -0.764, -0.459, -0.154,
    0.154, 0.459, 0.764, 1.069, 1.374, 1.680, 1.967, 2.254, 2.541, 2.829, 3.116, 3.403, 3.690, 3.978,
    4.265, 4.552, 4.839, 5.126, 5.396, 5.665, 5.934, 6.204, 6.473, 6.742,
)
#: nominal horizontal fields of view (deg) when no measured table is at hand, by system type
_ARIS_FOV = {0: 28.0, 1: 30.0, 2: 28.0}
_ARIS_SYSTEMS = {0: "ARIS 1800", 1: "ARIS 3000", 2: "ARIS 1200"}


@dataclass
class SonarRecording:
    source: Path
    geometry: SonarGeometry
    frames: np.ndarray  # (n, bins, beams) uint8
    stamps: np.ndarray  # (n,) s
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)


def aris_beams_from_ping_mode(mode: int) -> int:
    for modes, beams in (((1, 2), 48), ((3, 4, 5), 96), ((6, 7, 8), 64), ((9, 10, 11, 12), 128)):
        if mode in modes:
            return beams
    return 0


def _aris_field(buf: bytes, base: int, name: str):
    off, fmt = _ARIS_FRAME_FIELDS[name]
    return struct.unpack_from(fmt, buf, base + off)[0]


def read_aris(path: str | Path) -> SonarRecording:
    path = Path(path)
    data = read_bytes(path)
    if len(data) < 2 * ARIS_HEADER or struct.unpack_from("<I", data, 0)[0] != ARIS_SIGNATURE:
        raise FileFormatError(path, "not an ARIS recording (no DDF_05 signature)")
    f0 = ARIS_HEADER
    mode = _aris_field(data, f0, "PingMode")
    beams = aris_beams_from_ping_mode(mode)
    samples = _aris_field(data, f0, "SamplesPerBeam")
    if beams == 0 or samples == 0:
        raise FileFormatError(path, f"frame 0: unknown ping mode {mode} or no samples ({samples})")
    frame_bytes = ARIS_HEADER + beams * samples
    n = (len(data) - ARIS_HEADER) // frame_bytes
    if n < 1:
        raise FileFormatError(path, "truncated: not one whole frame")
    c = _aris_field(data, f0, "SoundSpeed")
    period = _aris_field(data, f0, "SamplePeriod") * 1e-6
    start = _aris_field(data, f0, "SampleStartDelay") * 1e-6 * c / 2
    ranges = start + np.arange(samples) * period * c / 2
    system = _aris_field(data, f0, "TheSystemType")
    large = _aris_field(data, f0, "LargeLens")
    if large and beams == 48:
        centres = np.asarray(_ARIS_TELEPHOTO_48)
        table = "Sound Metrics telephoto-48 composite"
    else:
        half = _ARIS_FOV.get(system, 28.0) / 2
        centres = np.linspace(-half, half, beams)
        table = "uniform-approximation"
    # ARIS beam 0 is the right-most (starboard) beam at the table's first (negative) angle: icenav's
    # bearing is positive to starboard, so beam k sits at -centre_k, and column j = beam (n - 1 - j)
    bearings = np.radians(-centres[::-1])
    frames = np.empty((n, samples, beams), np.uint8)
    stamps = np.empty(n)
    for k in range(n):
        base = ARIS_HEADER + k * frame_bytes
        if _aris_field(data, base, "Version") != ARIS_SIGNATURE:
            raise FileFormatError(path, f"frame {k}: bad frame header signature")
        if _aris_field(data, base, "SamplesPerBeam") != samples or _aris_field(data, base, "PingMode") != mode:
            raise FileFormatError(path, f"frame {k}: frame size changes within the file (not supported)")
        raw = np.frombuffer(data, np.uint8, beams * samples, base + ARIS_HEADER).reshape(samples, beams)
        frames[k] = raw[:, ::-1]
        stamps[k] = _aris_field(data, base, "FrameTime") * 1e-6
    if n > 1 and np.any(np.diff(stamps) <= 0):
        raise FileFormatError(path, "frame times are not increasing")
    geom = SonarGeometry(ranges=ranges, bearings=bearings, elevation_aperture=np.radians(14.0), tilt=0.0,
                         position=(0.0, 0.0, 0.0), sound_speed=float(c), frequency=3.0e6 if system == 1 else 1.8e6,
                         beam_width=float(np.radians(np.median(np.abs(np.diff(centres))))) * 1.0,
                         extra={"bearing_table": table, "source_format": "aris",
                                "system": _ARIS_SYSTEMS.get(system, f"type {system}")})
    meta = {"ping_mode": mode, "system": _ARIS_SYSTEMS.get(system, str(system)), "large_lens": bool(large),
            "window_start": float(start), "window_length": float(ranges[-1] - ranges[0])}
    return SonarRecording(path, geom, frames, stamps, meta)


OCULUS_ID = 0x4F53
_OCULUS_SIMPLE_PING = 0x23
_OCULUS_BASE = 122  # size of the simple ping result before its bearing table


def read_oculus(path: str | Path, rate: float = 10.0) -> SonarRecording:
    path = Path(path)
    data = read_bytes(path)
    off = 0
    frames, ids, geom, meta = [], [], None, {}
    while off + 16 <= len(data):
        oid, _src, _dst, mid, ver, psize, _sp = struct.unpack_from("<HHHHHIH", data, off)
        if oid != OCULUS_ID:
            raise FileFormatError(path, f"byte {off}: no Oculus message header (id 0x{oid:04x}, expected 0x4f53)")
        end = off + 16 + psize
        if end > len(data):
            raise FileFormatError(path, f"byte {off}: message truncated ({len(data) - off - 16} of {psize} bytes)")
        if mid == _OCULUS_SIMPLE_PING:
            if ver != 0:
                raise FileFormatError(path, f"byte {off}: simple ping result version {ver} is not supported (only 0)")
            ping_id, = struct.unpack_from("<I", data, off + 53)
            freq, = struct.unpack_from("<d", data, off + 61)
            sos, = struct.unpack_from("<d", data, off + 85)
            size_code = data[off + 97]
            rres, = struct.unpack_from("<d", data, off + 98)
            nr, nb = struct.unpack_from("<HH", data, off + 106)
            img_off, img_size = struct.unpack_from("<II", data, off + 110)
            if size_code != 0:
                raise FileFormatError(path, f"ping {ping_id}: {8 * (size_code + 1)}-bit samples are not supported (only 8)")
            if img_size < nr * nb or off + img_off + nr * nb > end:
                raise FileFormatError(path, f"ping {ping_id}: image of {img_size} bytes does not hold {nr}x{nb}")
            bearings = np.radians(np.frombuffer(data, "<i2", nb, off + _OCULUS_BASE) / 100.0)
            stride = img_size // nr
            img = np.frombuffer(data, np.uint8, stride * nr, off + img_off).reshape(nr, stride)[:, stride - nb:]
            if geom is None:
                if np.any(np.diff(bearings) <= 0):
                    raise FileFormatError(path, f"ping {ping_id}: bearings are not increasing")
                geom = SonarGeometry(ranges=(np.arange(nr) + 0.5) * rres, bearings=bearings,
                                     elevation_aperture=np.radians(20.0 if freq > 1e6 else 12.0), tilt=0.0,
                                     position=(0.0, 0.0, 0.0), sound_speed=float(sos), frequency=float(freq),
                                     beam_width=float(np.median(np.diff(bearings))) * 2,
                                     extra={"source_format": "oculus", "bearing_table": "from the pings"})
                meta = {"frequency": float(freq), "range_resolution": float(rres)}
            elif img.shape != (geom.n_bins, geom.n_beams):
                raise FileFormatError(path, f"ping {ping_id}: image size changes within the file (not supported)")
            frames.append(img.copy())
            ids.append(ping_id)
        off = end
    if off != len(data):
        raise FileFormatError(path, f"{len(data) - off} trailing bytes after the last message")
    if not frames:
        raise FileFormatError(path, "no simple ping results in the file")
    ids = np.asarray(ids, dtype=float)
    return SonarRecording(path, geom, np.stack(frames), (ids - ids[0]) / rate, {**meta, "ping_ids": ids.astype(int).tolist(),
                                                                               "timestamps": f"ping id / {rate} Hz (nominal)"})


def read_sonar_file(path: str | Path, rate: float = 10.0) -> SonarRecording:
    """ARIS or Oculus recording, told apart by content (not by extension)."""
    path = Path(path)
    head = read_bytes(path, 4)
    if len(head) == 4 and struct.unpack("<I", head)[0] == ARIS_SIGNATURE:
        return read_aris(path)
    if len(head) >= 2 and struct.unpack("<H", head[:2])[0] == OCULUS_ID:
        return read_oculus(path, rate)
    raise FileFormatError(path, "neither an ARIS recording nor Oculus raw pings")


def import_recording(rec: SonarRecording, out: str | Path, sensor_id: str = "fls", overwrite: bool = False,
                     altitude: float | None = None) -> Path:
    """Write a recording as an icenav dataset folder (one fls sensor; nav/altitude.csv when given)."""
    from .dataset import DatasetWriter

    w = DatasetWriter(out, overwrite=overwrite)
    try:
        meta = rec.geometry.to_dict()
        meta["source"] = rec.source.name
        meta.update({k: v for k, v in rec.meta.items() if k != "ping_ids"})
        w.add_sensor(sensor_id, "fls", "sonar.yaml", meta)
        t = rec.stamps - rec.stamps[0]
        for k in range(len(rec)):
            w.add_frame(sensor_id, float(t[k]), rec.frames[k])
        if altitude is not None:
            w.write_nav("altitude", ["t", "altitude"], [[float(t[0]), altitude], [float(t[-1]) + 1e-3, altitude]])
        return w.commit(rec.source.stem, None, {"generator": f"icenav import-sonar {rec.source.name}",
                                                "time_origin": float(rec.stamps[0])})
    except BaseException:
        w.abort()
        raise
