"""Sonar odometry: rigid fit, ground mapping, lk-rigid on rendered fans with known motion, rejections."""

import csv

import numpy as np
import pytest
from conftest import tiny_config

from icenav.core.errors import ConfigError, DatasetError
from icenav.core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, se3
from icenav.core.types import Trajectory
from icenav.evaluation.metrics import dissertation_errors
from icenav.io.dataset import Dataset
from icenav.io.tum import read_tum
from icenav.pipeline import run_sonar_odometry
from icenav.sim.mission import simulate
from icenav.sim.sonar import SonarRenderer, SonarSpec
from icenav.sim.world import IceWorld
from icenav.sonar.geometry import SonarGeometry, flat_ice_points, polar_to_ground, project_to_polar
from icenav.sonar.odometry import make_estimator
from icenav.sonar.rigid import fit_rigid, hypotheses_needed, ransac_rigid


def test_weighted_svd_recovers_exact_rigid_transform():
    rng = np.random.default_rng(0)
    p = rng.uniform(-5, 5, (50, 2))
    a = 0.37
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    t = np.array([1.5, -0.7])
    q = p @ R.T + t
    R2, t2 = fit_rigid(p, q, rng.uniform(0.1, 1.0, 50))
    assert np.allclose(R2, R, atol=1e-12) and np.allclose(t2, t, atol=1e-12)
    # 3-D too (the same equations), and never a reflection
    P = rng.normal(size=(20, 3))
    R3 = euler_zyx_to_matrix(0.3, -0.2, 0.5)
    R3e, t3e = fit_rigid(P, P @ R3.T + [1, 2, 3])
    assert np.allclose(R3e, R3, atol=1e-12) and np.isclose(np.linalg.det(R3e), 1)


def test_ransac_ignores_outliers():
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 10, (200, 2))
    a = -0.02
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    q = p @ R.T + [0.25, 0.03] + rng.normal(0, 0.005, (200, 2))
    q[:60] = rng.uniform(0, 10, (60, 2))  # 30 % garbage
    R2, t2, inl = ransac_rigid(p, q, 0.03, 300, rng)
    assert inl[60:].mean() > 0.95 and inl[:60].mean() < 0.1
    assert abs(np.arctan2(R2[1, 0], R2[0, 0]) - a) < 1e-3 and np.allclose(t2, [0.25, 0.03], atol=3e-3)


def test_adaptive_ransac_stops_early_and_agrees_with_scoring_every_hypothesis():
    """With 90 % inliers six hypotheses are enough (log(1 - 0.9999) / log(1 - 0.9^2) = 5.6): stopping
    there gives the answer scoring all 300 gives."""
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 10, (400, 2))
    a = 0.015
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    q = p @ R.T + [0.1, -0.2] + rng.normal(0, 0.005, (400, 2))
    q[:40] = rng.uniform(0, 10, (40, 2))
    fast = ransac_rigid(p, q, 0.03, 300, np.random.default_rng(0))
    full = ransac_rigid(p, q, 0.03, 300, np.random.default_rng(0), confidence=1.0)
    np.testing.assert_allclose(fast[0], full[0], atol=1e-12)
    np.testing.assert_allclose(fast[1], full[1], atol=1e-12)
    assert np.array_equal(fast[2], full[2]) and fast[2][40:].mean() > 0.95
    # 30 % inliers: ~98 hypotheses needed (of the 300 drawn), and it still finds them
    q[:280] = rng.uniform(0, 10, (280, 2))
    assert 97 < hypotheses_needed(0.3, 0.9999) < 98 and 5 < hypotheses_needed(0.9, 0.9999) < 6
    R3, _, inl3 = ransac_rigid(p, q, 0.03, 300, np.random.default_rng(0))
    assert inl3[280:].mean() > 0.9 and abs(np.arctan2(R3[1, 0], R3[0, 0]) - a) < 2e-3


def test_polar_to_ground_inverts_the_projection():
    g = SonarGeometry.blueview_p900_45()
    T = np.eye(4)
    T[:3, :3] = g.R_body_sonar  # level sonar at the origin, ice 2.35 m above
    P = flat_ice_points(g, T, -2.35)
    ok = np.isfinite(P[..., 0])
    rows, cols = project_to_polar(g, T, P[ok])
    xy, valid = polar_to_ground(g, rows, cols, 2.35)
    assert valid.all() and np.abs(xy - P[ok][:, :2]).max() < 1e-6


@pytest.fixture(scope="module")
def frazil():
    w = IceWorld("frazil", 5, [])
    return w, SonarRenderer(w, SonarSpec(), seed=1)


@pytest.mark.parametrize("dx,dy,dyaw_deg", [(0.25, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 1.0), (0.2, 0.05, 0.8)])
def test_lk_rigid_recovers_known_motion_to_sub_bin(frazil, dx, dy, dyaw_deg):
    w, r = frazil
    g = r.spec.geometry
    est = make_estimator("lk-rigid", g)
    T0 = se3(np.eye(3), [10.0, 0.0, w.ice_draft + 2.5])
    T1 = T0 @ se3(euler_zyx_to_matrix(np.radians(dyaw_deg), 0, 0), [dx, dy, 0])
    a, _ = r.render(T0, 0)
    b, _ = r.render(T1, 1)
    m = est.estimate(a, b, 0.0, 0.5, 2.5 + g.position[2])
    assert m.valid, m.reason
    half_bin = g.range_resolution / 2
    assert abs(m.T[0, 3] - dx) < half_bin and abs(m.T[1, 3] - dy) < half_bin
    beam = np.degrees(np.median(np.diff(g.bearings)))
    assert abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]) - dyaw_deg) < beam
    assert m.inliers > 100 and list(m.axes) == [True, True, False, False, False, True]
    assert np.all(np.diag(m.covariance) > 0)


