"""Camera odometry on rendered frames with known motion; gates; the run files."""

import csv

import cv2
import numpy as np
import pytest

from icenav.camera.odometry import CameraOdometry
from icenav.config import CameraConfig
from icenav.core.errors import ConfigError
from icenav.core.geometry import (euler_zyx_to_matrix, matrix_to_euler_zyx, rotation_body_camera, se3, tilt_to_up,
                                  up_to_tilt)
from icenav.core.types import Motion
from icenav.io.odometry import as_written, camera_row
from icenav.io.tum import read_tum
from icenav.pipeline import integrate, run_camera_odometry
from icenav.sim.camera import CameraRenderer
from icenav.sim.mission import camera_spec
from icenav.sim.world import IceWorld


@pytest.fixture(scope="module")
def up():
    w = IceWorld("frazil", 5, [], relief_scale=0.0)
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    return w, spec, CameraRenderer(w, spec, seed=1)


def _pair(w, r, mot, k):
    T0 = se3(np.eye(3), [10.0 + 2 * k, 0.0, w.ice_draft + 2.5])
    T1 = T0 @ se3(euler_zyx_to_matrix(mot[2], 0, 0), [mot[0], mot[1], 0.0])
    return r.render(T0, 2 * k)[0], r.render(T1, 2 * k + 1)[0]


@pytest.mark.parametrize("mot,tol", [((0.1, 0.0, 0.0), 0.05), ((0.07, 0.03, np.radians(0.5)), 0.12)])
def test_homography_gives_metric_translation_over_the_ice_plane(up, mot, tol):
    """Metric scale from the plane: measured today 1.2-4.7 % on pure translations (the issue asks 2 %),
    10 % with rotation coupled in."""
    w, spec, r = up
    a, b = _pair(w, r, mot, 0)
    m = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography").estimate(a, b, 0.0, 0.1, 2.5)
    assert m.valid and m.scale_known and m.extra["model"] == "homography"
    step = np.hypot(mot[0], mot[1])
    assert np.linalg.norm(m.T[:2, 3] - mot[:2]) < tol * step
    assert abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0] - mot[2])) < 0.1


def test_pure_rotation_homography_and_auto_recover_it_essential_rejects(up):
    w, spec, r = up
    a, b = _pair(w, r, (0.0, 0.0, np.radians(1.0)), 1)
    for method in ("homography", "auto"):
        m = CameraOdometry(spec.intrinsics, spec.T_body_sensor, method).estimate(a, b, 0.0, 0.1, 2.5)
        assert m.valid and abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]) - 1.0) < 0.05
        assert np.linalg.norm(m.T[:3, 3]) < 0.005
    e = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "essential").estimate(a, b, 0.0, 0.1, 2.5)
    assert not e.valid and e.reason  # no translation: the essential matrix is not to be trusted


def test_standing_still_is_not_a_180_degree_turn(up):
    w, spec, r = up
    a, b = _pair(w, r, (0.0, 0.0, 0.0), 2)
    e = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "essential").estimate(a, b, 0.0, 0.1, 2.5)
    assert not e.valid and "parallax" in e.reason
    h = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "auto").estimate(a, b, 0.0, 0.1, 2.5)
    assert h.valid and np.linalg.norm(h.T[:3, 3]) < 0.003 and abs(np.degrees(matrix_to_euler_zyx(h.T[:3, :3])[0])) < 0.05


def test_essential_matrix_needs_most_tracks_behind_it():
    """Tracks that are mostly noise (faint first-year ice) let a wrong essential matrix collect a
    quarter of them within a pixel of its epipolar lines: such a fit is rejected with a reason, while
    tracks of a real motion with a tenth of outliers give the motion."""
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    od = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "essential")
    f = spec.intrinsics.fx
    rng = np.random.default_rng(4)
    n = 300
    X = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-0.9, 0.9, n), rng.uniform(2.0, 3.0, n)])
    t = np.array([0.05, 0.01, 0.0])  # camera point map X1 = X0 + t
    n0 = X[:, :2] / X[:, 2:]
    X1 = X + t
    n1 = X1[:, :2] / X1[:, 2:] + rng.normal(0, 0.2 / f, (n, 2))
    bad = rng.random(n) < 0.1
    n1[bad] = n0[bad] + rng.normal(0, 6 / f, (bad.sum(), 2))
    m = od._essential(n0, n1, 0.0, 0.1, 15.0)
    assert m.valid, m.reason
    d_true = od._to_body(np.eye(3), t)[:3, 3]
    assert np.degrees(np.arccos(m.T[:3, 3] @ d_true / np.linalg.norm(d_true))) < 3
    noise = n0 + (np.array([7.0, 0.0]) + rng.normal(0, 4, (n, 2))) / f  # a common drift, then noise
    m = od._essential(n0, noise, 0.0, 0.1, 7.0)
    assert not m.valid and "small share of the tracks" in m.reason and m.inliers >= od.p.min_inliers


@pytest.fixture(scope="module")
def first_year_run():
    """Rendered first-year ice under an up camera, 5 cm steps along x."""
    w = IceWorld("first-year", 3, [])
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    r = CameraRenderer(w, spec, seed=3)
    return spec, [r.render(se3(np.eye(3), [50.0 + 0.05 * i, 0.0, w.ice_draft + 2.5]), i)[0] for i in range(13)]


@pytest.mark.parametrize("ratio,wrong", [(None, False), (0.0, True)])
def test_essential_matrix_on_faint_ice_is_rejected_not_wrong(first_year_run, ratio, wrong):
    """Every essential fit that comes out valid on faint first-year ice has the direction of travel;
    with the inlier-share gate off (the check that the check matters) some valid fits point elsewhere."""
    spec, imgs = first_year_run
    od = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "essential")
    if ratio is not None:
        od.p.essential_min_inlier_ratio = ratio
    off = valid = 0
    for i in range(len(imgs) - 1):
        m = od.estimate(imgs[i], imgs[i + 1], 0.1 * i, 0.1 * (i + 1), 2.5)
        if m.valid:
            valid += 1
            off += np.degrees(np.arccos(np.clip(m.T[0, 3], -1, 1))) > 10
    assert (off > 0) == wrong, (off, valid)


def test_auto_skips_the_essential_matrix_only_when_it_could_not_win(up):
    """auto fits the essential matrix only when the plane's GRIC is above the least the essential
    matrix's can be: with the shortcut the same motion comes out as with both models fitted, and
    the plane's score is indeed below the essential matrix's."""
    w, spec, r = up
    checked = []
    for k, mot in enumerate([(0.08, 0.02, 0.0), (0.0, 0.0, np.radians(0.8)), (0.1, 0.0, np.radians(0.3))]):
        a, b = _pair(w, r, mot, 10 + k)
        fast = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "auto")
        full = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "auto")
        full._gric_e_least = lambda n: -np.inf  # never skip
        mf, mb = fast.estimate(a, b, 0.0, 0.1, 2.5), full.estimate(a, b, 0.0, 0.1, 2.5)
        assert mf.valid and mf.extra["model"] == mb.extra["model"] == "homography"
        assert "gric_e_least" in mf.extra and fast.seconds["essential"] == 0.0 < full.seconds["essential"]
        np.testing.assert_array_equal(mf.T, mb.T)
        assert mf.extra["gric_h"] <= mf.extra["gric_e_least"]
        if "gric_e" in mb.extra:  # the essential fit was valid: both scored, the bound holds
            assert mb.extra["gric_h"] == mf.extra["gric_h"] <= mf.extra["gric_e_least"] <= mb.extra["gric_e"]
        checked.append("gric_e" in mb.extra)
    assert any(checked)


