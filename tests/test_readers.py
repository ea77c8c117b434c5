"""Frames from where users keep them: image folders and video files (timestamps or a frame rate);
a truncated video or an unreadable image is a rejected frame, not a failed run."""

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from icenav.cli import app
from icenav.io.dataset import Dataset
from icenav.io.odometry import read_camera_odometry

runner = CliRunner()


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """A simulated camera's frames as loose JPEGs, a video, their stamps and the calibration."""
    from conftest import tiny_config
    from icenav.sim.mission import simulate

    d = tmp_path_factory.mktemp("readers")
    ds = Dataset(simulate(tiny_config(distance=2.0, camera_rate=5.0, sonar_rate=5.0, seed=5), d / "ds"))
    cam = ds.sensors["cam_up"]
    imgs = [cam.read(i) for i in range(len(cam))]
    folder = d / "jpg"
    folder.mkdir()
    for i, im in enumerate(imgs):
        cv2.imwrite(str(folder / f"img_{i:04d}.jpg"), im, [cv2.IMWRITE_JPEG_QUALITY, 95])
    video = d / "dive.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (cam.width, cam.height))
    assert vw.isOpened()
    for im in imgs:
        vw.write(im)
    vw.release()
    stamps = d / "stamps.csv"
    stamps.write_text("t\n" + "".join(f"{t:.9f}\n" for t in cam.stamps))
    return {"ds": ds, "imgs": imgs, "folder": folder, "video": video, "stamps": stamps,
            "calibration": cam.path / "calibration.yaml", "dir": d}


def test_image_folder_with_timestamps(frames, tmp_path):
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-frames", str(frames["folder"]), "-c", str(frames["calibration"]), "--out", str(out),
                            "--timestamps", str(frames["stamps"])])
    assert r.exit_code == 0, r.output
    s = Dataset(out).sensors["cam_up"]
    assert np.allclose(s.stamps, frames["ds"].sensors["cam_up"].stamps)
    a = s.read(3).astype(int)
    same, other = (np.abs(a - frames["imgs"][k].astype(int)).mean() for k in (3, 1))
    assert same < 5 and same < 0.8 * other, (same, other)  # JPEG of the same noisy frame, not its neighbour
    assert s.T_body_sensor[2, 2] == pytest.approx(frames["ds"].sensors["cam_up"].T_body_sensor[2, 2])


def test_video_with_its_own_rate_runs(frames, tmp_path):
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-frames", str(frames["video"]), "-c", str(frames["calibration"]), "--out", str(out),
                            "--altitude", "2.5"])
    assert r.exit_code == 0, r.output
    s = Dataset(out).sensors["cam_up"]
    n = len(frames["imgs"])
    assert len(s) == n and s.rate == pytest.approx(5.0)
    assert np.abs(s.read(n - 1).astype(int) - frames["imgs"][n - 1].astype(int)).mean() < 6
    assert np.abs(s.read(2).astype(int) - frames["imgs"][2].astype(int)).mean() < 6  # backwards: reopens
    r = runner.invoke(app, ["run", str(out), "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    cam = read_camera_odometry(tmp_path / "run" / "odometry" / "cam_up.csv")
    assert len(cam) == n - 1


def test_truncated_video_rejects_the_missing_frames(frames, tmp_path):
    bad = tmp_path / "cut.avi"
    data = frames["video"].read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-frames", str(bad), "-c", str(frames["calibration"]), "--out", str(out),
                            "--rate", "5", "--altitude", "2.5"])
    assert r.exit_code == 0, r.output
    run = tmp_path / "run"
    r = runner.invoke(app, ["run", str(out), "--out", str(run)])
    assert r.exit_code == 0, r.output
    cam = read_camera_odometry(run / "odometry" / "cam_up.csv")
    cut = [m for m in cam if not m.valid and "video ends" in m.reason]
    assert cut, [m.reason for m in cam]
    assert (run / "mapping" / "frames.csv").is_file()