def test_bad_pairs_are_rejected_with_reasons(frazil):
    w, r = frazil
    g = r.spec.geometry
    est = make_estimator("lk-rigid", g)
    rng = np.random.default_rng(0)
    noise = [np.clip(rng.rayleigh(6, (g.n_bins, g.n_beams)), 0, 255).astype(np.uint8) for _ in range(2)]
    black = np.zeros((g.n_bins, g.n_beams), np.uint8)
    a, _ = r.render(se3(np.eye(3), [10.0, 0.0, w.ice_draft + 2.5]), 0)
    far, _ = r.render(se3(np.eye(3), [60.0, 7.0, w.ice_draft + 2.5]), 1)
    cases = {"noise": (noise[0], noise[1]), "black": (black, black), "black-second": (a, black),
             "different places": (a, far), "wrong size": (a, a[:100])}
    for k, (i0, i1) in cases.items():
        m = est.estimate(i0, i1, 1.0 + len(k), 2.0 + len(k), 2.35)
        assert not m.valid and m.reason, k
    assert not est.estimate(a, a, 0.0, 1.0, float("nan")).valid


def test_unknown_method_is_a_config_error():
    with pytest.raises(ConfigError, match="lk-rigid"):
        make_estimator("magic", SonarGeometry.blueview_p900_45())


def test_pipeline_writes_csv_and_tum(tmp_path, tiny_dataset):
    res = run_sonar_odometry(tiny_dataset, tmp_path / "run")
    rows = list(csv.DictReader(open(res["csv"])))
    ds = Dataset(tiny_dataset)
    assert len(rows) == len(ds.sensors["fls"]) - 1 and set(rows[0]) == {
        "t0", "t1", "dx", "dy", "dyaw", "inliers", "tracked", "residual", "covariance", "valid", "reason"}
    tr = read_tum(res["tum"])
    assert len(tr) == len(ds.sensors["fls"]) and np.allclose(tr.poses[0], np.eye(4))
    assert not (tmp_path / "run" / "odometry" / "fls.csv.partial").exists()


def test_the_table_records_every_parameter_and_knows_when_it_is_out_of_date(tmp_path, tiny_dataset):
    """The config beside the table holds every parameter the estimator ran with (the fan-width
    defaults resolved), so a cached table made by another default is recognised as such."""
    import yaml

    from icenav.pipeline import odometry_out_of_date

    g = Dataset(tiny_dataset).sensors["fls"].geometry
    run_sonar_odometry(tiny_dataset, tmp_path / "run", params={"fb_max": 0.8})
    meta = tmp_path / "run" / "odometry" / "fls.config.yaml"
    saved = yaml.safe_load(meta.read_text())
    assert saved["fb_max"] == 0.8 and saved["parameters"]["fb_max"] == 0.8  # as given, and as run
    assert isinstance(saved["parameters"]["win"], int) and "blur_sigma" in saved["parameters"]["prep"]
    assert odometry_out_of_date(tmp_path / "run", "fls", make_estimator("lk-rigid", g, fb_max=0.8)) is None
    why = odometry_out_of_date(tmp_path / "run", "fls", make_estimator("lk-rigid", g, fb_max=0.8, blur_sigma=2.5))
    assert why == "parameters changed: prep.blur_sigma"
    assert odometry_out_of_date(tmp_path / "nowhere", "fls", make_estimator("lk-rigid", g)) == "no table"
    del saved["parameters"]
    meta.write_text(yaml.safe_dump(saved))
    assert "before its parameters were recorded" in odometry_out_of_date(tmp_path / "run", "fls", make_estimator("lk-rigid", g))
    for name in ("phase-correlation", "farneback", "ecc"):  # every method says what it runs with
        assert make_estimator(name, g).parameters()


def test_ice_out_of_view_is_flagged_not_integrated(tmp_path):
    from icenav.config import EventConfig

    cfg = tiny_config(distance=12.0, sonar_rate=2.0)
    cfg.cameras = []
    cfg.world.ice = "frazil"
    cfg.trajectory.events = [EventConfig(kind="ice-out-of-view", start=6.0, duration=12.0, mode="descend", depth=18.0, ramp=2.0)]
    ds = simulate(cfg, tmp_path / "deep")
    res = run_sonar_odometry(ds, tmp_path / "run")
    rows = list(csv.DictReader(open(res["csv"])))
    t = np.array([float(r["t1"]) for r in rows])
    valid = np.array([r["valid"] == "1" for r in rows])
    deep = (t > 9.0) & (t < 15.0)
    assert not valid[deep].any() and valid[t < 5.0].mean() > 0.9
    assert all(r["reason"] for r, d in zip(rows, deep) if d)


def test_dissertation_metrics_on_known_drift():
    t = np.arange(0, 201.0)
    truth = Trajectory(t, [se3(np.eye(3), [0.5 * s, 0.0, 5.0]) for s in t])
    # estimate: 2 % short in x, drifting 1 m sideways by the end, yaw off by 0.5 deg at the end
    est = Trajectory(t, [se3(euler_zyx_to_matrix(np.radians(0.5) * s / 200, 0, 0), [0.49 * s, s / 200, 0.0]) for s in t])
    e = dissertation_errors(est, truth)
    assert np.isclose(e.distance, 100.0)
    assert np.isclose(e.max_accumulated["x"].metres_or_deg, 2.0) and np.isclose(e.max_accumulated["x"].percent, 2.0)
    assert np.isclose(e.max_accumulated["y"].percent, 1.0)
    assert np.isclose(e.max_accumulated["yaw"].metres_or_deg, 0.5) and e.max_accumulated["yaw"].percent is None
    assert np.isclose(e.frame_to_frame["x"].metres_or_deg, 0.01, atol=1e-4)
    assert e.outside_truth == 0 and e.as_dict()["poses_outside_truth"] == 0


def test_dissertation_metrics_judge_only_where_the_truth_is():
    """A spin's estimate that starts before the truth and ends after it (a truth sampled at another
    sensor's stamps) is judged from its first covered pose to its last, not against the truth held
    at its ends; with no overlap the error says what covers what."""
    from icenav.core.errors import EvaluationError

    t = np.arange(0.0, 72.05, 0.1)  # 5 deg/s spin, exact
    spin = lambda ts: Trajectory(ts, [se3(euler_zyx_to_matrix(np.radians(5.0 * s), 0, 0), [0, 0, 5.0]) for s in ts])  # noqa: E731
    truth = spin(np.arange(0.15, 71.9, 0.2))  # another sensor's stamps, 0.15-71.75 s
    e = dissertation_errors(spin(t), truth)
    assert e.outside_truth == 5 and e.max_accumulated["yaw"].metres_or_deg < 1e-6, e  # 0, 0.1 and 71.8-72.0 s
    assert np.isclose(e.rotation_deg, 5.0 * (71.7 - 0.2), atol=1e-6)  # judged from 0.2 to 71.7 s
    with pytest.raises(EvaluationError, match="covers 0 of the estimate's"):
        dissertation_errors(spin(t + 100.0), truth)