def test_bad_frames_are_rejected_with_reasons(up):
    w, spec, r = up
    a, _ = _pair(w, r, (0.05, 0, 0), 3)
    od = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "auto")
    black = np.zeros_like(a)
    white = np.full_like(a, 255)
    flat = np.full_like(a, 120)
    for k, (x, y) in enumerate([(a, black), (black, black), (a, white), (flat, flat), (a, a[:100])]):
        m = od.estimate(x, y, 10.0 + k, 10.5 + k, 2.5)
        assert not m.valid and m.reason
    assert not CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography").estimate(a, a, 0, 1, None).valid
    with pytest.raises(ConfigError):
        CameraOdometry(spec.intrinsics, spec.T_body_sensor, "magic")


def test_vehicle_frame_conversion_for_both_mountings():
    """eq. 22-23: camera z -> vehicle x for the forward camera; the up camera looks along body -z."""
    fwd, upc = rotation_body_camera(0.0), rotation_body_camera(np.pi / 2)
    assert np.allclose(fwd @ [0, 0, 1], [1, 0, 0]) and np.allclose(fwd @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(upc @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    K = camera_spec(CameraConfig(id="c")).intrinsics
    od = CameraOdometry(K, se3(upc, [0.4, 0, -0.1]), "homography")
    # a camera that moved 0.1 along its own x (image right = body starboard for the up camera? no:
    # x_cam = body +y) is a body sway of 0.1
    T = od._to_body(np.eye(3), -np.array([0.1, 0.0, 0.0]))
    assert np.allclose(T[:3, 3], upc @ [0.1, 0, 0])


def test_run_files(tmp_path, tiny_dataset):
    res = run_camera_odometry(tiny_dataset, tmp_path / "run")
    rows = list(csv.DictReader(open(res["csv"])))
    assert rows and set(rows[0]) == {"t0", "t1", "dx", "dy", "dz", "droll", "dpitch", "dyaw", "scale_known", "inliers",
                                     "model", "valid", "reason", "covariance", "ice_roll", "ice_pitch"}
    tilted = [r for r in rows if r["ice_roll"] != ""]  # keyframe fits from their third frame on
    # on this short dive (level truth) 2 of 19 pairs, off by up to 8.9 deg roll and 3.1 deg pitch (2026-12-22)
    assert tilted and all(r["valid"] == "1" and max(abs(float(r["ice_roll"])), abs(float(r["ice_pitch"]))) < np.radians(15)
                          for r in tilted)
    tr = read_tum(res["tum"])
    assert len(tr) == len(rows) + 1 and (res["tum"].name.endswith(".unscaled.tum") != res["scale_known"])
    import yaml

    ran = yaml.safe_load((tmp_path / "run" / "odometry" / f"{res['sensor']}.config.yaml").read_text())["parameters"]
    assert ran["method"] == "auto" and ran["rotation_model"] in ("on", "off") and ran["keyframe_max"] == 10
    assert isinstance(ran["sway_heave_rate"], float)  # the automatic value as this camera resolved it


def test_plane_fit_recovers_an_exact_motion_from_noiseless_points():
    """Analytic: points on the plane n.X = d seen before and after a known (R, t); the fit from a
    wrong start (identity) and from the pure-rotation start recovers it exactly."""
    from icenav.camera.plane import fit_plane_motion

    rng = np.random.default_rng(4)
    n, d = np.array([0.05, -0.02, 1.0]) / np.linalg.norm([0.05, -0.02, 1.0]), 2.3
    x0 = rng.uniform(-0.4, 0.4, (120, 2))
    X0 = np.column_stack([x0, np.ones(120)])
    X0 *= (d / (X0 @ n))[:, None]  # on the plane
    R = euler_zyx_to_matrix(np.radians(3.0), np.radians(-1.0), np.radians(0.5))
    t = np.array([0.08, -0.03, 0.01])
    X1 = X0 @ R.T + t
    x1 = X1[:, :2] / X1[:, 2:3]
    fit = fit_plane_motion(x0, x1, n, d, [(np.eye(3), np.zeros(3))])
    np.testing.assert_allclose(fit.R, R, atol=1e-8)
    np.testing.assert_allclose(fit.t, t, atol=1e-8)
    assert fit.rms < 1e-9


def test_turning_on_the_spot_over_relief_keeps_the_plane_branch():
    """Pure yaw of 0.5 deg over rough platelet ice: an accepted pair has the right yaw and no made-up
    translation beyond what its covariance admits (the homography decomposition picked the wrong branch
    on half of such pairs); a pair the plane does not explain is rejected, not guessed.  (On the
    almost featureless first-year ice, static test spots give 45-50 inliers of ~220 tracks and yaw
    errors up to 0.8 deg with a claimed 0.06 deg: noted in the issue, not hidden here.)"""
    w = IceWorld("platelet", 5, [])
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    r = CameraRenderer(w, spec, seed=2)
    od = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "auto")
    valid = 0
    for k in range(6):
        T0 = se3(np.eye(3), [30.0 + 3 * k, 5.0, w.ice_draft + 2.5])
        T1 = T0 @ se3(euler_zyx_to_matrix(np.radians(0.5), 0, 0), [0, 0, 0])
        m = od.estimate(r.render(T0, 2 * k)[0], r.render(T1, 2 * k + 1)[0], 0.0, 0.1, 2.5)
        if not m.valid:
            assert m.reason
            continue
        valid += 1
        assert abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]) - 0.5) < 0.05
        assert m.covariance is not None and np.all(np.linalg.eigvalsh(m.covariance) > 0)
        sd = np.sqrt(np.diag(m.covariance))
        assert np.linalg.norm(m.T[:2, 3]) < 0.05
        assert np.all(np.abs(m.T[:2, 3]) < 4 * sd[:2] + 1e-3), (m.T[:2, 3], sd[:2])
    assert valid >= 4


def test_log_so3_inverts_exp_so3():
    from icenav.camera.plane import exp_so3, log_so3

    rng = np.random.default_rng(2)
    for w in [np.zeros(3), np.array([1e-8, 0, 0]), *rng.normal(0, 0.8, (20, 3))]:
        np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-9)


