"""ROS 1 and ROS 2 bags (through rosbags; ``pip install 'icenav[ros]'``) -> an icenav dataset folder.

Camera topics: ``sensor_msgs/Image`` (mono8, mono16, bgr8, rgb8, bgra8, rgba8) and
``sensor_msgs/CompressedImage`` (JPEG/PNG); the calibration comes from a ``sensor_msgs/CameraInfo``
topic (plumb_bob / rational_polynomial -> radtan, equidistant -> fisheye) or a calibration YAML.
Sonar topics: ``marine_acoustic_msgs/ProjectedSonarImage`` (beams in the sonar's Y-Z plane, Z forward,
X up, so Y is starboard: bearing = atan2(y, z)) and ``acoustic_msgs/SonarImage`` (explicit azimuths,
positive to starboard).  In both the intensities are an image with one row per range bin (the beam
index runs fastest).  Columns are sorted so column 0 is port-most, as icenav's convention wants.

Message definitions that the bag does not carry (ROS 2 sqlite bags before Iron) are registered from
the packages' published field lists below.  Frames are stamped with their header stamp (the bag's
receive time where a header stamp is zero), relative to the first frame of any stream.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..core.errors import DatasetError, FileFormatError, IcenavError

#: field lists of the sonar messages (marine_acoustic_msgs, hydrographic_msgs/acoustic_msgs)
MSG_DEFINITIONS = {
    "marine_acoustic_msgs/msg/PingInfo": "float32 frequency\nfloat32 sound_speed\nfloat32[] tx_beamwidths\nfloat32[] rx_beamwidths\n",
    "marine_acoustic_msgs/msg/SonarImageData": "bool is_bigendian\nuint32 dtype\nuint32 beam_count\nuint8[] data\n",
    "marine_acoustic_msgs/msg/ProjectedSonarImage": (
        "std_msgs/Header header\nmarine_acoustic_msgs/PingInfo ping_info\ngeometry_msgs/Vector3[] beam_directions\n"
        "float32[] ranges\nmarine_acoustic_msgs/SonarImageData image\n"),
    "acoustic_msgs/msg/SonarImage": (
        "std_msgs/Header header\nfloat32 frequency\nfloat32 sound_speed\nfloat32 azimuth_beamwidth\n"
        "float32 elevation_beamwidth\nfloat32[] azimuth_angles\nfloat32[] elevation_angles\nfloat32[] ranges\n"
        "bool is_bigendian\nuint8 data_size\nuint8[] intensities\n"),
}
CAMERA_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
SONAR_TYPES = ("marine_acoustic_msgs/msg/ProjectedSonarImage", "acoustic_msgs/msg/SonarImage")
#: SonarImageData dtype codes -> numpy
_SONAR_DTYPES = {0: "u1", 1: "i1", 2: "u2", 3: "i2", 4: "u4", 5: "i4", 6: "u8", 7: "i8", 8: "f4", 9: "f8"}


class MissingExtraError(IcenavError):
    """An optional dependency is not installed; the message gives the install command."""


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise MissingExtraError("reading ROS bags needs rosbags: pip install 'icenav[ros]'") from None
    return AnyReader, Stores, get_types_from_msg, get_typestore


def typestore():
    """ROS 2 Humble's types plus the sonar messages above."""
    _, Stores, get_types_from_msg, get_typestore = _rosbags()
    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def _normalise(msgtype: str) -> str:
    """ROS 1 names have no ``/msg/``."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


class Bag:
    """An open bag: ``topics`` {topic: message type}, ``messages(topic)`` -> (t_ns, message)."""

    def __init__(self, path: str | Path):
        AnyReader, *_ = _rosbags()
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(self.path, "no such bag")
        try:
            self.reader = AnyReader([self.path], default_typestore=typestore())
            self.reader.open()
        except Exception as e:  # rosbags raises its own reader errors for damaged or foreign files
            raise FileFormatError(self.path, f"not a readable ROS 1 or ROS 2 bag ({type(e).__name__}: {e})") from None
        self.topics = {c.topic: _normalise(c.msgtype) for c in self.reader.connections}

    def close(self) -> None:
        self.reader.close()

    def require(self, topic: str | None, kinds: tuple[str, ...], what: str) -> str | None:
        """The topic to read for ``what``: the one given (checked), else the only one of ``kinds``."""
        have = ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())) or "none"
        if topic is not None:
            if topic not in self.topics:
                raise DatasetError(self.path, f"no topic {topic}; the bag has: {have}")
            if self.topics[topic] not in kinds:
                raise DatasetError(self.path, f"topic {topic} is {self.topics[topic]}, not a {what} ({', '.join(kinds)})")
            return topic
        found = [t for t, m in self.topics.items() if m in kinds]
        if len(found) > 1:
            raise DatasetError(self.path, f"several {what} topics ({', '.join(found)}): choose one")
        return found[0] if found else None

    def messages(self, topic: str):
        conns = [c for c in self.reader.connections if c.topic == topic]
        for conn, t_ns, raw in self.reader.messages(connections=conns):
            yield t_ns, self.reader.deserialize(raw, conn.msgtype)


def stamp_of(msg, t_ns: int) -> float:
    st = msg.header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))
    return (ns if ns > 0 else int(t_ns)) * 1e-9


def image_of(msg, msgtype: str) -> np.ndarray:
    """An Image or CompressedImage message as a uint8 gray or BGR array."""
    if msgtype.endswith("CompressedImage"):
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"compressed image ({msg.format}) does not decode")
        return img
    enc = msg.encoding.lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    if enc in ("mono8", "8uc1"):
        return buf.reshape(h, step)[:, :w].copy()
    if enc in ("mono16", "16uc1"):
        a = buf.reshape(h, step).view(">u2" if msg.is_bigendian else "<u2")[:, :w]
        return cv2.convertScaleAbs(a, alpha=255.0 / max(float(a.max()), 1.0))
    if enc in ("bgr8", "rgb8", "bgra8", "rgba8"):
        c = 4 if enc.endswith("a8") else 3
        a = buf.reshape(h, step)[:, : w * c].reshape(h, w, c)
        code = {"bgr8": None, "rgb8": cv2.COLOR_RGB2BGR, "bgra8": cv2.COLOR_BGRA2BGR, "rgba8": cv2.COLOR_RGBA2BGR}[enc]
        return a.copy() if code is None else cv2.cvtColor(a, code)
    raise ValueError(f"image encoding {msg.encoding!r} is not supported (mono8, mono16, bgr8, rgb8, bgra8, rgba8)")


def intrinsics_of_camera_info(msg):
    """CameraInfo -> CameraIntrinsics."""
    from ..core.lens import CameraIntrinsics

    K = np.asarray(msg.k, float).reshape(3, 3)
    model = {"plumb_bob": "radtan", "rational_polynomial": "radtan", "equidistant": "fisheye"}.get(msg.distortion_model)
    if model is None:
        raise ValueError(f"distortion model {msg.distortion_model!r} (expected plumb_bob, rational_polynomial, equidistant)")
    d = list(np.asarray(msg.d, float))
    d = (d + [0.0] * 5)[:5] if model == "radtan" else (d + [0.0] * 4)[:4]
    return CameraIntrinsics.from_dict({"width": int(msg.width), "height": int(msg.height), "K": K.tolist(),
                                       "distortion_model": model, "distortion": d})


def sonar_frame_of(msg, msgtype: str):
    """(ranges, bearings sorted port to starboard, uint8-or-float polar image rows=ranges, extra)."""
    ranges = np.asarray(msg.ranges, float)
    if msgtype.endswith("ProjectedSonarImage"):
        dirs = np.array([[v.x, v.y, v.z] for v in msg.beam_directions], float).reshape(-1, 3)
        bearings = np.arctan2(dirs[:, 1], dirs[:, 2])
        im = msg.image
        dt = np.dtype(_SONAR_DTYPES.get(int(im.dtype), "u1")).newbyteorder(">" if im.is_bigendian else "<")
        beams = int(im.beam_count) or len(bearings)
        data = np.frombuffer(bytes(im.data), dt)
        extra = {"sound_speed": float(msg.ping_info.sound_speed), "frequency": float(msg.ping_info.frequency)}
    else:
        bearings = np.asarray(msg.azimuth_angles, float)
        size = int(msg.data_size) or 1
        dt = np.dtype({1: "u1", 2: "u2", 4: "u4"}.get(size, "u1")).newbyteorder(">" if msg.is_bigendian else "<")
        beams = len(bearings)
        data = np.frombuffer(bytes(msg.intensities), dt)
        extra = {"sound_speed": float(msg.sound_speed), "frequency": float(msg.frequency),
                 "elevation_aperture": float(msg.elevation_beamwidth)}
    if beams != len(bearings) or len(ranges) * beams != data.size:
        raise ValueError(f"{data.size} samples for {len(ranges)} ranges x {beams} beams ({len(bearings)} directions)")
    img = data.reshape(len(ranges), beams)
    order = np.argsort(bearings, kind="stable")
    return ranges, bearings[order], img[:, order], extra


def _to_uint8(img: np.ndarray, scale: float | None) -> tuple[np.ndarray, float]:
    if img.dtype == np.uint8:
        return img, 1.0
    s = scale if scale is not None else 255.0 / max(float(np.percentile(img, 99.9)), 1e-9)
    return np.clip(img.astype(np.float64) * s, 0, 255).astype(np.uint8), s


def import_bag(bag_path: str | Path, out: str | Path, camera_topic: str | None = None, sonar_topic: str | None = None,
               camera_info_topic: str | None = None, calibration: str | Path | None = None, mount: str = "up",
               sonar_tilt_deg: float = 30.0, altitude: float | None = None, overwrite: bool = False,
               progress=None) -> Path:
    from ..core.geometry import rotation_body_camera
    from ..sonar.geometry import SonarGeometry
    from .dataset import DatasetWriter
    from .files import read_yaml
    from .import_frames import MOUNTS

    bag = Bag(bag_path)
    try:
        cam_t = bag.require(camera_topic, CAMERA_TYPES, "camera image")
        son_t = bag.require(sonar_topic, SONAR_TYPES, "sonar image")
        if cam_t is None and son_t is None:
            have = ", ".join(f"{t} ({m})" for t, m in sorted(bag.topics.items())) or "none"
            raise DatasetError(bag.path, f"no camera ({', '.join(CAMERA_TYPES)}) or sonar ({', '.join(SONAR_TYPES)}) "
                                         f"topic; the bag has: {have}")
        K = None
        if cam_t is not None:
            if calibration is not None:
                from ..core.lens import CameraIntrinsics

                K = CameraIntrinsics.from_dict(read_yaml(Path(calibration)))
            else:
                info_t = bag.require(camera_info_topic, ("sensor_msgs/msg/CameraInfo",), "camera info")
                if info_t is None:
                    raise DatasetError(bag.path, f"no sensor_msgs/CameraInfo topic for {cam_t}: give --calibration")
                _, info = next(bag.messages(info_t))
                try:
                    K = intrinsics_of_camera_info(info)
                except ValueError as e:
                    raise FileFormatError(bag.path, f"{info_t}: {e}") from None
        frames: list[tuple[float, str, int, np.ndarray]] = []  # (t, kind, n-th message, image)
        skipped: dict[str, int] = {}
        geom = None
        scale = None
        for kind, topic in (("camera", cam_t), ("fls", son_t)):
            if topic is None:
                continue
            mt = bag.topics[topic]
            for n, (t_ns, msg) in enumerate(bag.messages(topic)):
                try:
                    if kind == "camera":
                        img = image_of(msg, mt)
                        if img.shape[:2] != (K.height, K.width):
                            raise ValueError(f"{img.shape[1]}x{img.shape[0]}, the calibration is {K.width}x{K.height}")
                    else:
                        ranges, bearings, img, extra = sonar_frame_of(msg, mt)
                        if geom is None:
                            geom = SonarGeometry(ranges=ranges, bearings=bearings, tilt=np.radians(sonar_tilt_deg),
                                                 sound_speed=extra.get("sound_speed") or 1500.0,
                                                 frequency=extra.get("frequency") or 900e3,
                                                 elevation_aperture=extra.get("elevation_aperture") or np.radians(20.0),
                                                 extra={"source_topic": topic, "source_type": mt})
                        elif img.shape != (geom.n_bins, geom.n_beams) or not np.allclose(ranges, geom.ranges):
                            raise ValueError("the range or beam table changed (a new range setting): not one geometry")
                        img, scale = _to_uint8(img, scale)
                except ValueError as e:
                    key = f"{topic}: {e}"
                    skipped[key] = skipped.get(key, 0) + 1
                    continue
                frames.append((stamp_of(msg, t_ns), kind, n, img))
                if progress and len(frames) % 50 == 0:
                    progress(len(frames), None)
    finally:
        bag.close()
    if not frames:
        raise DatasetError(Path(bag_path), "no usable frames: " + "; ".join(f"{k} ({v})" for k, v in skipped.items()))
    t0 = min(f[0] for f in frames)
    w = DatasetWriter(out, overwrite=overwrite)
    try:
        if cam_t is not None:
            meta = K.to_dict()
            T = np.eye(4)
            T[:3, :3] = rotation_body_camera(np.radians(MOUNTS.get(mount, 90.0)))
            meta.update({"T_body_sensor": T.tolist(), "source_topic": cam_t})
            w.add_sensor("cam_up" if mount == "up" else "cam_fwd", "camera", "calibration.yaml", meta)
        if geom is not None:
            w.add_sensor("fls", "fls", "sonar.yaml", {**geom.to_dict(), "intensity_scale": scale or 1.0})
        cam_id = "cam_up" if mount == "up" else "cam_fwd"
        last: dict[str, float] = {}
        for t, kind, _, img in sorted(frames, key=lambda f: (f[1], f[0])):
            sid = cam_id if kind == "camera" else "fls"
            if sid in last and t <= last[sid]:
                skipped[f"{sid}: stamp not after the previous one"] = skipped.get(f"{sid}: stamp not after the previous one", 0) + 1
                continue
            w.add_frame(sid, t - t0, img)
            last[sid] = t
        if altitude is not None:
            t_end = max(f[0] for f in frames) - t0
            w.write_nav("altitude", ["t", "altitude"], [[0.0, altitude], [t_end + 1e-3, altitude]])
        return w.commit(Path(bag_path).stem, None, {"generator": f"icenav import-bag {Path(bag_path).name}",
                                                    "time_origin": t0, "skipped": skipped})
    except BaseException:
        w.abort()
        raise