@pytest.mark.parametrize("method", ["farneback", "ecc", "phase-correlation"])
def test_other_methods_recover_a_surge_and_reject_noise(frazil, method):
    w, r = frazil
    g = r.spec.geometry
    est = make_estimator(method, g)
    T0 = se3(np.eye(3), [30.0, 0.0, w.ice_draft + 2.5])
    step = 0.05 if method == "ecc" else 0.25  # image alignment without features needs small steps
    a, _ = r.render(T0, 10)
    b, _ = r.render(T0 @ se3(np.eye(3), [step, 0.0, 0.0]), 11)
    m = est.estimate(a, b, 10.0, 10.5, 2.5 + g.position[2])
    assert m.valid, m.reason
    assert abs(m.T[0, 3] - step) < 0.02 and abs(m.T[1, 3]) < 0.02
    assert abs(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0])) < 0.2
    silent = [r.render(T0, k, no_returns=True)[0] for k in (12, 13)]
    assert not est.estimate(silent[0], silent[1], 12.0, 12.5, 2.35).valid
    black = np.zeros_like(a)
    assert not est.estimate(black, black, 14.0, 14.5, 2.35).valid


def test_gaussian_peak_fit_is_exact_on_a_gaussian_peak():
    from icenav.sonar.odometry.phase import _gaussian_peak

    for centre in (-0.45, -0.2, 0.0, 0.13, 0.4):
        v = [np.exp(-0.5 * ((k - centre) / 1.7) ** 2) for k in (-1, 0, 1)]
        assert abs(_gaussian_peak(*v) - centre) < 1e-9


def test_phase_correlation_sub_pixel_on_partly_decorrelated_speckle(frazil):
    """Surge-and-sway pairs at four places: the Gaussian peak fit keeps the sway within 12 mm rms and
    the yaw within 0.12 deg rms (cv2.phaseCorrelate's 5x5 centroid locked to whole 2 cm pixels here:
    24 mm and 0.20 deg)."""
    w, r = frazil
    g = r.spec.geometry
    est = make_estimator("phase-correlation", g)
    errs = []
    for k, x0 in enumerate((30.0, 36.0, 42.0, 48.0)):
        T0 = se3(np.eye(3), [x0, 0.0, w.ice_draft + 2.5])
        a, _ = r.render(T0, 20 + 2 * k)
        b, _ = r.render(T0 @ se3(np.eye(3), [0.2, 0.05, 0.0]), 21 + 2 * k)
        m = est.estimate(a, b, 20.0 + k, 20.5 + k, 2.5 + g.position[2])
        assert m.valid, m.reason
        errs.append((m.T[0, 3] - 0.2, m.T[1, 3] - 0.05, np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0])))
    rms = np.sqrt((np.array(errs) ** 2).mean(0))
    assert rms[0] < 0.005 and rms[1] < 0.012 and rms[2] < 0.12, rms


@pytest.mark.parametrize("noise_model", ["pixel", "plane"])
def test_metric_back_end_recovers_an_exact_motion_from_exact_tracks(noise_model):
    """Ice points seen in the polar image before and after a known body motion (flat ice, lever arm
    included): both refits return that motion; the pixel-noise refit also from a start 0.5 deg and
    5 cm off."""
    from icenav.sonar.odometry.tracks import FitParams, _gauss_newton_rigid, _pixel_information, motion_from_tracks

    g = SonarGeometry.blueview_p900_45()
    alt = 2.35
    Tb0 = se3(np.eye(3), [0.0, 0.0, 0.0])
    motion = se3(euler_zyx_to_matrix(np.radians(0.8), 0, 0), [0.2, -0.07, 0.0])
    Ts0, Ts1 = Tb0 @ g.T_body_sensor, Tb0 @ motion @ g.T_body_sensor
    ice_z = Ts0[2, 3] - alt
    P = flat_ice_points(g, Ts0, ice_z)[::7, ::5].reshape(-1, 3)
    P = P[np.isfinite(P[:, 0])]
    r0, c0 = project_to_polar(g, Ts0, P)
    r1, c1 = project_to_polar(g, Ts1, P)
    ok = (r0 >= 0) & (c0 >= 0) & (r1 >= 0) & (c1 >= 0)
    a0, a1 = np.column_stack([c0, r0])[ok], np.column_stack([c1, r1])[ok]
    m = motion_from_tracks(g, a0, a1, np.ones(len(a0)), alt, FitParams(noise_model=noise_model),
                           np.random.default_rng(0), 0.0, 0.5)
    assert m.valid, m.reason
    assert np.abs(m.T[:2, 3] - motion[:2, 3]).max() < 1e-6
    assert abs(matrix_to_euler_zyx(m.T[:3, :3])[0] - np.radians(0.8)) < 1e-8
    if noise_model == "pixel":
        q0, _ = polar_to_ground(g, a0[:, 1], a0[:, 0], alt)
        q1, _ = polar_to_ground(g, a1[:, 1], a1[:, 0], alt)
        R_true, t_true = fit_rigid(q0, q1)
        th = np.arctan2(R_true[1, 0], R_true[0, 0]) + np.radians(0.5)
        R_off = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        L = _pixel_information(g, q0, q1, a1, np.ones(len(q0)), alt, R_off, t_true + 0.05)
        R, t = _gauss_newton_rigid(q0, q1, L, R_off, t_true + 0.05)
        assert np.abs(R - R_true).max() < 1e-9 and np.abs(t - t_true).max() < 1e-9


def test_the_altitude_gradient_of_the_ground_projection_is_its_derivative():
    g = SonarGeometry.blueview_p900_45()
    rows, cols = np.linspace(50, 700, 40), np.linspace(5, 250, 40)
    for alt in (1.5, 2.35, 4.0):
        q, ok, grad = polar_to_ground(g, rows, cols, alt, altitude_gradient=True)
        qp, _ = polar_to_ground(g, rows, cols, alt + 1e-5)
        qm, _ = polar_to_ground(g, rows, cols, alt - 1e-5)
        assert ok.sum() > 10
        assert np.abs(grad - (qp - qm) / 2e-5)[ok].max() < 1e-7