def test_plane_model_normal_equations_match_central_differences():
    """The plane fit's normal equations (compiled transfer rows, each point's 2 x 2 whitening, tilt prior,
    level prior through the inverse right Jacobian of SO(3)) against J^T J and J^T r of the
    central-difference Jacobian of its residual, at a generic state."""
    from icenav.camera.plane import _Model, exp_so3, log_so3, right_jacobian_inv

    rng = np.random.default_rng(7)
    X0 = np.column_stack([rng.normal(0, 0.4, (40, 2)), np.ones(40)])
    n = np.array([0.05, -0.1, -1.0]) / np.linalg.norm([0.05, -0.1, -1.0])
    T_bc = se3(exp_so3(np.array([0.3, -1.2, 0.4])), [0.4, 0.05, -0.1])  # the body prior: sway and heave
    whiten = np.column_stack([rng.uniform(0.2, 2, 40), rng.uniform(-0.1, 0.1, 40), rng.uniform(0.2, 2, 40)])
    model = _Model(X0, rng.normal(0, 0.4, (40, 2)), n, 2.5, np.radians(5), 1e-3,
                   np.array([[1.0, 0, 0], [0, 1.0, 0]]), np.radians(0.1), (T_bc, np.eye(3)[1:], 0.01), whiten)
    R, t, tilt = exp_so3(np.array([0.02, -0.03, 0.3])), np.array([0.1, -0.05, 0.02]), np.array([0.01, -0.02])
    A, g = model.normal_equations(R, t, tilt)
    # the body translation the prior holds is the body motion's (as CameraOdometry._to_body makes it)
    Tb = T_bc @ np.linalg.inv(se3(R, t)) @ np.linalg.inv(T_bc)
    np.testing.assert_allclose(model.residual(R, t, tilt)[-2:], model.ws * Tb[1:3, 3], rtol=1e-12)
    h = 1e-6
    J = np.empty((len(model.residual(R, t, tilt)), 8))
    for k in range(8):
        dp = np.zeros(8)
        dp[k] = h
        rp = model.residual(R @ exp_so3(dp[:3]), t + dp[3:6], tilt + dp[6:])
        rm = model.residual(R @ exp_so3(-dp[:3]), t - dp[3:6], tilt - dp[6:])
        J[:, k] = (rp - rm) / (2 * h)
    r = model.residual(R, t, tilt)
    np.testing.assert_allclose(A, J.T @ J, rtol=1e-6, atol=1e-7 * np.abs(A).max())
    np.testing.assert_allclose(g, J.T @ r, rtol=1e-6, atol=1e-7 * np.abs(g).max())
    np.testing.assert_allclose(model.transfer(R, t, tilt, whitened=True), r[:80], atol=0)
    plain = model.transfer(R, t, tilt).reshape(-1, 2)  # each point's residual through its own 2 x 2
    W = np.stack([whiten[:, [0, 1]], whiten[:, [1, 2]]], axis=1)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", W, plain).ravel(), r[:80], rtol=1e-12)
    # the inverse right Jacobian: log(exp(phi) exp(d)) ~ phi + Jr^-1 d, also near zero
    for phi in (np.array([0.3, -1.2, 0.7]), np.array([1e-8, 0, 2e-8])):
        d = np.array([1e-6, -2e-6, 1.5e-6])
        np.testing.assert_allclose(log_so3(exp_so3(phi) @ exp_so3(d)) - phi, right_jacobian_inv(phi) @ d, atol=1e-11)


def test_level_prior_separates_a_small_surge_from_a_pitch():
    """Analytic scene: points on the level ice plane, a pure 5 cm surge, tracks with 0.7 px noise.
    Between two frames a small pitch and a small surge move the image alike; with the roll/pitch-rate
    prior the fit puts the motion in the surge (truth: no pitch at all), without it the two trade off."""
    from icenav.camera.plane import fit_plane_motion

    rng = np.random.default_rng(7)
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    R_bc = spec.T_body_sensor[:3, :3]
    n_c, d = R_bc.T @ np.array([0.0, 0.0, -1.0]), 2.4
    f = spec.intrinsics.fx
    level = (R_bc.T @ np.eye(3)[:, :2]).T
    T = se3(np.eye(3), [0.05, 0.0, 0.0])  # body surge
    T_c1_c0 = np.linalg.inv(np.linalg.inv(spec.T_body_sensor) @ T @ spec.T_body_sensor)
    errs = {"free": [], "level": []}
    for _ in range(20):
        x0 = rng.uniform(-0.5, 0.5, (60, 2))
        X0 = np.column_stack([x0, np.ones(60)])
        X0 *= (d / (X0 @ n_c))[:, None]
        X1 = X0 @ T_c1_c0[:3, :3].T + T_c1_c0[:3, 3]
        x1 = X1[:, :2] / X1[:, 2:3] + rng.normal(0, 0.7 / f, (60, 2))
        for name, kw in (("free", {}), ("level", dict(level_axes=level, level_sigma=np.radians(0.05)))):
            fit = fit_plane_motion(x0, x1, n_c, d, [(np.eye(3), np.zeros(3))], np.radians(5), 1 / f, **kw)
            Tb = spec.T_body_sensor @ np.linalg.inv(se3(fit.R, fit.t)) @ np.linalg.inv(spec.T_body_sensor)
            errs[name].append((abs(np.degrees(matrix_to_euler_zyx(Tb[:3, :3])[1])), abs(Tb[0, 3] - 0.05)))
    free, lev = np.array(errs["free"]), np.array(errs["level"])
    assert lev[:, 0].mean() < 0.2 * free[:, 0].mean()  # pitch error
    assert lev[:, 1].mean() < 0.5 * free[:, 1].mean()  # surge error
    assert lev[:, 1].mean() < 0.002  # 2 mm of a 5 cm step


def test_sway_prior_separates_a_forward_cameras_yaw_from_a_sway():
    """Analytic scene: a forward camera (0.4 m ahead of the body origin) over level ice 2.5 m up, points
    6-30 m ahead, a 5 cm surge with a 0.3 deg turn, tracks with 0.7 px noise.  On grazing ice a sway and
    a yaw move the image alike; with a 5 mm prior on the body's sway the fit puts the motion in the
    turn (truth: no sway): sway rms 3.2 -> 1.0 mm, yaw rms 14 -> 11 mdeg."""
    from icenav.camera.plane import fit_plane_motion

    rng = np.random.default_rng(3)
    spec = camera_spec(CameraConfig(id="fwd", tilt_deg=0))
    T_bc, f = spec.T_body_sensor, spec.intrinsics.fx
    R_bc, p_bc = T_bc[:3, :3], T_bc[:3, 3]
    n_c = R_bc.T @ np.array([0.0, 0.0, -1.0])
    T = se3(euler_zyx_to_matrix(np.radians(0.3), 0.0, 0.0), [0.05, 0.0, 0.0])
    T_c1_c0 = np.linalg.inv(np.linalg.inv(T_bc) @ T @ T_bc)
    errs = {"free": [], "sway": []}
    for _ in range(20):
        P = np.column_stack([rng.uniform(6, 30, 150), rng.uniform(-8, 8, 150), np.full(150, -2.5)])
        X0 = (P - p_bc) @ R_bc
        X1 = X0 @ T_c1_c0[:3, :3].T + T_c1_c0[:3, 3]
        x0, x1 = X0[:, :2] / X0[:, 2:3], X1[:, :2] / X1[:, 2:3] + rng.normal(0, 0.7 / f, (150, 2))
        d = float(X0[0] @ n_c)
        for name, kw in (("free", {}), ("sway", dict(body_prior=(T_bc, np.array([[0.0, 1.0, 0.0]]), 0.005)))):
            fit = fit_plane_motion(x0, x1, n_c, d, [(np.eye(3), np.zeros(3))], np.radians(5), 1 / f, **kw)
            Tb = T_bc @ np.linalg.inv(se3(fit.R, fit.t)) @ np.linalg.inv(T_bc)
            errs[name].append((np.degrees(matrix_to_euler_zyx(Tb[:3, :3])[0]) - 0.3, Tb[1, 3]))
    rms = {k: np.sqrt((np.array(v) ** 2).mean(axis=0)) for k, v in errs.items()}
    assert rms["sway"][1] < 0.5 * rms["free"][1]
    assert rms["sway"][0] < 0.9 * rms["free"][0]