def test_size_mismatch_and_missing_rate_are_one_line(frames, tmp_path):
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "a.png"), np.zeros((10, 12, 3), np.uint8))
    r = runner.invoke(app, ["import-frames", str(small), "-c", str(frames["calibration"]), "--out", str(tmp_path / "o"),
                            "--rate", "5"])
    assert r.exit_code == 2 and "12x10" in r.output and "\n" not in r.output.strip()
    r = runner.invoke(app, ["import-frames", str(frames["folder"]), "-c", str(frames["calibration"]), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--rate" in r.output


# --- ROS bags ------------------------------------------------------------------------------------

def _ros_messages(ts, frames, sonar_ds):
    """Camera Image + CameraInfo and ProjectedSonarImage messages of the simulated dive."""
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(t):
        return Header(stamp=Time(sec=1_700_000_000 + int(t), nanosec=int(round((t % 1) * 1e9))), frame_id="cam")

    cam = frames["ds"].sensors["cam_up"]
    K = cam.calibration
    out = []
    info = T["sensor_msgs/msg/CameraInfo"](
        header=header(0.0), height=K.height, width=K.width, distortion_model="plumb_bob",
        d=np.array(K.dist, float), k=np.array(K.K, float).ravel(), r=np.eye(3).ravel(),
        p=np.hstack([np.array(K.K, float), np.zeros((3, 1))]).ravel(), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    out.append(("/camera/camera_info", "sensor_msgs/msg/CameraInfo", 0.0, info))
    for t, im in zip(cam.stamps, frames["imgs"]):
        rgb = cv2.cvtColor(im, cv2.COLOR_BGR2RGB)
        out.append(("/camera/image_raw", "sensor_msgs/msg/Image", t, T["sensor_msgs/msg/Image"](
            header=header(t), height=K.height, width=K.width, encoding="rgb8", is_bigendian=0, step=3 * K.width,
            data=rgb.ravel())))
    son = sonar_ds.sensors["fls"]
    g = son.geometry
    V = T["geometry_msgs/msg/Vector3"]
    dirs = [V(x=0.0, y=float(np.sin(b)), z=float(np.cos(b))) for b in g.bearings]
    for i, t in enumerate(son.stamps):
        img = son.read(i)
        msg = T["marine_acoustic_msgs/msg/ProjectedSonarImage"](
            header=header(t), ping_info=T["marine_acoustic_msgs/msg/PingInfo"](
                frequency=900e3, sound_speed=1440.0, tx_beamwidths=np.zeros(0, np.float32), rx_beamwidths=np.zeros(0, np.float32)),
            beam_directions=dirs[::-1],  # as a right-to-left sensor would send them
            ranges=g.ranges.astype(np.float32),
            image=T["marine_acoustic_msgs/msg/SonarImageData"](is_bigendian=False, dtype=0, beam_count=g.n_beams,
                                                                data=np.ascontiguousarray(img[:, ::-1]).ravel()))
        out.append(("/sonar/image", "marine_acoustic_msgs/msg/ProjectedSonarImage", t, msg))
    return out


def _write_ros2_bag(path, messages, ts):
    from rosbags.rosbag2 import Writer

    with Writer(path, version=8) as w:
        conns = {}
        for topic, mt, t, msg in sorted(messages, key=lambda m: m[2]):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=ts)
            w.write(conns[topic], int((1_700_000_000 + t) * 1e9), ts.serialize_cdr(msg, mt))


def test_ros2_bag_imports_camera_and_sonar(frames, tmp_path):
    from icenav.io.rosbag import typestore

    ts = typestore()
    bag = tmp_path / "dive_bag"
    _write_ros2_bag(bag, _ros_messages(ts, frames, frames["ds"]), ts)
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-bag", str(bag), "--out", str(out), "--altitude", "2.5"])
    assert r.exit_code == 0, r.output
    ds = Dataset(out)
    src = frames["ds"]
    cam, son = ds.sensors["cam_up"], ds.sensors["fls"]
    assert len(cam) == len(src.sensors["cam_up"]) and np.array_equal(cam.read(4), frames["imgs"][4])
    assert np.allclose(cam.calibration.K, src.sensors["cam_up"].calibration.K)
    # bearings sorted back to port-first, the image columns with them
    assert np.allclose(son.geometry.bearings, src.sensors["fls"].geometry.bearings, atol=1e-6)
    assert np.array_equal(son.read(3), src.sensors["fls"].read(3))
    assert np.allclose(np.diff(cam.stamps), np.diff(src.sensors["cam_up"].stamps), atol=1e-6)
    r = runner.invoke(app, ["run", str(out), "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output


def test_bag_without_the_topic_lists_its_topics(frames, tmp_path):
    from icenav.io.rosbag import typestore

    ts = typestore()
    bag = tmp_path / "b"
    msgs = [m for m in _ros_messages(ts, frames, frames["ds"]) if m[0] == "/camera/camera_info"]
    _write_ros2_bag(bag, msgs, ts)
    r = runner.invoke(app, ["import-bag", str(bag), "--out", str(tmp_path / "o"), "--sonar-topic", "/oculus/sonar"])
    assert r.exit_code == 2
    line = r.output.strip()
    assert "\n" not in line and "no topic /oculus/sonar" in line and "/camera/camera_info (sensor_msgs/msg/CameraInfo)" in line
    r = runner.invoke(app, ["import-bag", str(bag), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no camera" in r.output and "/camera/camera_info" in r.output


def test_ros1_bag_with_compressed_images_and_sonarimage(frames, tmp_path):
    from rosbags.rosbag1 import Writer

    from icenav.io.rosbag import typestore

    ts = typestore()
    T = ts.types
    cam = frames["ds"].sensors["cam_up"]
    son = frames["ds"].sensors["fls"]
    bag = tmp_path / "dive.bag"
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    with Writer(bag) as w:
        ci = w.add_connection("/cam/compressed", "sensor_msgs/msg/CompressedImage", typestore=ts)
        cs = w.add_connection("/sonar", "acoustic_msgs/msg/SonarImage", typestore=ts)
        msgs = []
        for t, im in zip(cam.stamps, frames["imgs"]):
            ok, png = cv2.imencode(".png", im)
            msgs.append((t, ci, "sensor_msgs/msg/CompressedImage", T["sensor_msgs/msg/CompressedImage"](
                header=Header(stamp=Time(sec=int(100 + t), nanosec=int((t % 1) * 1e9)), frame_id=""), format="png",
                data=png.ravel())))
        g = son.geometry
        for i, t in enumerate(son.stamps):
            msgs.append((t, cs, "acoustic_msgs/msg/SonarImage", T["acoustic_msgs/msg/SonarImage"](
                header=Header(stamp=Time(sec=int(100 + t), nanosec=int((t % 1) * 1e9)), frame_id=""),
                frequency=900e3, sound_speed=1440.0, azimuth_beamwidth=0.01, elevation_beamwidth=float(np.radians(20)),
                azimuth_angles=g.bearings.astype(np.float32), elevation_angles=np.zeros(0, np.float32),
                ranges=g.ranges.astype(np.float32), is_bigendian=False, data_size=1, intensities=son.read(i).ravel())))
        for t, conn, mt, msg in sorted(msgs, key=lambda m: m[0]):
            w.write(conn, int((100 + t) * 1e9), ts.serialize_ros1(msg, mt))
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-bag", str(bag), "--out", str(out), "--calibration", str(frames["calibration"])])
    assert r.exit_code == 0, r.output
    ds = Dataset(out)
    assert np.array_equal(ds.sensors["cam_up"].read(2), frames["imgs"][2])
    assert np.array_equal(ds.sensors["fls"].read(1), son.read(1))


def test_not_a_bag_is_one_line(tmp_path):
    junk = tmp_path / "x.bag"
    junk.write_bytes(b"#ROSBAG V2.0\nnot really")
    r = runner.invoke(app, ["import-bag", str(junk), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "x.bag" in r.output and "\n" not in r.output.strip(), r.output