def test_the_relief_term_removes_the_error_of_ice_off_the_plane():
    """Exact tracks of ice with 0.2 m of relief seen before and after a surge with a slight turn: the
    flat-plane fit is off by millidegrees (the tilted fan projects raised ice to the wrong range and
    bearing), the fit whose error ellipses carry the relief (``relief_sigma``) recovers the motion;
    on flat ice both are exact."""
    from icenav.sonar.odometry.tracks import FitParams, motion_from_tracks

    g = SonarGeometry.blueview_p900_45()
    alt = 2.35
    motion = se3(euler_zyx_to_matrix(np.radians(0.4), 0, 0), [0.1, 0.01, 0.0])
    Ts0, Ts1 = g.T_body_sensor, motion @ g.T_body_sensor

    def errors(amp, relief_sigma):
        P = flat_ice_points(g, Ts0, Ts0[2, 3] - alt)[::7, ::5].reshape(-1, 3)
        P = P[np.isfinite(P[:, 0])].copy()
        P[:, 2] += amp * (np.sin(1.3 * P[:, 0] + 0.4) * np.cos(1.7 * P[:, 1]) + 0.5 * np.sin(0.9 * P[:, 1] + 1.0))
        r0, c0 = project_to_polar(g, Ts0, P)
        r1, c1 = project_to_polar(g, Ts1, P)
        ok = (r0 >= 0) & (c0 >= 0) & (r1 >= 0) & (c1 >= 0)
        a0, a1 = np.column_stack([c0, r0])[ok], np.column_stack([c1, r1])[ok]
        fit = FitParams(relief_sigma=relief_sigma, ransac_threshold=0.2, max_residual=1.0)
        m = motion_from_tracks(g, a0, a1, np.ones(len(a0)), alt, fit, np.random.default_rng(0), 0.0, 0.5)
        assert m.valid, m.reason
        dyaw = matrix_to_euler_zyx(m.T[:3, :3])[0] - np.radians(0.4)
        return np.abs(m.T[:2, 3] - motion[:2, 3]).max(), abs(np.degrees(dyaw))

    for sigma in (0.0, 1.0):
        t_err, yaw_err = errors(0.0, sigma)
        assert t_err < 1e-6 and yaw_err < 1e-6, (sigma, t_err, yaw_err)
    t_flat, yaw_flat = errors(0.2, 0.0)
    t_relief, yaw_relief = errors(0.2, 1.0)
    assert yaw_flat > 3e-3 and t_flat > 3e-4, (t_flat, yaw_flat)  # 7 mdeg, 0.8 mm
    assert yaw_relief < 0.05 * yaw_flat and t_relief < 0.1 * t_flat, (t_relief, yaw_relief)


def test_block_jackknife_covariance_is_the_spread_of_errors_the_blocks_share():
    """400 ice-plane points in 8 blocks, a known rigid motion, 400 draws of errors: with an error common
    to each block (1 cm) the jackknife's covariance matches the fits' real spread on every axis (measured
    1.02 / 1.23 / 1.40 of it for x / y / yaw: the delete-one jackknife errs high) while the least-squares
    covariance of the residuals, which treats the points as independent, is 2-3 % of it; with
    independent errors only both match (jackknife 0.97-1.03)."""
    from icenav.sonar.odometry.base import rigid_fit_covariance
    from icenav.sonar.odometry.tracks import _gauss_newton_rigid, block_jackknife_covariance, spatial_blocks

    rng = np.random.default_rng(4)
    n = 400
    a = np.column_stack([rng.uniform(0, 255, n), rng.uniform(0, 740, n)])  # polar (col, row)
    blocks = spatial_blocks(a, 2, 4)
    assert np.bincount(blocks).tolist() == [50] * 8
    q0 = np.column_stack([3 + a[:, 1] / 740 * 12, (a[:, 0] - 127.5) / 127.5 * 4])
    th, t = 0.01, np.array([0.2, -0.05])
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    L = np.repeat(np.eye(2)[None], n, axis=0)
    for shared in (0.01, 0.0):
        errs, jk, ls = [], [], []
        for _ in range(400):
            e = rng.normal(0, 0.002, (n, 2)) + rng.normal(0, shared, (8, 2))[blocks]
            q1 = q0 @ R.T + t + e
            Rf, tf = _gauss_newton_rigid(q0, q1, L, R, t)
            errs.append([tf[0] - t[0], tf[1] - t[1], np.arctan2(Rf[1, 0], Rf[0, 0]) - th])
            jk.append(np.diag(block_jackknife_covariance(q0, q1, L, Rf, tf, blocks)))
            res = q0 @ Rf.T + tf - q1
            ls.append(np.diag(rigid_fit_covariance(q0, Rf, np.ones(n), float((res * res).sum() / (2 * n)))))
        real = np.var(np.array(errs), axis=0)
        ratio_jk, ratio_ls = np.mean(jk, axis=0) / real, np.mean(ls, axis=0) / real
        assert np.all((ratio_jk > 0.75) & (ratio_jk < 1.6)), (shared, ratio_jk)
        if shared:
            assert np.all(ratio_ls < 0.25), ratio_ls
        else:
            assert np.all((ratio_ls > 0.8) & (ratio_ls < 1.25)), ratio_ls