@pytest.mark.parametrize("ice,min_ratio,faint", [("first-year", 0.6, True), ("multi-year", 0.9, False)])
def test_flattening_lets_tracks_follow_faint_ice(ice, min_ratio, faint):
    """A rendered 5 cm surge at 2.4 m from the ice (expected flow 0.05 / 2.4 * f = 9.5 px): on faint
    first-year ice the lamp's pattern and the vignetting, fixed to the camera, hold Lucas-Kanade back
    (measured 0.37-0.42 of the flow, render seeds 1-3); dividing each frame by its own blur restores
    most of it (0.67-0.79: its texture is below one grey level, so the lamp's residual still holds
    tracks back; 0.86 before the renderer's noise was drawn fresh per frame).  Multi-year ice's cells
    are texture enough with or without it (1.02 and 1.03; 0.60-0.69 without, 1.00-1.02 with, when it
    had only its smooth relief)."""
    w = IceWorld(ice, 5, [])
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    r = CameraRenderer(w, spec, seed=1)
    T0 = se3(np.eye(3), [10.0, 0.0, w.ice_draft + 2.5])
    a, b = r.render(T0, 0)[0], r.render(T0 @ se3(np.eye(3), [0.05, 0.0, 0.0]), 1)[0]
    expected = 0.05 / 2.4 * spec.intrinsics.fx
    med = {}
    for flat in (0.0, 20.0):
        est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", flatten_sigma=flat)
        g0, g1 = est.prepare(a), est.prepare(b)
        a0, a1, _ = est.track(g0, g1, est.features(g0))
        med[flat] = float(np.median(np.linalg.norm(a1 - a0, axis=1)))
    if faint:
        assert med[0.0] < 0.7 * expected, med  # the bias this guards against is real
    else:
        assert med[0.0] > min_ratio * expected, med
    assert med[20.0] > min_ratio * expected, med


def test_lk_stops_by_lk_eps_from_a_prediction_and_by_lk_eps_cold_from_zero_flow():
    """Which stopping threshold a track gets: from zero flow lk_eps_cold only, from a prediction
    lk_eps only (first-year ice, where the iterations run to the threshold)."""
    w = IceWorld("first-year", 5, [])
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    r = CameraRenderer(w, spec, seed=1)
    T0 = se3(np.eye(3), [10.0, 0.0, w.ice_draft + 2.5])
    a, b = r.render(T0, 0)[0], r.render(T0 @ se3(np.eye(3), [0.05, 0.0, 0.0]), 1)[0]

    def tracks(**kw):
        est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", **kw)
        g0, g1 = est.prepare(a), est.prepare(b)
        f = est.features(g0)
        return est.track(g0, g1, f)[1], est.track(g0, g1, f, guess=f + [9.0, 0.0])[1]

    cold, guided = tracks()
    cold_e, guided_e = tracks(lk_eps=1.0)
    cold_c, guided_c = tracks(lk_eps_cold=1.0)
    np.testing.assert_array_equal(cold, cold_e)
    np.testing.assert_array_equal(guided, guided_c)
    assert not np.array_equal(guided, guided_e) and not np.array_equal(cold, cold_c)


@pytest.fixture(scope="module")
def glide(up):
    """13 frames of a steady glide over the ice: 5 cm surge, 1 cm sway and 0.2 deg yaw per frame."""
    w, spec, r = up
    step = se3(euler_zyx_to_matrix(np.radians(0.2), 0, 0), [0.05, 0.01, 0.0])
    T = [se3(np.eye(3), [60.0, 2.0, w.ice_draft + 2.5])]
    for _ in range(12):
        T.append(T[-1] @ step)
    return spec, T, [r.render(P, 40 + k)[0] for k, P in enumerate(T)]


def _run(est, imgs, first, last):
    return [est.estimate(imgs[i], imgs[i + 1], 0.1 * i, 0.1 * (i + 1), 2.5, index=i) for i in range(first, last)]


def _assert_replays_exactly(make, imgs, whole, starts, first):
    """A fresh estimator that estimates the pairs from its ``replay_from(start)`` (== ``first``) gives
    pairs ``start`` on bit for bit as the uninterrupted stream ``whole``."""
    for start in starts:
        est = make()
        assert est.replay_from(start) == first
        _run(est, imgs, first, start)
        for a, b in zip(whole[start:], _run(est, imgs, start, len(whole))):
            assert np.array_equal(a.T, b.T) and a.inliers == b.inliers


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_keyframe_tracks_span_frames_and_restart_at_multiples(glide, scale):
    """Each frame is fitted against the keyframe (its features tracked through the frames between); the
    pair motions are differences of those fits, so over the glide they add up to the true motion; a
    keyframe is taken at every multiple of keyframe_max.  At half size the tracks are in full-frame px."""
    spec, T, imgs = glide
    kw = dict(image_scale=0.5, max_features=600) if scale != 1.0 else {}  # LK 11 px, min distance 4
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=5, **kw)
    ms = _run(est, imgs, 0, 12)
    assert all(m.valid for m in ms), [m.reason for m in ms]
    frames = [m.extra.get("keyframe_frames") for m in ms]
    assert frames == [None, 2, 3, 4, 5, None, 2, 3, 4, 5, None, 2], frames
    acc = np.eye(4)
    for m in ms:
        acc = acc @ m.T
    truth = np.linalg.inv(T[0]) @ T[12]
    assert np.linalg.norm(acc[:2, 3] - truth[:2, 3]) < 0.015 * np.linalg.norm(truth[:2, 3])  # 0.6 m: 9 mm
    assert abs(np.degrees(matrix_to_euler_zyx(acc[:3, :3])[0] - matrix_to_euler_zyx(truth[:3, :3])[0])) < 0.05


def test_keyframe_state_is_rebuilt_exactly_from_replay_from(glide):
    """A stream resumed (or a chunk started) at any frame gives the same pairs as the uninterrupted
    stream once the pairs from ``replay_from`` have been estimated again."""
    spec, T, imgs = glide
    make = lambda: CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=5, faint="none")  # noqa: E731
    whole = _run(make(), imgs, 0, 10)
    assert CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=5, faint="dense",
                          faint_frames=3).replay_from(7) == 2  # and the light pattern's frames before that keyframe
    _assert_replays_exactly(make, imgs, whole, (5, 7, 9), 5)
    # and without the replay the pair differs (it is estimated frame to frame): the replay is needed
    cold = _run(make(), imgs, 7, 8)[0]
    assert not np.array_equal(cold.T, whole[7].T)


def test_frame_to_frame_tracks_start_from_the_previous_pairs_image_motion(up):
    """A frame-to-frame pair's tracks start where the pair before moved the image (its tracks'
    homography): an accelerating glide, 0.10 -> 0.34 m per frame (18 -> 62 px at 2.5 m), is followed
    to 0.3 % with ~800 tracks a pair; started from zero flow, the tracks lose the ice from 0.22 m on
    (the check that the prediction matters)."""
    w, spec, r = up
    steps = [0.10, 0.14, 0.18, 0.22, 0.26, 0.30, 0.34]
    T = [se3(np.eye(3), [60.0, 2.0, w.ice_draft + 2.5])]
    for s in steps:
        T.append(T[-1] @ se3(euler_zyx_to_matrix(np.radians(0.5), 0, 0), [s, 0.0, 0.0]))
    imgs = [r.render(P, 40 + k)[0] for k, P in enumerate(T)]

    def run(predict):  # keyframes expire at once: every pair frame to frame
        est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=10, keyframe_max_px=1e-3,
                             predict=predict, faint="none")
        return [est.estimate(imgs[k], imgs[k + 1], 0.1 * k, 0.1 * (k + 1), 2.5, index=k + 1) for k in range(len(steps))]

    for m, s in zip(run(True), steps):
        assert m.valid and m.inliers > 500 and "keyframe" not in m.extra, (s, m.reason)
        assert abs(np.linalg.norm(m.T[:2, 3]) / s - 1) < 0.005, s
        assert abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]) - 0.5) < 0.02
    cold = run(False)
    assert cold[0].valid and not any(m.valid for m in cold[3:]), [m.reason for m in cold]


