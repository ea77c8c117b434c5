"""Rendering checks with known answers (camera and forward-looking sonar)."""

import cv2
import numpy as np
import pytest

from icenav.core.geometry import euler_zyx_to_matrix, se3, se3_inverse
from icenav.core.lens import CameraIntrinsics
from icenav.sim.anomalies import Anomaly
from icenav.sim.camera import CameraRenderer, CameraSpec
from icenav.sim.sonar import SonarRenderer, SonarSpec
from icenav.sim.world import IceWorld
from icenav.sonar.geometry import flat_ice_points, project_to_polar


def _square(aid, cx, cy, half, albedo=(1.0, 1.0, 1.0), reflectivity=1.0):
    poly = np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])
    return Anomaly(aid, "sea-star", (cx, cy), [poly], albedo, 0.0, "flat", reflectivity)


@pytest.mark.parametrize("tilt_deg,target,pose", [
    (90.0, (0.55, -0.35), (0.0, 0.0, 0.3)),     # up-looking, off-centre (distortion matters), yawed
    (90.0, (-0.1, 0.5), (0.2, 0.1, -1.0)),
    (35.0, (4.2, 0.6), (0.0, 0.0, 0.0)),        # tilted forward camera: oblique view
])
def test_bright_patch_projects_where_the_lens_says(tilt_deg, target, pose):
    dark_ice = IceWorld("first-year", 0, [_square(1, target[0], target[1], 0.03)], relief_scale=0.0, texture_scale=0.0)
    K = CameraIntrinsics.from_fov(640, 480, 70, dist=(-0.15, 0.05, 0.001, -0.0008, 0.0))
    spec = CameraSpec("cam", K, np.radians(tilt_deg))
    r = CameraRenderer(dark_ice, spec, seed=0)
    T = se3(euler_zyx_to_matrix(pose[2], 0.0, 0.0), [pose[0], pose[1], dark_ice.ice_draft + 2.5])
    with_patch, _ = r.render(T)
    plain, _ = CameraRenderer(IceWorld("first-year", 0, [], relief_scale=0.0, texture_scale=0.0), spec, seed=0).render(T)
    diff = with_patch.astype(float).sum(axis=2) - plain.astype(float).sum(axis=2)
    mask = diff > 0.5 * diff.max()
    v, u = np.nonzero(mask)
    w = diff[mask]
    centroid = np.array([np.sum(u * w), np.sum(v * w)]) / w.sum()
    T_wc = T @ spec.T_body_sensor
    p_cam = (se3_inverse(T_wc) @ np.array([target[0], target[1], dark_ice.ice_draft, 1.0]))[:3]
    expected = K.project(p_cam[None])[0]
    assert 20 < expected[0] < 620 and 20 < expected[1] < 460  # the target is in view
    assert np.linalg.norm(centroid - expected) < 2.0, (centroid, expected)


def test_relief_gives_parallax():
    """A protrusion hanging 0.3 m lower is imaged where its (nearer) surface is, not where flat ice would be."""
    an = [Anomaly(1, "ice-deformation", (0.9, 0.0), [np.array([[0.8, -0.1], [1.0, -0.1], [1.0, 0.1], [0.8, 0.1]])],
                  (1.0, 1.0, 1.0), 0.3, "flat", 1.0)]
    w = IceWorld("first-year", 0, an, relief_scale=0.0, texture_scale=0.0)
    K = CameraIntrinsics.from_fov(640, 480, 70)
    spec = CameraSpec("cam", K, np.pi / 2)
    T = se3(np.eye(3), [0.0, 0.0, w.ice_draft + 2.5])
    img, _ = CameraRenderer(w, spec).render(T)
    plain, _ = CameraRenderer(IceWorld("first-year", 0, [], relief_scale=0.0, texture_scale=0.0), spec).render(T)
    g = img.astype(float).sum(axis=2) - plain.astype(float).sum(axis=2)
    v, u = np.nonzero(g > 0.5 * g.max())
    T_wc = T @ spec.T_body_sensor
    lower = K.project((se3_inverse(T_wc) @ np.array([0.9, 0.0, w.ice_draft + 0.3, 1.0]))[:3][None])[0]
    flat = K.project((se3_inverse(T_wc) @ np.array([0.9, 0.0, w.ice_draft, 1.0]))[:3][None])[0]
    assert np.linalg.norm(lower - flat) > 10  # the test can tell the two apart
    # within 5 px of the lowered surface (the box walls blur its outline), 13 px from flat ice
    assert np.linalg.norm([v.mean() - lower[1], u.mean() - lower[0]]) < 5