def test_the_jackknife_raises_a_pairs_covariance_only_where_its_regions_disagree():
    """Exact tracks: the covariance is the fit's own with and without the jackknife; the same tracks with
    a bearing error shared by each block of the fan: the yaw sd with the jackknife is several times
    the fit's, and covers the error the blocks made."""
    from icenav.sonar.odometry.tracks import FitParams, motion_from_tracks, spatial_blocks

    g = SonarGeometry.blueview_p900_45()
    alt = 2.35
    motion = se3(euler_zyx_to_matrix(np.radians(0.8), 0, 0), [0.2, -0.07, 0.0])
    Ts0, Ts1 = g.T_body_sensor, motion @ g.T_body_sensor
    P = flat_ice_points(g, Ts0, Ts0[2, 3] - alt)[::7, ::5].reshape(-1, 3)
    P = P[np.isfinite(P[:, 0])]
    r0, c0 = project_to_polar(g, Ts0, P)
    r1, c1 = project_to_polar(g, Ts1, P)
    ok = (r0 >= 0) & (c0 >= 0) & (r1 >= 0) & (c1 >= 0)
    a0, a1 = np.column_stack([c0, r0])[ok], np.column_stack([c1, r1])[ok]

    def fitted(a1_, blocks):
        fit = FitParams(jackknife_blocks=blocks, ransac_threshold=0.2, max_residual=1.0)
        m = motion_from_tracks(g, a0, a1_, np.ones(len(a0)), alt, fit, np.random.default_rng(0), 0.0, 0.5)
        assert m.valid, m.reason
        return m

    on, off = fitted(a1, (2, 4)), fitted(a1, (1, 1))
    assert np.array_equal(on.covariance, off.covariance)
    rng = np.random.default_rng(1)
    yaw_sd, yaw_err = {}, []
    for k in range(20):
        a1e = a1.copy()
        a1e[:, 0] += rng.normal(0, 0.3, 8)[spatial_blocks(a0, 2, 4)] + rng.normal(0, 0.05, len(a1))
        on, off = fitted(a1e, (2, 4)), fitted(a1e, (1, 1))
        yaw_sd.setdefault("on", []).append(np.sqrt(on.covariance[5, 5]))
        yaw_sd.setdefault("off", []).append(np.sqrt(off.covariance[5, 5]))
        yaw_err.append(matrix_to_euler_zyx(on.T[:3, :3])[0] - np.radians(0.8))
    on_sd, off_sd = np.sqrt(np.mean(np.square(yaw_sd["on"]))), np.sqrt(np.mean(np.square(yaw_sd["off"])))
    real = np.sqrt(np.mean(np.square(yaw_err)))
    assert on_sd > 3 * off_sd, (on_sd, off_sd)
    assert 0.6 < on_sd / real < 2.0 and off_sd < 0.5 * real, (on_sd, off_sd, real)


def test_a_cross_slope_of_the_ice_is_fitted_with_the_motion_and_not_read_as_yaw():
    """Exact tracks of ice sloping 5 % across the fan, seen before and after a 0.25 m surge: the fit on
    the level plane reads 21 mdeg of yaw, the fit with the cross slope recovers the motion and the slope;
    on level ice it is exact; in a turn (more than ``ice_slope_max_turn`` deg per m) no slope is fitted."""
    from icenav.sonar.odometry.tracks import FitParams, motion_from_tracks

    g = SonarGeometry.blueview_p900_45()
    alt = 2.35

    def fitted(motion, slope, sigma):
        Ts0, Ts1 = g.T_body_sensor, motion @ g.T_body_sensor
        P = flat_ice_points(g, Ts0, Ts0[2, 3] - alt)[::5, ::4].reshape(-1, 3)
        P = P[np.isfinite(P[:, 0])].copy()
        P[:, 2] += slope * P[:, 1]  # z down: ice nearer the sonar to starboard
        r0, c0 = project_to_polar(g, Ts0, P)
        r1, c1 = project_to_polar(g, Ts1, P)
        ok = (r0 >= 0) & (c0 >= 0) & (r1 >= 0) & (c1 >= 0)
        a0, a1 = np.column_stack([c0, r0])[ok], np.column_stack([c1, r1])[ok]
        fit = FitParams(ice_slope_sigma=sigma, relief_sigma=0.0, jackknife_blocks=(1, 1), ransac_threshold=0.5,
                        max_residual=1.0)
        m = motion_from_tracks(g, a0, a1, np.ones(len(a0)), alt, fit, np.random.default_rng(0), 0.0, 0.5)
        assert m.valid, m.reason
        yaw_err = np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0] - matrix_to_euler_zyx(motion[:3, :3])[0]) * 1e3
        return m, abs(yaw_err), np.abs(m.T[:2, 3] - motion[:2, 3]).max()

    surge = se3(np.eye(3), [0.25, 0.0, 0.0])
    m, yaw_plain, _ = fitted(surge, 0.05, 0.0)
    assert yaw_plain > 15 and "ice_slope" not in m.extra, yaw_plain
    m, yaw_err, t_err = fitted(surge, 0.05, 0.3)
    assert yaw_err < 0.25 and t_err < 1e-4 and abs(m.extra["ice_slope"] - 0.05) < 1e-3, (yaw_err, t_err, m.extra)
    m, yaw_err, t_err = fitted(surge, 0.0, 0.3)
    assert yaw_err < 1e-4 and t_err < 1e-6 and abs(m.extra["ice_slope"]) < 1e-6
    m, _, _ = fitted(se3(euler_zyx_to_matrix(np.radians(1.0), 0, 0), [0.25, 0.0, 0.0]), 0.05, 0.3)
    assert "ice_slope" not in m.extra  # 1 deg over 0.25 m: a turn


def test_refining_tracks_across_beams_takes_out_the_bilinear_turn_bias():
    """Rendered first-year turns on the spot, 64 deg at 0.8 and at 0.88 deg per pair: OpenCV's bilinear LK
    reads one short and the other long (measured 0.9980 / 1.0021 of the turn), the refinement on frames
    upsampled twice across the beams reads both right (1.0006 / 1.0001)."""
    from icenav.config import SimulationConfig, SonarOdometryConfig
    from icenav.core.geometry import rot_z
    from icenav.sim.mission import sonar_spec

    world = IceWorld("first-year", 0, [], ice_draft=3.0)
    spec = sonar_spec(SimulationConfig().sonar)
    renderer = SonarRenderer(world, spec, seed=1)
    alt = 2.5 + float(spec.geometry.position[2])
    ratios = {}
    for step, n in ((0.8, 80), (0.88, 73)):
        frames = [renderer.render(se3(rot_z(np.radians(step * k)), [0.0, 0.0, world.ice_draft + 2.5]), k)[0]
                  for k in range(n + 1)]
        for factor in (1, 2):
            est = make_estimator("lk-rigid", spec.geometry, **SonarOdometryConfig(upsample_refine=factor).params())
            yaws = []
            for k in range(n):
                m = est.estimate(frames[k], frames[k + 1], 0.2 * k, 0.2 * (k + 1), alt)
                assert m.valid, m.reason
                yaws.append(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]))
            ratios[step, factor] = np.mean(yaws) / step
    assert ratios[0.88, 1] - ratios[0.8, 1] > 0.003, ratios
    assert abs(ratios[0.88, 2] - ratios[0.8, 2]) < 0.0015 and abs(ratios[0.8, 2] - 1) < 0.0012 \
        and abs(ratios[0.88, 2] - 1) < 0.0012, ratios
    with pytest.raises(ValueError, match="upsample_refine"):
        SonarOdometryConfig(method="farneback", upsample_refine=2)