def test_the_prediction_is_the_pair_befores_homography_and_only_across_consecutive_frames(up):
    w, spec, r = up
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=5)
    H = np.array([[1.001, -0.01, 12.0], [0.01, 0.999, -3.0], [1e-6, -2e-6, 1.0]])
    rng = np.random.default_rng(0)
    a0 = rng.uniform([0, 0], [640, 480], (200, 2)).astype(np.float32)
    a1 = cv2.perspectiveTransform(a0.reshape(-1, 1, 2), H).reshape(-1, 2)
    a1[:20] += rng.normal(0, 30, (20, 2)).astype(np.float32)  # tracks the RANSAC leaves out
    est._step = est._image_step((a0, a1), 0.3, 2)
    t, i = est._step[:2]
    G = est._step_homography(est._step)
    assert (t, i) == (0.3, 3) and np.allclose(G / G[2, 2], H, atol=1e-4)
    q = np.array([[100.0, 50.0], [500.0, 400.0]], np.float32)
    want = cv2.perspectiveTransform(q.reshape(-1, 1, 2), H).reshape(-1, 2)
    np.testing.assert_allclose(est._predicted(q, 0.3, 3), want, atol=1e-3)
    np.testing.assert_allclose(est._predicted(q, 0.3, None), want, atol=1e-3)  # frames not in stream order: by time
    assert est._predicted(q, 0.4, 3) is None  # another frame
    assert est._predicted(q, 0.3, 4) is None  # not the pair just estimated
    est._step = (0.5, 5, *est._step[2:])
    assert est._predicted(q, 0.5, 5) is None  # a multiple of keyframe_max: where a replay starts
    assert est._image_step((a0[:10], a1[:10]), 0.3, 2) is None  # too few tracks
    off = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=0)
    off._step = est._image_step((a0, a1), 0.3, 2)
    assert off._predicted(q, 0.3, 3) is None  # frame to frame (chapter 5): every pair on its own


def test_predicted_pairs_are_rebuilt_exactly_from_replay_from(glide):
    """With every pair frame to frame (keyframes expired at once), a pair's tracks start from the pair
    before's motion; a stream resumed at any frame gives the same pairs once those from
    ``replay_from`` (the last multiple of keyframe_max) have been estimated again."""
    spec, T, imgs = glide
    make = lambda: CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=5,  # noqa: E731
                                  keyframe_max_px=1e-3, faint="none")
    whole = _run(make(), imgs, 0, 10)
    assert all(m.valid and "keyframe" not in m.extra for m in whole)
    _assert_replays_exactly(make, imgs, whole, (6, 9), 5)
    assert not np.array_equal(_run(make(), imgs, 7, 8)[0].T, whole[7].T)  # started cold it differs: the replay is needed
    assert CameraOdometry(spec.intrinsics, spec.T_body_sensor, "essential", keyframe_max=5).replay_from(7) == 5
    assert CameraOdometry(spec.intrinsics, spec.T_body_sensor, "essential", keyframe_max=5,
                          predict=False).replay_from(7) == 7


def test_keyframe_off_is_frame_to_frame(glide):
    spec, T, imgs = glide
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=0, faint="none")
    ms = _run(est, imgs, 0, 4)
    assert all(m.valid and "keyframe" not in m.extra for m in ms)
    assert est.replay_from(3) == 3


def test_ecc_refinement_recovers_a_known_homography_from_a_rough_start():
    from icenav.camera.dense import grid_tracks, refine_homography

    rng = np.random.default_rng(4)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (480, 640)).astype(np.float32), (0, 0), 3.0)
    th = np.radians(0.8)  # a turn about a point off the centre, a shift and a little perspective
    C = np.array([[1, 0, 300.0], [0, 1, 260.0], [0, 0, 1]])
    R = np.array([[np.cos(th), -np.sin(th), 2.5], [np.sin(th), np.cos(th), -1.5], [2e-6, -1e-6, 1]])
    H_true = C @ R @ np.linalg.inv(C)  # x1 = H x0
    # the second frame shows at x1 what the first showed at x0 = H^-1 x1
    img1 = cv2.warpPerspective(tex, H_true, (640, 480), flags=cv2.INTER_CUBIC)
    d0, d1 = (cv2.resize(x, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) for x in (tex, img1))
    mask = np.zeros(d0.shape, np.uint8)
    mask[20:-20, 20:-20] = 1
    H, rho = refine_homography(d0, d1, np.eye(3), 0.5, mask, 50, 1e-6)
    assert H is not None and rho > 0.99
    g0, g1 = grid_tracks(H, 640, 480, 40, 60)
    _, t1 = grid_tracks(H_true, 640, 480, 40, 60)
    assert np.abs(g1 - t1).max() < 0.05  # px, over the frame


def _faint_ice_camera():
    """The yaw-only first-year mission's world, up camera and a renderer of it."""
    from icenav.sim.mission import build
    from icenav.sim.scenarios import scenario

    m = build(scenario("yaw-firstyear-up"))
    return m, m.cameras[0], CameraRenderer(m.world, m.cameras[0], seed=0)


def _faint_ice_yaw_pairs(n=6):
    """Rendered 0.5 deg turns on the spot over the yaw-only first-year mission's ice and camera."""
    m, spec, r = _faint_ice_camera()
    pairs = []
    for k in range(n):
        T0 = se3(euler_zyx_to_matrix(np.radians(53 * k), 0, 0), [0.0, 0.0, m.world.ice_draft + 2.5])  # as the mission turns
        T1 = T0 @ se3(euler_zyx_to_matrix(np.radians(0.5), 0, 0), [0, 0, 0])
        pairs.append((r.render(T0, 2 * k)[0], r.render(T1, 2 * k + 1)[0]))
    return spec, pairs


def test_ecc_refinement_removes_the_sparse_tracks_under_turn_on_faint_ice():
    """First-year ice (3 % albedo contrast): the sparse tracks cannot follow 3-5 px of image motion, so the
    fit under-turns by about 5 %; aligning the whole frames brings it within 1.5 %."""
    spec, pairs = _faint_ice_yaw_pairs()
    ratio = {}
    for refine in ("none", "ecc"):
        od = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", refine=refine)
        yaws = []
        for a, b in pairs:
            m = od.estimate(a, b, 0.0, 0.1, 2.5)
            if not m.valid:
                continue
            if refine == "ecc":
                assert m.extra["refine"] == "ecc" and m.extra["ecc_rho"] >= od.p.ecc_min_rho
            yaws.append(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]))
        assert len(yaws) >= 4
        ratio[refine] = float(np.mean(yaws)) / 0.5 - 1
    assert ratio["none"] < -0.03, ratio
    assert abs(ratio["ecc"]) < 0.015, ratio


def test_ecc_refinement_that_finds_no_texture_is_not_used():
    spec, pairs = _faint_ice_yaw_pairs(1)
    a, b = pairs[0]
    rng = np.random.default_rng(0)
    od = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography")
    m = od.estimate(a, b, 0.0, 0.1, 2.5)
    assert m.valid and m.extra["refine"] == "ecc"  # a turn over textured ice: refined
    flat = np.full_like(a, 120)
    noise = np.clip(flat + rng.normal(0, 6.0, a.shape), 0, 255).astype(np.uint8)
    noise2 = np.clip(flat + rng.normal(0, 6.0, a.shape), 0, 255).astype(np.uint8)
    m = od.estimate(noise, noise2, 0.2, 0.3, 2.5)  # texture-free: rejected, or kept sparse with a reason
    assert not m.valid or m.extra.get("refine", "").startswith("ecc rejected")