def test_camera_truth_and_dropout():
    w = IceWorld("frazil", 0, [_square(7, 0.0, 0.0, 0.1)])
    r = CameraRenderer(w, CameraSpec("cam", CameraIntrinsics.from_fov(320, 240, 70), np.pi / 2))
    T = se3(np.eye(3), [-0.4, 0.0, w.ice_draft + 2.5])
    img, info = r.render(T)
    assert img.shape == (240, 320, 3) and info["ice_type"] == "frazil" and info["anomaly_ids"] == [7]
    black, _ = r.render(T, black=True)
    assert black.mean() < 3
    # red is lost first under water: the blue-green channels dominate (BGR order)
    assert img[..., 0].mean() > img[..., 2].mean() and img[..., 1].mean() > img[..., 2].mean()


def _sonar(world, **kw):
    return SonarRenderer(world, SonarSpec(**kw), seed=0)


def test_point_target_lands_in_its_bin_and_beam():
    g = SonarSpec().geometry
    T = se3(np.eye(3), [0.0, 0.0, 3.0 + 2.5])
    T_ws = T @ g.T_body_sensor
    for bearing_deg, ground in ((-12.0, 4.6), (3.0, 5.5), (17.0, 4.0)):
        # a point reflector on the ice at a known bearing and horizontal distance
        b = np.radians(bearing_deg)
        o = T_ws[:3, 3]
        target = o[:2] + ground * np.array([np.cos(b), np.sin(b)])
        # exact bearing and range of the target in the sonar frame
        P = np.array([target[0], target[1], 3.0])
        q = (P - o) @ T_ws[:3, :3]
        w = IceWorld("first-year", 0, [], relief_scale=0.0, texture_scale=0.0)
        w.point_targets.append((target[0], target[1], 3.0, 50.0))
        img, _ = _sonar(w, noise_floor=0.0, ringing=0.0, gain=20.0).render(T)
        assert img.max() < 255
        row, col = np.unravel_index(np.argmax(img.astype(float)), img.shape)
        er = g.bin_of_range(np.linalg.norm(q))
        eb = g.beam_of_bearing(np.arctan2(q[1], q[0]))
        assert abs(row - er) <= 1 and abs(col - eb) <= 1, (bearing_deg, row, er, col, eb)


def test_uniform_ice_amplitude_is_rayleigh():
    w = IceWorld("first-year", 0, [], relief_scale=0.0, texture_scale=0.0)
    r = _sonar(w)
    g = r.spec.geometry
    ratios = []
    for i in range(3):
        img, _ = r.render(se3(np.eye(3), [3.0 * i, 0.0, w.ice_draft + 2.5]), index=i)
        rows = (g.ranges > 4.5) & (g.ranges < 5.2)
        roi = img[rows][:, 100:156].astype(float)
        ratios.append(roi.std() / roi.mean())
    assert abs(np.mean(ratios) - 0.523) < 0.1, ratios


def _corr(a, b, ok):
    return float(np.corrcoef(a[ok].astype(float), b[ok].astype(float))[0, 1])


def test_speckle_frozen_when_still_and_decorrelates_with_motion():
    w = IceWorld("platelet", 3, [])
    r = _sonar(w)
    g = r.spec.geometry
    T1 = se3(np.eye(3), [0.0, 0.0, w.ice_draft + 2.5])
    T2 = se3(np.eye(3), [0.5, 0.0, w.ice_draft + 2.5])
    a, _ = r.render(T1, index=0)
    a2, _ = r.render(T1, index=1)  # same pose, next ping: only the noise differs
    b, _ = r.render(T2, index=2)
    P = flat_ice_points(g, T1 @ g.T_body_sensor, w.ice_draft)
    rows, cols = project_to_polar(g, T2 @ g.T_body_sensor, P)
    ok = np.isfinite(P[..., 0]) & (rows >= 0) & (cols >= 0)
    warped = cv2.remap(b, np.nan_to_num(cols, nan=-1).astype(np.float32), np.nan_to_num(rows, nan=-1).astype(np.float32), cv2.INTER_LINEAR)
    same, raw, comp = _corr(a, a2, ok), _corr(a, b, ok), _corr(a, warped, ok)
    assert same > 0.95
    assert raw < 0.3 and comp > raw + 0.3, (same, raw, comp)


def _range_acf1(img):
    a = img.astype(float)
    a -= cv2.GaussianBlur(a, (0, 0), 8)
    return float((a[:-1] * a[1:]).mean() / np.sqrt((a[:-1] ** 2).mean() * (a[1:] ** 2).mean()))