def test_unknown_sonar_noise_model_is_a_clear_error():
    with pytest.raises(ConfigError, match="noise_model"):
        make_estimator("lk-rigid", SonarGeometry.blueview_p900_45(), noise_model="pixels")


def _sway_tracks(monkeypatch, **params):
    """lk-rigid's tracks over rendered flat, noise-free first-year ice while the sonar sways 10.5 mm
    (what a 1 deg turn moves it, 0.6 m ahead of the body origin), beside where the ice truly went:
    (LK row displacement, true row displacement) of every track."""
    import icenav.sonar.odometry.lk_rigid as lk_module

    world = IceWorld("first-year", 3, [], relief_scale=0.0)
    spec = SonarSpec(noise_floor=0.0, ringing=0.0)
    g = spec.geometry
    r = SonarRenderer(world, spec, seed=3)
    z = world.ice_draft + 2.5
    poses = [se3(euler_zyx_to_matrix(np.pi / 2, 0, 0), [50.0 + 0.0105 * i, 0.0, z]) for i in range(3)]
    frames = [r.render(T, i)[0] for i, T in enumerate(poses)]
    seen = []
    real = lk_module.motion_from_tracks
    monkeypatch.setattr(lk_module, "motion_from_tracks", lambda g_, a0, a1, *a, **k: seen.append((a0, a1)) or real(g_, a0, a1, *a, **k))
    est = make_estimator("lk-rigid", g, **params)
    lk, truth = [], []
    for i in range(2):
        est.estimate(frames[i], frames[i + 1], 0.2 * i, 0.2 * i + 0.2, 2.5 + float(g.T_body_sensor[2, 3]))
        a0, a1 = seen[-1]
        P = flat_ice_points(g, poses[i] @ g.T_body_sensor, world.ice_draft)
        rows, cols = np.round(a0[:, 1]).astype(int), np.round(a0[:, 0]).astype(int)
        # the ice point under each track's start (cell centre), and where it is seen next
        r0, c0 = project_to_polar(g, poses[i] @ g.T_body_sensor, P[rows, cols])
        r1, _ = project_to_polar(g, poses[i + 1] @ g.T_body_sensor, P[rows, cols])
        ok = np.isfinite(r1) & (r0 >= 0) & (r1 >= 0)
        lk.append((a1[:, 1] - a0[:, 1])[ok])
        truth.append((r1 - r0)[ok])
    return np.concatenate(lk), np.concatenate(truth)


def test_sub_bin_range_motion_is_tracked_at_its_size(monkeypatch):
    """A sway moves the ice by -0.15..+0.15 range bins across the fan.  With the light blur alone
    (0.5 px) LK reads those sub-bin motions 13 % too long (the range speckle is critically sampled),
    and the fit turns that into yaw: 1 deg turns measured 0.5 % short.  A 1.0 px range blur reads them
    within 5 %; the default 1.3 px (best on the translating reference missions) 5-8 % short.  Part of
    the over-reading was the sensor-fixed range envelope: with each row divided by its mean (the
    default ``range_profile``) the light blur reads 5 % long."""

    def slope(**params):
        lk, truth = _sway_tracks(monkeypatch, **params)
        assert np.abs(truth).max() > 0.1
        return float(np.sum(lk * truth) / np.sum(truth * truth))

    assert slope(range_blur_sigma=0.5, range_profile=False) > 1.08
    assert 0.95 < slope(range_blur_sigma=1.0, range_profile=False) < 1.06
    assert 0.9 < slope(range_profile=False) < 0.97
    assert 1.02 < slope(range_blur_sigma=0.5) < 1.08
    assert 0.9 < slope() < 0.97


def test_run_config_and_estimator_agree_on_the_range_blur():
    from icenav.config import RunConfig
    from icenav.sonar.odometry.tracks import PrepParams

    assert RunConfig().sonar.range_blur_sigma == PrepParams().range_blur_sigma
    assert RunConfig().sonar.range_profile is None and PrepParams().range_profile  # None: the method's own
    for method, on in (("lk-rigid", True), ("farneback", True), ("phase-correlation", True), ("ecc", False)):
        est = make_estimator(method, SonarGeometry.blueview_p900_45(), **RunConfig().sonar.params())
        assert (est.p.prep if hasattr(est, "p") else est.prep).range_profile is on
    from icenav.config import SonarOdometryConfig
    from icenav.sonar.odometry.tracks import FitParams

    assert RunConfig().sonar.relief_sigma is None and FitParams().relief_sigma == 0.15
    for method in ("lk-rigid", "farneback", "ecc"):
        cfg = SonarOdometryConfig(method=method, relief_sigma=0.05, jackknife_blocks=[3, 2], ice_slope_sigma=0.0)
        fit = (lambda e: e.p.fit if hasattr(e, "p") else e.fit)(make_estimator(method, SonarGeometry.blueview_p900_45(), **cfg.params()))
        assert (fit.relief_sigma, tuple(fit.jackknife_blocks), fit.ice_slope_sigma) == (0.05, (3, 2), 0.0)
    assert FitParams().jackknife_blocks == (2, 4) and FitParams().ice_slope_sigma == 0.03
    with pytest.raises(ValueError, match="jackknife_blocks"):
        SonarOdometryConfig(jackknife_blocks=[2, -1])


def test_sonar_odometry_command_validates_and_records_its_options(tmp_path, tiny_dataset):
    import yaml
    from typer.testing import CliRunner

    from icenav.cli import app

    runner = CliRunner()

    def run(name, *options):
        return runner.invoke(app, ["odometry", "sonar", str(tiny_dataset), "--out", str(tmp_path / name), *options])

    for name, options, key, value in (("a", ["--range-blur", "0.8"], "range_blur_sigma", 0.8),
                                      ("c", ["--no-range-profile"], "range_profile", False),
                                      ("d", ["--relief-sigma", "0"], "relief_sigma", 0),
                                      ("f", ["--ice-slope-sigma", "0"], "ice_slope_sigma", 0)):
        r = run(name, *options)
        assert r.exit_code == 0, r.output
        assert yaml.safe_load((tmp_path / name / "odometry" / "fls.config.yaml").read_text())[key] == value
    for name, options, key in (("b", ["--range-blur", "-1"], "range_blur_sigma"),
                               ("e", ["--relief-sigma", "0.1", "--method", "phase-correlation"], "relief_sigma"),
                               ("g", ["--ice-slope-sigma", "0.1", "--method", "phase-correlation"], "ice_slope_sigma")):
        r = run(name, *options)
        assert r.exit_code != 0 and key in r.output and len(r.output.strip().splitlines()) == 1, r.output