def test_ecc_refinement_is_kept_for_turns_and_translation_stays_sparse():
    """Whole-frame alignment is exact for a turn (no parallax) but not for a shift over relief: a pair
    whose sparse fit is mostly translation keeps the sparse fit, with the reason in ``extra``."""
    m, spec, r = _faint_ice_camera()
    T0 = se3(np.eye(3), [0.0, 0.0, m.world.ice_draft + 2.5])
    od = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography")
    sparse = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", refine="none")
    a = r.render(T0, 0)[0]
    shifted = r.render(T0 @ se3(euler_zyx_to_matrix(np.radians(0.05), 0, 0), [0.04, 0.01, 0]), 1)[0]
    turned = r.render(T0 @ se3(euler_zyx_to_matrix(np.radians(0.5), 0, 0), [0.005, 0, 0]), 2)[0]
    ms, mt = od.estimate(a, shifted, 0.0, 0.1, 2.5), od.estimate(a, turned, 0.0, 0.1, 2.5)
    assert ms.valid and ms.extra["refine"] == "none: translation"
    assert np.array_equal(ms.T, sparse.estimate(a, shifted, 0.0, 0.1, 2.5).T)
    assert mt.valid and mt.extra["refine"] == "ecc"


def test_keyframe_fits_measure_the_tilt_against_the_ice_plane(up):
    """A vehicle gliding pitched 3 deg and rolled -2 deg: from the third frame of a keyframe on, its
    fits report the ice plane's normal in the body, i.e. the roll and pitch against the ice (level
    here); frame-to-frame pairs report none.  Measured: within 0.11 deg on this relief-free frazil."""
    w, spec, r = up
    R = euler_zyx_to_matrix(0.0, np.radians(3.0), np.radians(-2.0))
    step = se3(euler_zyx_to_matrix(np.radians(0.1), 0, 0), [0.05, 0.01, 0.0])
    T = [se3(R, [80.0, 2.0, w.ice_draft + 2.5])]
    for _ in range(6):
        T.append(T[-1] @ step)
    imgs = [r.render(P, 70 + k)[0] for k, P in enumerate(T)]
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=5, faint="none")
    ms = _run(est, imgs, 0, 6)
    assert all(m.valid for m in ms), [m.reason for m in ms]
    have = ["ice_up" in m.extra for m in ms]
    assert have == [False, False, True, True, True, False], have
    for m, P in zip(ms, T[1:]):
        if "ice_up" in m.extra:
            roll, pitch = up_to_tilt(m.extra["ice_up"])
            true_yaw, true_pitch, true_roll = matrix_to_euler_zyx(P[:3, :3])
            assert abs(np.degrees(pitch - true_pitch)) < 0.5 and abs(np.degrees(roll - true_roll)) < 0.5
    # the table carries it: ice_roll, ice_pitch, read back as the same normal
    back = as_written("camera", camera_row(ms[3]))
    assert np.allclose(back.extra["ice_up"], ms[3].extra["ice_up"] / np.linalg.norm(ms[3].extra["ice_up"]), atol=1e-7)
    assert "ice_up" not in as_written("camera", camera_row(ms[0])).extra


def test_integrate_holds_roll_and_pitch_to_the_measured_tilt():
    """Steps biased by 0.05 deg of pitch each (a camera over rough ice): integrated, the pitch drifts
    by the sum; with a level tilt measured at each step the filter holds it at bias (1 - g) / g, and
    the heading is untouched.  A rejected step's tilt is not used."""
    bias = np.radians(0.05)
    level = tilt_to_up(0.0, 0.0)

    def steps(yaw_deg):
        T = se3(euler_zyx_to_matrix(np.radians(yaw_deg), bias, 0.0), [0.05, 0.0, 0.0])
        return [Motion(0.1 * k, 0.1 * (k + 1), T.copy(), extra={"ice_up": level}) for k in range(1000)]

    ypr = lambda traj: np.degrees(matrix_to_euler_zyx(traj.poses[-1][:3, :3]))  # noqa: E731
    assert np.isclose(ypr(integrate(steps(0.0), 0.0, tilt_gain=0.0))[1], 50.0)
    yaw, pitch, roll = ypr(integrate(steps(0.0), 0.0, tilt_gain=0.1))
    assert np.isclose(pitch, 0.05 * 0.9 / 0.1, atol=1e-9) and abs(roll) < 1e-9 and abs(yaw) < 1e-9
    yaw, pitch, roll = ypr(integrate(steps(0.1), 0.0, tilt_gain=0.1))  # turning: the heading is the steps'
    assert abs(yaw - 100.0) < 0.01 and abs(pitch) < 0.5 and abs(roll) < 0.5
    bad = [Motion(0.0, 0.1, steps(0.0)[0].T, extra={"ice_up": tilt_to_up(0.3, 0.3)}, valid=False, reason="x")]
    assert np.allclose(integrate(bad, 0.0, tilt_gain=1.0).poses[-1][:3, :3], np.eye(3))


def test_a_level_vehicle_spinning_under_sloping_ice_keeps_its_heading():
    """Turning on the spot, exactly, under ice sloping 8 deg: the measured tilt against the ice turns
    with the vehicle (the slope seen from the body).  The filter pulls roll and pitch to it; the
    heading must still be the sum of the turns, not the turns about the slope's normal."""
    slope, step = np.radians(8.0), np.radians(0.5)
    motions = []
    for k in range(720):  # 360 deg
        heading = step * (k + 1)
        # the ice's normal (toward the ice, up = -z in the body) tilted by the slope toward north, in the body
        up_world = np.array([np.sin(slope), 0.0, -np.cos(slope)])
        up_body = euler_zyx_to_matrix(heading, 0.0, 0.0).T @ up_world
        motions.append(Motion(0.1 * k, 0.1 * (k + 1), se3(euler_zyx_to_matrix(step, 0.0, 0.0), [0, 0, 0]),
                              extra={"ice_up": up_body}))
    traj = integrate(motions, 0.0, tilt_gain=0.1)
    yaws = np.unwrap([matrix_to_euler_zyx(P[:3, :3])[0] for P in traj.poses])
    assert np.abs(yaws - step * np.arange(721)).max() < 1e-9
    tilt = np.degrees(np.abs([matrix_to_euler_zyx(P[:3, :3])[1:] for P in traj.poses[100:]]))
    assert tilt.max() > 6.0  # the filter did follow the ice (its job: roll and pitch against the ice)


@pytest.fixture(scope="module")
def fwd():
    w = IceWorld("frazil", 5, [])
    spec = camera_spec(CameraConfig(id="fwd", tilt_deg=0))
    return w, spec, CameraRenderer(w, spec, seed=1)


def test_a_forward_camera_sees_the_ice_in_its_upper_half_only():
    """Features go only where a level forward camera's rays rise toward the ice (the lower half sees
    water); an up camera loses no pixel."""
    from icenav.camera.odometry import with_ice_view

    K = camera_spec(CameraConfig(id="c")).intrinsics
    m = with_ice_view(None, K, rotation_body_camera(0.0), np.radians(5.0))
    # down the central column (radial distortion leaves it straight) 5 deg above the horizon is
    # f tan(5 deg) rows above the principal point
    row, col = K.cy - K.fx * np.tan(np.radians(5.0)), int(round(K.cx))
    assert m[: int(row) - 1, col].max() == 0 and m[int(row) + 2:, col].min() == 255
    assert m[:40].max() == 0 and m[-40:].min() == 255  # the top rows see ice, the bottom ones water
    assert with_ice_view(None, K, rotation_body_camera(np.pi / 2), np.radians(5.0)) is None
    static = np.zeros((K.height, K.width), np.uint8)
    static[:10, :10] = 255
    assert with_ice_view(static, K, rotation_body_camera(np.pi / 2), np.radians(5.0)) is static