def test_range_point_spread_matches_real_speckle_and_moves_sub_bin():
    """Intensity correlation at one range bin as in the real ARIS and Oculus samples (0.21-0.24), and a
    5 mm surge (0.18 bin) is measured as 5 mm: without the range point-spread function the image is
    white in range (0.03) and aliasing loses about half of a sub-bin shift (measured 2.8 mm)."""
    from icenav.sonar.odometry import make_estimator

    w = IceWorld("frazil", 3, [], relief_scale=0.0)

    def surge_mm(r):
        g = r.spec.geometry
        est = make_estimator("lk-rigid", g)
        out = []
        for k, x in enumerate((10.0, 18.0, 26.0)):
            a, _ = r.render(se3(np.eye(3), [x, 20.0, w.ice_draft + 2.5]), 2 * k)
            b, _ = r.render(se3(np.eye(3), [x + 0.005, 20.0, w.ice_draft + 2.5]), 2 * k + 1)
            m = est.estimate(a, b, 2.0 * k, 2.0 * k + 1, 2.5 + g.position[2])
            assert m.valid, m.reason
            out.append(m.T[0, 3] * 1000)
        return np.array(out), _range_acf1(a[150:300])

    mm, acf = surge_mm(_sonar(w))
    assert 0.15 < acf < 0.32, acf
    assert np.all(np.abs(mm - 5.0) < 0.4), mm
    mm0, acf0 = surge_mm(_sonar(w, range_psf=0.0))
    assert acf0 < 0.1 and np.all(mm0 < 4.0), (mm0, acf0)


def test_ice_returns_fade_in_and_out_without_a_step():
    """Where the elevation support ends the returns fade to nothing (no sensor-fixed step for a tracker
    to lock onto): the 5 rows at either end of the returns hold 1-15 % of the peak, not 20-70 %."""
    w = IceWorld("frazil", 3, [], relief_scale=0.0)

    def ends(r):
        pings = [r.render(se3(np.eye(3), [10.0 + 5 * k, 20.0, w.ice_draft + 2.5]), k)[0] for k in range(6)]
        prof = np.mean([p[:, 120:136].astype(float).mean(1) for p in pings], axis=0)
        rows = np.flatnonzero(prof > 1.0)
        return prof[rows[:5]].mean() / prof.max(), prof[rows[-5:]].mean() / prof.max()

    near, far = ends(_sonar(w, noise_floor=0.0, ringing=0.0))
    assert near < 0.2 and far < 0.05, (near, far)
    near0, far0 = ends(_sonar(w, noise_floor=0.0, ringing=0.0, elevation_taper=0.0))
    assert near0 > 0.4 and far0 > 0.1, (near0, far0)


def test_no_returns_and_out_of_view():
    w = IceWorld("frazil", 0)
    r = _sonar(w)
    T = se3(np.eye(3), [0.0, 0.0, w.ice_draft + 2.5])
    img, _ = r.render(T)
    silent, _ = r.render(T, no_returns=True)
    deep, _ = r.render(se3(np.eye(3), [0.0, 0.0, w.ice_draft + 25.0]))  # ice beyond the 20 m window
    g = r.spec.geometry
    far = g.ranges > 2.0
    assert img[far].mean() > 10 * max(silent[far].mean(), 0.1) and deep[far].mean() < 2


def test_deformation_gives_strong_return_and_shadow():
    d = Anomaly(1, "ice-deformation", (6.0, 0.0), [np.column_stack([6 + 0.8 * np.cos(np.linspace(0, 6.28, 30)), 0.8 * np.sin(np.linspace(0, 6.28, 30))])],
                None, 0.6, "dome", 3.0)
    w = IceWorld("first-year", 0, [d], texture_scale=0.0)
    flat = IceWorld("first-year", 0, [], texture_scale=0.0)
    T = se3(np.eye(3), [0.0, 0.0, w.ice_draft + 2.5])
    a, _ = _sonar(w).render(T)
    b, _ = _sonar(flat).render(T)
    cols = slice(110, 146)
    prof_a = a[:, cols].astype(float).mean(axis=1)
    prof_b = b[:, cols].astype(float).mean(axis=1)
    assert prof_a.max() > 2 * prof_b.max()  # strong return from the slope facing the sonar
    # behind the dome (farther along the beam) some bins are darker than flat ice: acoustic shadow
    peak = int(np.argmax(prof_a))
    behind = slice(peak + 5, peak + 60)
    assert (prof_a[behind] < 0.5 * prof_b[behind]).sum() >= 5


def test_camera_noise_is_fresh_in_every_frame():
    """Two dark frames (noise only) share no pattern at any shift: noise cut from one fixed bank made
    them shifted copies (phase-correlation response 0.73 at an offset of 178, 81 px)."""
    from icenav.config import CameraConfig
    from icenav.sim.mission import camera_spec

    r = CameraRenderer(IceWorld("first-year", 3, []), camera_spec(CameraConfig(id="up", tilt_deg=90)), seed=3)
    grey = [cv2.cvtColor(r.render(np.eye(4), i, black=True)[0], cv2.COLOR_BGR2GRAY).astype(np.float32) for i in (1, 2)]
    assert min(g.std() for g in grey) > 0.3  # there is noise to compare
    _, response = cv2.phaseCorrelate(grey[0] - grey[0].mean(), grey[1] - grey[1].mean())
    assert response < 0.1