@pytest.mark.parametrize("sx, sy", [(0.0, 1.3), (0.5, 0.0), (0.0, 0.0)])
def test_a_zero_blur_on_either_axis_is_no_blur_there(sx, sy):
    """A blur along one axis leaves a frame that varies only along the other untouched."""
    from icenav.sonar.odometry.tracks import PrepParams, prepare, static_mask

    g = SonarGeometry.blueview_p900_45()
    rng = np.random.default_rng(0)
    p = PrepParams(blur_sigma=sx, range_blur_sigma=sy, flatten_sigma=0.0, range_profile=False)
    across = np.tile(rng.integers(0, 255, g.n_beams).astype(np.uint8), (g.n_bins, 1))  # varies across beams only
    along = np.tile(rng.integers(0, 255, (g.n_bins, 1)).astype(np.uint8), (1, g.n_beams))  # along range only
    if sx == 0:
        assert np.array_equal(prepare(across, p, static_mask(g, p))[0], across)
    if sy == 0:
        assert np.array_equal(prepare(along, p, static_mask(g, p))[0], along)


def test_range_profile_division_removes_a_sensor_fixed_range_envelope():
    """A texture under a range envelope comes out with every lit row at one mean level, unchanged in
    its shape across beams; rows without returns are not amplified past the floor."""
    from icenav.sonar.odometry.tracks import PrepParams, _divide_range_profile, static_mask

    g = SonarGeometry.blueview_p900_45()
    p = PrepParams()
    fixed = static_mask(g, p)
    rng = np.random.default_rng(1)
    texture = rng.uniform(0.5, 1.5, (g.n_bins, g.n_beams))
    rows = np.arange(g.n_bins)
    envelope = np.where(rows < 400, 20.0 + 60.0 * np.exp(-rows / 150.0), 0.5)  # lit to row 400, then water
    img = envelope[:, None] * texture
    out = _divide_range_profile(img, fixed, p.signal_min)
    cols = fixed.any(axis=0)
    means = out[:, cols].mean(axis=1)
    lit = envelope > p.signal_min
    np.testing.assert_allclose(means[lit], means[lit].mean(), rtol=1e-4)
    np.testing.assert_allclose(out[lit] / means[lit, None], img[lit] / img[lit][:, cols].mean(axis=1)[:, None], rtol=1e-5)
    np.testing.assert_allclose(out[~lit], img[~lit] / 0.05, rtol=1e-5)  # water: divided by the floor only
    assert make_estimator("lk-rigid", g, range_profile=True).p.prep.range_profile  # reachable by name


def test_the_near_edge_shows_the_height_of_the_ice_the_fan_sees():
    """Rendered level first-year ice at 2.0 and 2.6 m above the sonar: the near edge's height follows the
    0.6 m change to 2 cm (measured 0.588) and sits the documented ~0.08 m short (0.077 / 0.090); a keel
    0.4 m deep right above the vehicle (what the altimeter reads) is outside the fan and does not move it;
    a black frame and a narrow fan give None."""
    from icenav.sim.anomalies import Anomaly, _circle
    from icenav.sonar.geometry import near_edge_height

    spec = SonarSpec()
    g = spec.geometry
    keel = Anomaly(1, "ice-deformation", (0.0, 0.0), [_circle(0.0, 0.0, 1.2)], None, 0.4, "dome", 3.0)
    heights = {}
    for name, anomalies in (("level", []), ("keel above", [keel])):
        world = IceWorld("first-year", 2, anomalies)
        if anomalies:
            assert world.relief_at(np.array([0.0]), np.array([0.0]))[0] > 0.2  # what an altimeter at the origin reads
        r = SonarRenderer(world, spec, seed=4)
        for h in (2.0, 2.6):
            z = world.ice_draft + h - float(g.T_body_sensor[2, 3])  # the sonar h below the ice
            heights[name, h] = np.mean([near_edge_height(r.render(se3(euler_zyx_to_matrix(0.3 * k, 0, 0), [0.0, 0.0, z]), k)[0], g)
                                        for k in range(3)])
    for name in ("level", "keel above"):
        assert abs(heights[name, 2.6] - heights[name, 2.0] - 0.6) < 0.02, heights
        for h in (2.0, 2.6):
            assert 0.04 < h - heights[name, h] < 0.12, heights
    assert abs(heights["keel above", 2.0] - heights["level", 2.0]) < 0.02, heights
    assert near_edge_height(np.zeros((g.n_bins, g.n_beams), np.uint8), g) is None
    narrow = SonarGeometry.blueview_p900_45(n_beams=40)
    assert near_edge_height(np.full((narrow.n_bins, narrow.n_beams), 50, np.uint8), narrow) is None


def test_a_turn_on_the_spot_under_a_keel_is_fitted_at_the_height_the_fan_sees():
    """Turns on the spot (1 deg per pair) over level first-year ice, the altitude given 0.25 m short (an
    altimeter under a keel): at that altitude the turns read 0.5 % short; with the near-edge refit
    (edge_min_turn, default on) they read right, and the pair says which height it used."""
    from icenav.config import SonarOdometryConfig
    from icenav.core.geometry import rot_z

    world = IceWorld("first-year", 0, [])
    spec = SonarSpec()
    g = spec.geometry
    r = SonarRenderer(world, spec, seed=1)
    frames = [r.render(se3(rot_z(np.radians(k)), [0.0, 0.0, world.ice_draft + 2.5]), k)[0] for k in range(13)]
    wrong = 2.5 + float(g.T_body_sensor[2, 3]) - 0.25
    ratio = {}
    for name, turn in (("off", 0.0), ("on", None)):
        est = make_estimator("lk-rigid", g, **SonarOdometryConfig(edge_min_turn=turn).params())
        yaws = []
        for k in range(12):
            m = est.estimate(frames[k], frames[k + 1], 0.2 * k, 0.2 * (k + 1), wrong)
            assert m.valid, m.reason
            assert ("edge_altitude" in m.extra) == (name == "on")
            yaws.append(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]))
        ratio[name] = np.mean(yaws)
    assert ratio["off"] < 0.996, ratio  # measured 0.9948
    assert abs(ratio["on"] - 1.0) < 0.003, ratio  # measured 1.0013
    with pytest.raises(ValueError, match="edge_min_turn"):
        SonarOdometryConfig(method="farneback", edge_min_turn=20)