def test_forward_camera_turns_over_the_ice_plane(fwd):
    """The ice is above a forward camera's optical axis, not in front of it: the plane model still
    applies to the rays that meet it (before 2026-12-24 every forward pair was rejected as "the ice
    plane is not in front of the camera").  Rendered frazil ice, relief on, a 1 deg turn: 0.997 deg
    as a turn (1.017 with the plane's translation free, 0.949 so without relief).  A 0.1 m surge moves the far, grazing ice by a few px at most and comes
    out 7-31 % long with 0.3-0.4 deg of false yaw (benchmarks/camera_reference.py has the missions)."""
    w, spec, r = fwd
    a, b = _pair(w, r, (0.0, 0.0, np.radians(1.0)), 0)
    for method in ("homography", "auto"):
        m = CameraOdometry(spec.intrinsics, spec.T_body_sensor, method).estimate(a, b, 0.0, 0.1, 2.5)
        assert m.valid and m.scale_known and m.extra["model"] == "rotation", m.reason
        assert abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]) - 1.0) < 0.05
        assert np.linalg.norm(m.T[:3, 3]) < 0.02


def test_true_step_length_keeps_direction_and_rotation_and_takes_the_truths_length():
    """The dissertation's convention for a camera without scale (Table 11): unit-length steps with the
    right direction and rotation, given the true lengths, integrate to the truth; rejected pairs and a
    step without translation are left alone."""
    from icenav.core.types import Trajectory
    from icenav.evaluation.metrics import dissertation_errors, with_true_step_length

    t = np.arange(0.0, 21.0)
    yaw = np.radians(3.0) * t
    pos = np.cumsum([[0.3 * np.cos(a), 0.3 * np.sin(a), 0.0] for a in yaw], axis=0)
    truth = Trajectory(t, [se3(euler_zyx_to_matrix(a, 0, 0), p) for a, p in zip(yaw, pos)])
    motions = []
    for k in range(20):
        T = truth.relative(k, k + 1)
        T[:3, 3] /= np.linalg.norm(T[:3, 3])  # direction only, as the essential matrix gives it
        motions.append(Motion(t0=t[k], t1=t[k + 1], T=T, scale_known=False))
    motions[5] = Motion.rejected(t[5], t[6], "too few tracks")
    motions[6] = Motion(t0=t[6], t1=t[7], T=se3(euler_zyx_to_matrix(0.1, 0, 0), [0.0, 0.0, 0.0]))
    fixed = with_true_step_length(motions, truth)
    assert fixed[5] is motions[5] and fixed[6] is motions[6] and not motions[0].scale_known
    for k in (0, 4, 7, 19):
        assert fixed[k].scale_known and np.allclose(fixed[k].T, truth.relative(k, k + 1))
    ok = [m if k not in (5, 6) else Motion(t0=t[k], t1=t[k + 1], T=truth.relative(k, k + 1))
          for k, m in enumerate(fixed)]
    e = dissertation_errors(integrate(ok, 0.0, tilt_gain=0.0), truth)
    assert e.max_accumulated["x"].metres_or_deg < 1e-9 and e.max_accumulated["y"].metres_or_deg < 1e-9


def test_fit_turn_recovers_a_turn_about_the_body_origin_from_noiseless_points():
    """A camera 0.4 m ahead of the body origin moves when the body turns on the spot: the turn's map
    over the plane includes that motion, and fit_turn inverts it exactly."""
    from icenav.camera.plane import fit_turn, turn_homography

    T_bc = se3(rotation_body_camera(np.pi / 2), [0.4, 0.0, -0.1])
    n, d = np.array([0.0, 0.0, 1.0]), 2.4
    R_b = euler_zyx_to_matrix(np.radians(2.0), np.radians(0.3), np.radians(-0.2))
    rng = np.random.default_rng(3)
    x0 = rng.uniform(-0.6, 0.6, (60, 2))
    q = np.column_stack([x0, np.ones(60)]) @ turn_homography(R_b, T_bc, n, d).T
    x1 = q[:, :2] / q[:, 2:3]
    R, rms, cov = fit_turn(x0, x1, n, d, T_bc)
    assert np.allclose(R, R_b, atol=1e-9) and rms < 1e-10
    # the lever arm matters: the same turn about the camera's own centre maps the points elsewhere
    q_c = np.column_stack([x0, np.ones(60)]) @ (T_bc[:3, :3].T @ R_b @ T_bc[:3, :3]).T
    assert np.abs(q_c[:, :2] / q_c[:, 2:3] - x1).max() > 1e-3


@pytest.mark.parametrize("mot,model", [((0.0, 0.0, np.radians(0.5)), "rotation"), ((0.05, 0.0, 0.0), "homography")])
def test_a_pair_that_only_turned_is_fitted_as_a_turn(up, mot, model):
    """GRIC picks the 3-parameter turn when the tracks show no translation, the plane when they do."""
    w, spec, r = up
    a, b = _pair(w, r, mot, 3)
    m = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", rotation_model="on").estimate(a, b, 0.0, 0.1, 2.5)
    assert m.valid and m.extra["model"] == model
    # an up camera's default (auto) leaves turns to the plane, which holds them too
    m_auto = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography").estimate(a, b, 0.0, 0.1, 2.5)
    assert m_auto.valid and m_auto.extra["model"] == "homography"
    assert abs(np.degrees(matrix_to_euler_zyx(m_auto.T[:3, :3])[0] - mot[2])) < 0.01
    assert abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0] - mot[2])) < 0.01
    if model == "rotation":
        assert np.allclose(m.T[:3, 3], 0.0)
    else:
        assert np.linalg.norm(m.T[:2, 3] - mot[:2]) < 0.003


def test_the_aperture_problem_is_weighed_out_of_the_plane_fit():
    """A stripe's window informs only across it: ``aperture.whitening`` gives it little weight along the
    stripe and an isotropic blob's window weight both ways.  In the plane fit, tracks slid along their
    stripes by the same 3 px (LK leaves them where their start put them) pull the unweighted fit's
    rotation off; whitened, the fit recovers the true motion."""
    from icenav.camera import aperture
    from icenav.camera.plane import fit_plane_motion

    yy, xx = np.mgrid[0:200, 0:200].astype(np.float32)
    img = 128 + 60 * np.sin(yy / 3.0)  # horizontal stripes
    img[100:, 100:] = 128 + 60 * np.sin(yy[100:, 100:] / 3.0) * np.sin(xx[100:, 100:] / 3.0)  # texture both ways
    T = aperture.structure_tensor(img.astype(np.uint8), 21)
    w = aperture.whitening(T, np.array([[50.0, 50.0], [150.0, 150.0]]), floor=0.05)
    stripe, blob = w
    assert stripe[0] < 0.3 * stripe[2] and abs(stripe[1]) < 0.05 * stripe[2]  # weight across (y), little along (x)
    assert 0.5 < blob[0] / blob[2] < 2.0
    assert np.mean((w[:, 0] ** 2 + w[:, 1] ** 2 + w[:, 2] ** 2 + w[:, 1] ** 2) / 2) == pytest.approx(1.0)  # mean information 1

    rng = np.random.default_rng(3)
    n, d, f = np.array([0.0, 0.0, 1.0]), 2.5, 500.0
    x0 = rng.uniform(-0.4, 0.4, (200, 2))
    X0 = np.column_stack([x0, np.ones(200)]) * d
    R = euler_zyx_to_matrix(np.radians(1.0), 0.0, 0.0)
    t = np.array([0.05, 0.02, 0.0])
    X1 = X0 @ R.T + t
    x1 = X1[:, :2] / X1[:, 2:3] + rng.normal(0, 0.2 / f, (200, 2))
    striped = x0[:, 1] > 0  # half the tracks lie on stripes along x
    x1[striped, 0] += 3.0 / f  # ... and slid along them
    white = np.tile([1.0, 0.0, 1.0], (200, 1))
    white[striped] = [0.05, 0.0, 1.0]
    yaw_err, surge_err = {}, {}
    for name, wt in (("plain", None), ("whitened", white)):
        fit = fit_plane_motion(x0, x1, n, d, [(np.eye(3), np.zeros(3))], np.radians(5), 1 / f, whiten=wt)
        yaw_err[name] = abs(np.degrees(np.arctan2(fit.R[1, 0], fit.R[0, 0])) - 1.0)
        surge_err[name] = abs(fit.t[0] - t[0])
        # the slid tracks are off, plainly; whitened, only along their stripes, where they say they cannot tell
        assert (fit.rms > 0.5 / f) if wt is None else (fit.rms < 0.3 / f)
    assert yaw_err["plain"] > 0.05 and yaw_err["whitened"] < 0.25 * yaw_err["plain"], yaw_err  # 0.085 / 0.017 deg
    assert surge_err["plain"] > 0.01 and surge_err["whitened"] < 0.002, surge_err  # 20 / 0.8 mm