def test_frames_at_most_takes_a_fast_sonars_frames_at_the_rate_the_estimators_are_tuned_for():
    from icenav.sonar.odometry.base import frames_at_most

    rng = np.random.default_rng(3)
    t10 = 0.041 + 0.1 * np.arange(200) + rng.uniform(-0.004, 0.004, 200)  # 10 Hz with jitter
    k = frames_at_most(t10, 2.5)
    assert k[0] == 0 and np.all(np.diff(k) == 4) and np.all(np.diff(t10[k]) >= 0.38)
    t2 = 0.041 + 0.5 * np.arange(50) + rng.uniform(-0.004, 0.004, 50)  # a 2 Hz sonar keeps every frame
    assert np.array_equal(frames_at_most(t2, 2.5), np.arange(50))
    for off in (0, None):
        assert np.array_equal(frames_at_most(t10, off), np.arange(200))
    gap = np.r_[t10[:10], t10[10:] + 3.0]  # 3 s without frames: the first one after the gap is taken
    assert 10 in frames_at_most(gap, 2.5)
    # a function of the stamps so far: a longer stream takes the same frames at its start
    assert np.array_equal(frames_at_most(t10[:101], 2.5), k[k <= 100])
    assert len(frames_at_most(t10[:1], 2.5)) == 1 and len(frames_at_most([], 2.5)) == 0


def test_a_10hz_sonar_is_paired_four_frames_apart(tmp_path):
    """Sonar odometry, batch and the run's chunks, on a 10 Hz sonar at 0.5 m/s: pairs 0.4 s apart by
    default ("auto": 0.2 m steps; the table, config.yaml and the trajectory say so), every frame with
    max_rate 0; a chunk of the stream gives the rows of the whole; a corrupt frame that is taken makes
    rejected pairs naming it, one that is not taken is never read.  A 2 Hz sonar at 0.1 m/s is paired
    2 s apart."""
    import yaml

    from icenav.config import RunConfig
    from icenav.io.files import read_yaml
    from icenav.io.odometry import read_sonar_odometry
    from icenav.io.tables import read_csv
    from icenav.pipeline import odometry_out_of_date, sonar_pairing
    from icenav.streaming import odometry_rows

    cfg = tiny_config(distance=2.0, sonar_rate=10.0, seed=4)
    cfg.cameras = []
    ds = simulate(cfg, tmp_path / "ds")
    n = len(Dataset(ds).sensors["fls"])
    res = run_sonar_odometry(ds, tmp_path / "run")
    rows = read_sonar_odometry(res["csv"])
    dt = np.array([m.t1 - m.t0 for m in rows])
    f = res["frames"]
    assert f["auto"] and 2.3 < f["max_rate"] < 2.7 and (f["taken"], f["of"]) == (len(rows) + 1, n), f
    assert np.all((dt > 0.38) & (dt < 0.5)) and all(m.valid for m in rows)
    assert read_yaml(tmp_path / "run" / "odometry" / "fls.config.yaml")["frames"] == f
    assert len(read_tum(res["tum"])) == len(rows) + 1
    every = run_sonar_odometry(ds, tmp_path / "every", max_rate=0)
    assert every["pairs"] == n - 1 and every["frames"]["taken"] == n
    # a cached table of other paired frames is out of date (sonar_pairing: what a run would pair now)
    est = make_estimator("lk-rigid", Dataset(ds).sensors["fls"].geometry)
    auto, all_ = sonar_pairing(ds), sonar_pairing(ds, max_rate=0)
    assert auto == f and all_["taken"] == n
    assert odometry_out_of_date(tmp_path / "run", "fls", est, auto) is None
    assert odometry_out_of_date(tmp_path / "run", "fls", est) is None  # frames not asked about
    why = odometry_out_of_date(tmp_path / "every", "fls", est, auto)
    assert why == f"frames paired changed: {n} frames (every frame), now {f['taken']} frames at most {f['max_rate']:g} Hz", why
    meta = tmp_path / "every" / "odometry" / "fls.config.yaml"
    saved = read_yaml(meta)
    del saved["frames"]  # a table from before the frames were recorded paired all its rows' frames
    meta.write_text(yaml.safe_dump(saved))
    assert odometry_out_of_date(tmp_path / "every", "fls", est, all_) is None
    assert odometry_out_of_date(tmp_path / "every", "fls", est, auto) == \
        f"frames paired changed: {n} frames, now {f['taken']} frames at most {f['max_rate']:g} Hz"
    whole = read_csv(res["csv"])[1]
    for first in (1, 2, len(whole)):
        assert odometry_rows(ds, RunConfig(), 0, "fls", first, first + 1) == [whole[first - 1]]
    (ds / "fls" / "000008.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")  # taken (every 4th frame)
    (ds / "fls" / "000009.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")  # not taken
    broken = read_sonar_odometry(run_sonar_odometry(Dataset(ds, check_images=False), tmp_path / "broken")["csv"])
    bad = [m for m in broken if not m.valid]
    assert len(broken) == len(rows) and len(bad) == 2 and all(m.reason.startswith("frame 8: ") for m in bad)
    slow = tiny_config(distance=1.0, sonar_rate=2.0, seed=4)
    slow.cameras, slow.trajectory.speed = [], 0.1
    res = run_sonar_odometry(simulate(slow, tmp_path / "slow"), tmp_path / "slow-run")
    dt = np.array([m.t1 - m.t0 for m in read_sonar_odometry(res["csv"])])
    assert 0.45 < res["frames"]["max_rate"] < 0.6 and len(dt) >= 3 and np.all((dt > 1.6) & (dt < 2.1)), (res["frames"], dt)