def test_track_whitening_is_off_by_default_and_auto_is_for_a_forward_camera():
    from icenav.config import CameraOdometryConfig

    K = camera_spec(CameraConfig(id="c", tilt_deg=90)).intrinsics
    on = {elev: CameraOdometry(K, se3(rotation_body_camera(np.radians(elev)), [0.4, 0, 0]), "homography",
                               track_whitening=None)._whiten for elev in (0.0, 30.0, 60.0, 90.0)}
    assert on == {0.0: True, 30.0: True, 60.0: False, 90.0: False}
    forced = CameraOdometry(K, se3(rotation_body_camera(np.pi / 2), [0.4, 0, 0]), "homography", track_whitening=True)
    off = CameraOdometry(K, se3(rotation_body_camera(0.0), [0.4, 0, 0]), "homography")
    assert forced._whiten and not off._whiten and CameraOdometryConfig().params()["track_whitening"] is False


def test_rotation_model_auto_is_on_for_cameras_looking_less_than_45_deg_up():
    from icenav.camera.odometry import _rotation_model_on

    assert _rotation_model_on("auto", rotation_body_camera(0.0))
    assert _rotation_model_on("auto", rotation_body_camera(np.radians(30.0)))
    assert not _rotation_model_on("auto", rotation_body_camera(np.radians(60.0)))
    assert not _rotation_model_on("auto", rotation_body_camera(np.pi / 2))
    assert _rotation_model_on("on", rotation_body_camera(np.pi / 2)) and not _rotation_model_on("off", np.eye(3))
    with pytest.raises(ConfigError, match="rotation_model 'sometimes'"):
        _rotation_model_on("sometimes", np.eye(3))


def test_sway_heave_rate_auto_holds_a_forward_cameras_sway_and_leaves_an_up_cameras_fit_free():
    from icenav.camera.odometry import FORWARD_SWAY_HEAVE_RATE, _sway_heave_rate
    from icenav.config import CameraOdometryConfig

    assert _sway_heave_rate(None, rotation_body_camera(0.0)) == FORWARD_SWAY_HEAVE_RATE
    assert _sway_heave_rate(None, rotation_body_camera(np.pi / 2)) == 0.0
    assert _sway_heave_rate(0.05, rotation_body_camera(np.pi / 2)) == 0.05 and _sway_heave_rate(0.0, rotation_body_camera(0.0)) == 0.0
    with pytest.raises(ConfigError, match="sway_heave_rate -1"):
        _sway_heave_rate(-1.0, np.eye(3))
    with pytest.raises(ValueError, match="sway_heave_rate"):
        CameraOdometryConfig(sway_heave_rate=-0.1)
    assert CameraOdometryConfig().params()["sway_heave_rate"] is None


def test_a_keyframe_keeps_only_the_features_its_first_pair_tracked(fwd):
    """Features detected on ice too faint to track are lost at the first frame: a keyframe that kept
    them measured its share left against them, and a forward camera's keyframes all expired at their
    second frame (278 tracked of 480 detected, then 175)."""
    w, spec, r = fwd
    T0 = se3(np.eye(3), [10.0, 0.0, w.ice_draft + 2.5])
    frames = [r.render(T0 @ se3(euler_zyx_to_matrix(np.radians(0.5 * k), 0, 0), [0.0, 0.0, 0.0]), k)[0] for k in range(3)]
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography")
    m = est.estimate(frames[0], frames[1], 0.0, 0.1, 2.5, index=1)
    assert m.valid, m.reason
    kf = est._kf
    assert kf is not None and kf.frames == 1 and len(kf.pts) == len(kf.pts_n) == len(kf.last)
    assert np.isfinite(kf.last).all()  # every feature it holds was tracked
    m2 = est.estimate(frames[1], frames[2], 0.1, 0.2, 2.5, index=2)
    assert m2.valid and m2.extra.get("keyframe_frames") == 2, (m2.reason, m2.extra)
    assert abs(np.degrees(matrix_to_euler_zyx(m2.T[:3, :3])[0]) - 0.5) < 0.1


def test_a_turns_camera_motion_is_the_body_turn_seen_from_the_camera():
    """turn_camera_motion is the camera's point map of a body turn, inv(T_bc) inv(T) T_bc, in the
    plane fit's (R, t) convention."""
    from icenav.camera.plane import turn_camera_motion
    from icenav.core.geometry import se3_inverse

    T_bc = se3(rotation_body_camera(0.3), [0.4, 0.05, -0.1])
    R_b = euler_zyx_to_matrix(0.03, 0.01, -0.02)
    T_c = se3_inverse(T_bc) @ se3_inverse(se3(R_b, np.zeros(3))) @ T_bc
    R, t = turn_camera_motion(R_b, T_bc)
    np.testing.assert_allclose(R, T_c[:3, :3], atol=1e-12)
    np.testing.assert_allclose(t, T_c[:3, 3], atol=1e-12)


def test_a_turn_next_to_an_ice_deformation_is_not_over_read():
    """The up camera sits 0.4 m ahead of the turn axis, so turning on the spot it translates, and the
    yaw-only missions' 0.45 m ice deformation beside the spin gives parallax that the homography takes
    partly into the rotation.  The epipolar refit of the rotation (``parallax_refit``) holds whatever
    the depths: 5 deg turns at 12 headings, mean yaw error over-read without it, within noise with it."""
    from icenav.sim.mission import build
    from icenav.sim.scenarios import scenario

    m = build(scenario("yaw-platelet-up"))
    spec, w = m.cameras[0], m.world
    assert any(a.kind == "ice-deformation" for a in w.anomalies)
    r = CameraRenderer(w, spec, seed=0)
    turn = np.radians(5.0)
    err = {True: [], False: []}
    for j in range(0, 360, 30):
        T0 = se3(euler_zyx_to_matrix(np.radians(j), 0, 0), [0.0, 0.0, w.ice_draft + 2.5])
        a, b = r.render(T0, j)[0], r.render(T0 @ se3(euler_zyx_to_matrix(turn, 0, 0), [0, 0, 0]), j + 1)[0]
        for on in (True, False):
            mo = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", parallax_refit=on).estimate(a, b, 0.0, 1.0, 2.5)
            assert mo.valid
            if on:
                assert mo.extra["parallax"] == "epipolar" and mo.extra["parallax_yaw_sd_deg"] < 0.008
            err[on].append(matrix_to_euler_zyx(mo.T[:3, :3])[0] / turn - 1)
    off, on = 100 * np.mean(err[False]), 100 * np.mean(err[True])
    assert off > 0.1 and abs(on) < 0.08, (off, on)
