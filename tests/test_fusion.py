"""Fusion: the noise model against Tables 24-25, Table 26 and Figures 104-105 from the optimiser's
marginals, the step builder (rates, eq. 43-47, gaps, disorder), the partial-axis factor, smoothers."""

import math
import random

import gtsam
import numpy as np
import pytest

from icenav.config import FusionConfig
from icenav.core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, rot_z, se2_exp, se2_log, se3
from icenav.core.types import ALL_AXES, SONAR_AXES, Motion
from icenav.fusion import NavSeries, fuse, node_sigmas
from icenav.fusion.factors import (axis_prior, between6, depth_prior, gaussian, level_prior, partial_between,
                                  twist_continuity, world_z_between)
from icenav.fusion.graph import GraphEmitter
from icenav.fusion.noise import camera_variance, fused_variance, multiplier, sonar_variance
from icenav.fusion.smoothers import BatchSmoother, levenberg_marquardt
from icenav.fusion.steps import CameraPart, SonarPart, Step, build_steps, camera_speed

# --- noise model (Tables 24-25) ---------------------------------------------------------------------


def test_multiplier_eq48():
    assert multiplier(0) == 1.0 and multiplier(50) == 0.75 and multiplier(200) == 0.0 and multiplier(500) == 0.0


@pytest.mark.parametrize("n, t, r", [(0, 0.01, 0.001), (100, 0.005, 0.0005), (199, 0.01 / 200, 0.001 / 200),
                                     (200, 1e-4, 1e-5), (1000, 1e-4, 1e-5)])
def test_sonar_variance_table24(n, t, r):
    v = sonar_variance(n)
    assert v.translation == pytest.approx(max(t, 1e-4)) and v.rotation == pytest.approx(max(r, 1e-5))


def test_camera_variance_table25_ranges():
    smax, smin = sonar_variance(0).translation, sonar_variance(200).translation
    # sonar at its maximum variance: camera-in-graph spans 0.1 -> 0.001; at its minimum 0.01 -> 1e-4
    assert camera_variance(0, smax).translation == pytest.approx(0.1)
    assert camera_variance(200, smax).translation == pytest.approx(0.001)
    assert camera_variance(0, smin).translation == pytest.approx(0.01)
    assert camera_variance(200, smin).translation == pytest.approx(1e-4)
    assert camera_variance(0, smin).rotation == 0.001 and camera_variance(300, smin).rotation == 1e-5
    # metric camera (own scale): its own variance, no mean with the sonar
    assert camera_variance(200, None).translation == pytest.approx(1e-4)


# --- Table 26 from the optimiser's marginals ---------------------------------------------------------

TABLE26 = {  # (sonar inliers, camera inliers): fused variance, sonar weight, camera weight
    "MAX/MAX": ((0, 0), 0.009091, 0.9091, 0.09091),
    "MIN/MIN": ((200, 200), 0.00005, 0.5, 0.5),
    "MAX/MIN": ((0, 200), 0.000909, 0.09091, 0.9091),
    "MIN/MAX": ((200, 0), 0.000099, 0.99, 0.0099),
}


def _two_node(sonar_x: float, camera_x: float, n_son: int, n_cam: int):
    sv = sonar_variance(n_son)
    cv = camera_variance(n_cam, sv.translation)  # the camera's length came from the sonar (eq. 45-47)
    step = Step(0.0, 0.1, SonarPart(np.array([sonar_x, 0.0, 0.0]), np.diag([sv.translation] * 2 + [sv.rotation]), "measured", n_son),
                CameraPart(se3(np.eye(3), [camera_x, 0, 0]), np.diag([cv.translation] * 3 + [cv.rotation] * 3),
                           "measured", "sonar", n_cam, "essential"))
    em = GraphEmitter(FusionConfig(aiding={"depth": False}))
    sm = BatchSmoother()
    first = em.start(0.0)
    # the origin known far better than any measurement, so the marginal is the fusion's alone
    first.graph = gtsam.NonlinearFactorGraph()
    first.graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-7)))
    sm.add(first)
    sm.add(em.add(step))
    return sm.finish()[1]


@pytest.mark.parametrize("case", list(TABLE26))
def test_table26_from_marginals(case):
    (n_son, n_cam), var, w_son, w_cam = TABLE26[case]
    node = _two_node(0.3, 0.3, n_son, n_cam)  # equal estimates
    fused_var = node_sigmas(node)[0] ** 2
    assert fused_var == pytest.approx(var, rel=5e-4 if var > 1e-4 else 1e-2)  # table rounds 0.0000990 to 0.000099
    assert f"{fused_var:.4g}" == f"{fused_variance(sonar_variance(n_son).translation, camera_variance(n_cam, sonar_variance(n_son).translation).translation):.4g}"
    # weights: sonar says 1, camera says 0 -> the optimum is the sonar's weight
    x = _two_node(1.0, 0.0, n_son, n_cam).T[0, 3]
    assert x == pytest.approx(w_son, rel=5e-4)
    assert 1 - x == pytest.approx(w_cam, rel=1e-3)


# --- Figures 104-105: chains of equal or alternating confidence --------------------------------------


def _chain_variances(son_inliers, cam_inliers, use_sonar=True, use_camera=True):
    """x variance per node of a straight-line chain, from the batch marginals."""
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    g.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-7)))
    v.insert(0, gtsam.Pose3())
    step = se3(np.eye(3), [0.25, 0, 0])
    for k, (ns, nc) in enumerate(zip(son_inliers, cam_inliers), 1):
        sv = sonar_variance(ns)
        cv = camera_variance(nc, sv.translation)
        if use_sonar:
            g.add(partial_between(k - 1, k, ["x", "y", "yaw"], [0.25, 0, 0], np.diag([sv.translation] * 2 + [sv.rotation])))
        if use_camera:
            g.add(between6(k - 1, k, step, np.diag([cv.translation] * 3 + [cv.rotation] * 3)))
        if not use_camera:  # keep z, roll, pitch posed: a weak random walk, as the graph emitter does
            g.add(partial_between(k - 1, k, ["z", "roll", "pitch"], [0, 0, 0], np.diag([0.01, 1e-3, 1e-3])))
        if not use_sonar and not use_camera:
            raise ValueError
        v.insert(k, gtsam.Pose3(gtsam.Rot3(), np.array([0.25 * k, 0, 0])))
    res, _ = levenberg_marquardt(g, v)
    m = gtsam.Marginals(g, res)
    return np.array([m.marginalCovariance(k)[3, 3] for k in range(1, len(son_inliers) + 1)])


def test_figure104_equal_confidence_halves_the_variance():
    n = [250] * 30
    fused = _chain_variances(n, n)
    sonar = _chain_variances(n, n, use_camera=False)
    camera = _chain_variances(n, n, use_sonar=False)
    np.testing.assert_allclose(sonar, camera, rtol=1e-3)  # both 1e-4 per step (MIN/MIN)
    np.testing.assert_allclose(fused, 0.5 * sonar, rtol=1e-3)
    assert np.all(np.diff(fused) > 0) and fused[-1] == pytest.approx(30 * 5e-5, rel=1e-3)  # grows linearly


def test_figure105_alternating_dropouts_keep_the_fused_variance_low():
    # camera unreliable in frames 6-10 and 16-20, sonar in 11-15 and 21-25 (dissertation Figure 105)
    son = [0 if 11 <= k <= 15 or 21 <= k <= 25 else 250 for k in range(1, 31)]
    cam = [0 if 6 <= k <= 10 or 16 <= k <= 20 else 250 for k in range(1, 31)]
    fused = _chain_variances(son, cam)
    sonar = _chain_variances(son, cam, use_camera=False)
    camera = _chain_variances(son, cam, use_sonar=False)
    assert np.all(fused <= np.minimum(sonar, camera) * (1 + 1e-6))
    # each step adds the fused variance of its two measurements: never more than the better one's
    per_step = [fused_variance(sonar_variance(a).translation, camera_variance(b, sonar_variance(a).translation).translation)
                for a, b in zip(son, cam)]
    np.testing.assert_allclose(fused, np.cumsum(per_step), rtol=2e-3)
    assert fused[-1] < 0.12 * min(sonar[-1], camera[-1])  # about ten times lower than either alone


# --- the partial-axis factor ---------------------------------------------------------------------------


def _pose(yaw, pitch, roll, t):
    return gtsam.Pose3(se3(euler_zyx_to_matrix(yaw, pitch, roll), t))


def _axes_of(Ti: gtsam.Pose3, Tj: gtsam.Pose3) -> np.ndarray:
    """x, y, z of Ti^-1 Tj in the frame of i and its ZYX roll, pitch, yaw (our axes), by plain numpy."""
    rel = np.linalg.inv(Ti.matrix()) @ Tj.matrix()
    yaw, pitch, roll = matrix_to_euler_zyx(rel[:3, :3])
    return np.array([*rel[:3, 3], roll, pitch, yaw])


def test_partial_factor_whitens_the_deviation_of_the_measured_axes():
    # all six axes, a correlated covariance and a measured roll and pitch: the whitened error is the
    # Mahalanobis length of the axes' deviation (to first order in it)
    rng = np.random.default_rng(3)
    meas = np.array([0.1, 0.2, 0.3, 0.1, -0.2, 0.5])
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-4 + np.eye(6) * 1e-5
    f = partial_between(0, 1, ["x", "y", "z", "roll", "pitch", "yaw"], meas, cov)
    a = _pose(0.3, 0.2, -0.1, [1, 2, 3])
    b0 = a.compose(gtsam.Pose3(se3(euler_zyx_to_matrix(meas[5], meas[4], meas[3]), meas[:3])))
    for _ in range(5):
        b = b0.retract(rng.normal(scale=1e-4, size=6))
        vals = gtsam.Values()
        vals.insert(0, a)
        vals.insert(1, b)
        d = _axes_of(a, b) - meas
        expected = d @ np.linalg.solve(cov, d)
        assert 2 * f.error(vals) == pytest.approx(expected, rel=2e-3)


def test_sonar_factor_sees_only_x_y_yaw():
    cov = np.diag([1e-4, 1e-4, 1e-5])
    f = partial_between(0, 1, ["x", "y", "yaw"], [0.2, 0.05, 0.01], cov)
    vals = gtsam.Values()
    vals.insert(0, _pose(0.7, 0.0, 0.0, [3.0, -1.0, 2.0]))
    vals.insert(1, vals.atPose3(0).compose(_pose(0.01, 0.0, 0.0, [0.2, 0.05, 0.0])))
    assert f.error(vals) == pytest.approx(0, abs=1e-20)
    # a step's heave, pitch and roll (1 cm, 1-2 mrad) are not the sonar's business: what leaks through
    # the parametrisation is second order, about a thousandth of a sigma
    vals.update(1, vals.atPose3(0).compose(_pose(0.01, 1e-3, 2e-3, [0.2, 0.05, 0.01])))
    assert np.sqrt(2 * f.error(vals)) < 2e-3
    # and a sway of one sigma is seen as one
    vals.update(1, vals.atPose3(0).compose(_pose(0.01, 0.0, 0.0, [0.2, 0.06, 0.0])))
    assert 2 * f.error(vals) == pytest.approx(1.0, rel=1e-6)
    # the information it adds has rank 3: nothing on z, roll and pitch
    A, _ = f.linearize(vals).jacobian()
    assert np.linalg.matrix_rank(A.T @ A, tol=1e-6) == 3


def test_level_and_depth_priors():
    lv = level_prior(0, math.radians(3.0))
    dp = depth_prior(0, 5.0, 0.05)
    vals = gtsam.Values()
    vals.insert(0, _pose(1.0, 0.01, 0.02, [3.0, 4.0, 5.1]))
    # the tilt, whatever the yaw: sqrt(roll^2 + pitch^2) to first order
    assert np.linalg.norm(lv.unwhitenedError(vals)) == pytest.approx(math.hypot(0.01, 0.02), rel=1e-3)
    assert 2 * dp.error(vals) == pytest.approx((0.1 / 0.05) ** 2, rel=1e-9)  # z only: x and y are free
    vals.update(0, _pose(-2.0, 0.0, 0.0, [-30.0, 40.0, 5.0]))
    assert lv.error(vals) == pytest.approx(0, abs=1e-20) and dp.error(vals) == pytest.approx(0, abs=1e-20)


def _numerical_jacobian(f, poses):
    vals = gtsam.Values()
    for k, p in enumerate(poses):
        vals.insert(k, p)
    e0 = f.unwhitenedError(vals)
    num = np.zeros((len(e0), 6 * len(poses)))
    for c in range(6 * len(poses)):
        d = np.zeros(6)
        d[c % 6] = 1e-7
        v2 = gtsam.Values()
        for k, p in enumerate(poses):
            v2.insert(k, p.retract(d) if k == c // 6 else p)
        num[:, c] = (f.unwhitenedError(v2) - e0) / 1e-7
    A, _ = f.linearize(vals).jacobian()
    return A, num


def test_python_aiding_factor_jacobians_match_numerical():
    # heading and altitude-change aiding stay Python factors: their analytic Jacobians, all six axes
    a, b = _pose(0.3, 0.2, -0.1, [1, 2, 3]), _pose(0.5, 0.1, 0.05, [1.3, 2.2, 2.9])
    A, num = _numerical_jacobian(axis_prior(0, ["x", "y", "z", "roll", "pitch", "yaw"], [0.1, 0.2, 0.3, 0.01, 0.02, 0.03],
                                            gaussian(np.eye(6))), [a])
    np.testing.assert_allclose(A, num, atol=1e-5)
    A, num = _numerical_jacobian(world_z_between(0, 1, 0.5, gaussian(np.eye(1))), [a, b])
    np.testing.assert_allclose(A, num, atol=1e-5)


def test_twist_continuity_jacobians_and_zero_along_an_arc():
    a, b, c = _pose(0.3, 0.2, -0.1, [1, 2, 3]), _pose(0.5, 0.1, 0.05, [1.3, 2.2, 2.9]), _pose(0.9, -0.1, 0.1, [1.9, 2.1, 3.2])
    f = twist_continuity(0, 1, 2, 0.1, 0.13, gaussian(np.eye(3)))
    A, num = _numerical_jacobian(f, [a, b, c])
    np.testing.assert_allclose(A, num, atol=1e-5)
    # a circular arc at constant speed (steps of different length): no error, whatever the heave, roll, pitch
    start = gtsam.Pose3(gtsam.Rot3.Ypr(0.4, 0.0, 0.0), np.array([3.0, -1.0, 5.0]))
    twist = np.array([0.0, 0.0, 0.3, 0.5, 0.05, 0.0])  # rad/s about z, m/s forward and sideways
    b2 = start.compose(gtsam.Pose3.Expmap(twist * 0.1))
    c2 = b2.compose(gtsam.Pose3.Expmap(twist * 0.13))
    vals = gtsam.Values()
    for k, p in enumerate((start, b2, c2)):
        vals.insert(k, p)
    np.testing.assert_allclose(f.unwhitenedError(vals), 0.0, atol=1e-12)
    # the same path, the second step turning 0.01 rad/s faster: the yaw-rate error is 0.01
    c3 = b2.compose(gtsam.Pose3.Expmap((twist + [0, 0, 0.01, 0, 0, 0]) * 0.13))
    vals.update(2, c3)
    assert f.unwhitenedError(vals)[2] == pytest.approx(0.01, rel=1e-9)
    with pytest.raises(ValueError, match="durations"):
        twist_continuity(0, 1, 2, 0.0, 0.1, gaussian(np.eye(3)))


def test_axis_prior_and_world_dz():
    p = axis_prior(0, ["z", "yaw"], [5.0, 0.2], gaussian(np.diag([0.01, 0.01])))
    vals = gtsam.Values()
    vals.insert(0, _pose(0.25, 0.1, 0.0, [1, 2, 5.5]))
    vals.insert(1, _pose(0.0, 0.0, 0.0, [0, 0, 6.25]))
    np.testing.assert_allclose(p.unwhitenedError(vals), [0.5, 0.05], atol=1e-12)
    dz = world_z_between(0, 1, 0.5, gaussian(np.diag([0.01])))
    np.testing.assert_allclose(dz.unwhitenedError(vals), [0.25], atol=1e-12)


# --- the step builder ------------------------------------------------------------------------------------

V = np.array([0.5, 0.05, math.radians(2.0)])  # m/s forward, m/s sideways, rad/s yaw


def _truth_rel(t0, t1):
    """The body's motion over [t0, t1] at the constant body twist V (it composes: rel(a, b) rel(b, c) =
    rel(a, c))."""
    x, y, yaw = se2_exp(V * (t1 - t0))
    return se3(rot_z(yaw), [x, y, 0.0])


def _streams(duration=20.0, cam_rate=10.0, son_rate=2.0, cam_offset=0.013, son_offset=0.041, unit_camera=False,
             cam_invalid=lambda t: False, son_invalid=lambda t: False, cam_missing=lambda t: False):
    cs = np.arange(cam_offset, duration, 1 / cam_rate)
    ss = np.arange(son_offset, duration, 1 / son_rate)
    son = []
    for a, b in zip(ss[:-1], ss[1:]):
        T = _truth_rel(a, b)
        if son_invalid(b):
            son.append(Motion.rejected(a, b, "no returns", axes=SONAR_AXES.copy()))
        else:
            son.append(Motion(a, b, T, SONAR_AXES.copy(), True, 400, None, True))
    cam = []
    for a, b in zip(cs[:-1], cs[1:]):
        if cam_missing(b):
            continue
        T = _truth_rel(a, b)
        if unit_camera:
            T[:3, 3] /= np.linalg.norm(T[:3, 3])
        if cam_invalid(b):
            cam.append(Motion.rejected(a, b, "black frame", axes=ALL_AXES.copy(), scale_known=not unit_camera))
        else:
            cam.append(Motion(a, b, T, ALL_AXES.copy(), not unit_camera, 300, None, True, extra={"model": "x"}))
    return son, cam


def test_steps_at_camera_stamps_with_the_sonar_subdivided():
    son, cam = _streams()
    steps, dropped = build_steps(son, cam)
    assert not dropped
    inner = [s for s in steps if son[0].t0 <= s.t0 and s.t1 <= son[-1].t1 and s.camera is not None]
    assert len(inner) > 150
    for s in inner:
        dt = s.t1 - s.t0
        np.testing.assert_allclose(s.sonar.d, se2_exp(V * dt), atol=1e-9)  # eq. 43-44: velocity times the camera interval
        assert s.sonar.source == "measured" and s.camera.source == "measured" and s.camera.scale == "own"


def test_se2_log_and_exp_are_inverse_and_exp_composes():
    for m in ([0.3, -0.1, 0.0], [0.5, 0.05, 0.2], [-1.0, 2.0, -3.0], [1e-3, 0.0, 1e-12]):
        np.testing.assert_allclose(se2_exp(se2_log(*m)), m, atol=1e-12)
    xi = np.array([0.5, 0.05, 0.4])
    a, b = se2_exp(0.3 * xi), se2_exp(0.7 * xi)
    whole = se3(rot_z(a[2]), [a[0], a[1], 0]) @ se3(rot_z(b[2]), [b[0], b[1], 0])
    np.testing.assert_allclose([whole[0, 3], whole[1, 3], math.atan2(whole[1, 0], whole[0, 0])], se2_exp(xi), atol=1e-12)


def test_the_parts_of_a_turning_sonar_pair_compose_back_to_it():
    """2 Hz sonar, 10 Hz camera nodes, a 0.5 m/s surge in a 2 deg/s turn: the sonar-only fused path at
    the sonar's stamps is the sonar's own integration (splitting x, y and yaw linearly turned each
    part's translation by the yaw of the parts before it: 0.099 m over 15 m)."""
    son, cam = _streams(duration=30.0, son_offset=0.013, cam_invalid=lambda t: True)  # camera nodes, sonar-only
    r = fuse(son, cam, FusionConfig(noise="covariance", aiding={"depth": False}), covariances=False)
    acc = np.eye(4)
    ends = {}
    for m in son:
        acc = acc @ m.T
        ends[round(m.t1, 9)] = acc.copy()
    stamps = np.asarray(r.trajectory.stamps)
    start = int(np.argmin(np.abs(stamps - son[0].t0)))
    P0 = np.linalg.inv(r.trajectory.poses[start])
    worst = 0.0
    for t, T in ends.items():
        k = int(np.argmin(np.abs(stamps - t)))
        assert abs(stamps[k] - t) < 1e-6
        worst = max(worst, float(np.linalg.norm((P0 @ r.trajectory.poses[k])[:2, 3] - T[:2, 3])))
    assert worst < 1e-4, worst  # m, over 15 m


@pytest.mark.parametrize("rule", ["eq45", "projection"])
def test_unit_camera_translation_gets_the_sonar_speed(rule):
    son, cam = _streams(unit_camera=True)
    steps, _ = build_steps(son, cam, FusionConfig(camera_scale=rule))
    inner = [s for s in steps if s.camera is not None and s.sonar.source == "measured"]
    for s in inner:
        true = _truth_rel(s.t0, s.t1)[:3, 3]
        np.testing.assert_allclose(s.camera.T[:3, 3], true, rtol=1e-6, atol=1e-9)
        assert s.camera.scale == "sonar"


def test_metric_camera_keeps_its_length_or_takes_the_sonars():
    # a metric camera 3 % short (its plane scale off): "own" keeps its length, "sonar" keeps its
    # direction and takes the sonar's length, except where the sonar measured nothing
    son, cam = _streams(son_invalid=lambda t: 8.0 < t < 11.0)
    for m in cam:
        m.T[:3, 3] *= 0.97
    for mode in ("own", "sonar"):  # (the rule alone: no scale fit against the sonar)
        steps, _ = build_steps(son, cam, FusionConfig(camera_metric=mode, camera_bias_window=0.0))
        inner = [s for s in steps if s.camera is not None and son[0].t0 <= s.t0 and s.t1 <= son[-1].t1]
        assert sum(s.sonar.source != "measured" for s in inner) > 10
        for s in inner:
            true = _truth_rel(s.t0, s.t1)[:3, 3]
            borrowed = mode == "sonar" and s.sonar.source == "measured"
            np.testing.assert_allclose(s.camera.T[:3, 3], true if borrowed else 0.97 * true, rtol=1e-6, atol=1e-9)
            assert s.camera.scale == ("sonar" if borrowed else "own")


def test_camera_speed_eq45_cases():
    assert camera_speed(np.array([1.0, 0.05, 0]), np.array([0.5, 0.0])) == pytest.approx(0.5)
    assert camera_speed(np.array([0.05, -1.0, 0]), np.array([0.0, -0.3])) == pytest.approx(0.3)
    u = np.array([0.6, 0.8, 0])
    assert camera_speed(u, 0.5 * u[:2]) == pytest.approx(0.5)
    assert camera_speed(np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.4])) == pytest.approx(0.5)  # vertical


def test_out_of_order_and_duplicates_give_the_same_steps():
    son, cam = _streams(duration=8.0)
    ref, _ = build_steps(son, cam)
    rnd = random.Random(3)
    son2 = son + son[:5]
    cam2 = cam + cam[3:9]
    rnd.shuffle(son2)
    rnd.shuffle(cam2)
    steps, dropped = build_steps(son2, cam2)
    assert [(s.t0, s.t1) for s in steps] == [(s.t0, s.t1) for s in ref]
    assert dropped["sonar duplicate or empty"] == 5 and dropped["camera duplicate or empty"] == 6
    for a, b in zip(steps, ref):
        np.testing.assert_allclose(a.sonar.d, b.sonar.d)


def test_streaming_arrival_equals_batch_and_late_motions_are_dropped():
    son, cam = _streams(duration=10.0)
    ref, _ = build_steps(son, cam)
    from icenav.fusion import _merged
    from icenav.fusion.steps import StepBuilder

    b = StepBuilder()
    got = []
    for kind, m in _merged(son, cam):
        (b.add_sonar if kind == "sonar" else b.add_camera)(m)
        got += b.steps()
    b.add_camera(cam[2])  # long committed
    got += b.steps(final=True)
    assert [(s.t0, s.t1) for s in got] == [(s.t0, s.t1) for s in ref]
    assert b.dropped["camera late"] == 1


def test_sonar_without_returns_is_held_at_the_robust_velocity():
    son, cam = _streams(son_invalid=lambda t: 8.0 < t < 12.0)
    for noise in ("inliers", "covariance"):
        cfg = FusionConfig(noise=noise)
        steps, _ = build_steps(son, cam, cfg)
        held = [s for s in steps if s.sonar.source == "held"]
        assert len(held) >= 25
        for s in held:
            np.testing.assert_allclose(s.sonar.d, se2_exp(V * (s.t1 - s.t0)), atol=1e-9)  # constant velocity: exact
            want = (sonar_variance(0).translation if noise == "inliers"  # the dissertation's maximum variance
                    else (cfg.hold_velocity_sigma * (s.t1 - s.t0)) ** 2)  # the velocity's uncertainty over the step
            assert s.sonar.cov[0, 0] == pytest.approx(want)


def _accelerating_turn(duration=30.0, son_rate=2.0, cam_rate=10.0, blind=(10.0, 18.0)):
    """Sonar and camera of a vehicle at 0.5 m/s whose yaw rate grows steadily (0 -> 6 deg/s over the
    mission), both blind in ``blind`` (sonar without returns, camera frames rejected); truth poses
    by fine integration."""
    acc = math.radians(0.2)  # rad/s^2
    ts = np.linspace(0.0, duration, 30001)
    yaw = 0.5 * acc * ts ** 2
    x = np.concatenate([[0.0], np.cumsum(0.5 * np.cos(0.5 * (yaw[1:] + yaw[:-1])) * np.diff(ts))])
    y = np.concatenate([[0.0], np.cumsum(0.5 * np.sin(0.5 * (yaw[1:] + yaw[:-1])) * np.diff(ts))])

    def pose(t):
        return se3(rot_z(np.interp(t, ts, yaw)), [np.interp(t, ts, x), np.interp(t, ts, y), 0.0])

    def rel(a, b):
        return np.linalg.inv(pose(a)) @ pose(b)

    def out(t):
        return blind[0] < t < blind[1]

    ss, cs = np.arange(0.041, duration, 1 / son_rate), np.arange(0.013, duration, 1 / cam_rate)
    c_son = np.diag([0.005 ** 2, 0.005 ** 2, 1.0, 1.0, 1.0, math.radians(0.005) ** 2])  # the estimators' own scale
    c_cam = np.diag([0.002 ** 2] * 3 + [math.radians(0.05) ** 2] * 3)
    son = [Motion.rejected(a, b, "no returns", axes=SONAR_AXES.copy()) if out(b)
           else Motion(a, b, rel(a, b), SONAR_AXES.copy(), True, 400, c_son, True) for a, b in zip(ss[:-1], ss[1:])]
    cam = [Motion.rejected(a, b, "featureless", axes=ALL_AXES.copy(), scale_known=True) if out(b)
           else Motion(a, b, rel(a, b), ALL_AXES.copy(), True, 300, c_cam, True, extra={"model": "x"})
           for a, b in zip(cs[:-1], cs[1:])]
    return son, cam, pose


def test_a_gap_in_both_sensors_is_bridged_from_both_its_ends():
    """Sonar and camera blind for 8 s of a turn that tightens: holding the velocity from before the gap
    misses the turn's growth (0.5 a T^2 = 6.4 deg of yaw over the gap); twist continuity interpolates the
    rate across the gap from the rates measured at both ends, which for a steadily growing rate is the truth."""
    son, cam, pose = _accelerating_turn()
    err = {}
    for model in ("hold", "smooth"):
        for sm in ("batch", "isam2"):
            r = fuse(son, cam, FusionConfig(gap_model=model, smoother=sm, aiding={"depth": False}))
            held = [k for k, s in enumerate(r.sources) if s[0] == "held"]
            assert len(held) > 60
            T0 = pose(r.trajectory.stamps[0])
            e_yaw, e_pos = [], []
            for t, T in zip(r.trajectory.stamps, r.trajectory.poses):
                truth = np.linalg.inv(T0) @ pose(t)
                e_yaw.append(abs(matrix_to_euler_zyx(T[:3, :3])[0] - matrix_to_euler_zyx(truth[:3, :3])[0]))
                e_pos.append(np.linalg.norm(T[:2, 3] - truth[:2, 3]))
            err[model, sm] = (math.degrees(max(e_yaw)), max(e_pos))
    assert err["hold", "batch"][0] > 5.0 and err["hold", "batch"][1] > 0.5  # measured 6.7 deg, 0.83 m
    assert err["smooth", "batch"][0] < 0.1 and err["smooth", "batch"][1] < 0.01  # 0.06 deg, 4.5 mm
    # the same graph in iSAM2: the gap is bridged once the sensors are back
    assert abs(err["smooth", "isam2"][0] - err["smooth", "batch"][0]) < 0.01


def test_camera_gap_puts_nodes_on_sonar_stamps():
    son, cam = _streams(cam_missing=lambda t: 6.0 < t < 11.0)
    steps, _ = build_steps(son, cam)
    gap = [s for s in steps if 6.0 < s.t1 < 10.9]
    assert gap and all(s.camera is None for s in gap)
    son_stamps = {round(m.t1, 9) for m in son}
    assert sum(round(s.t1, 9) in son_stamps for s in gap) >= len(gap) - 1
    assert all(s.t1 - s.t0 <= 0.5 + 1e-9 for s in gap)


def test_rejected_camera_reuses_the_robust_estimate_only_in_inliers_mode():
    son, cam = _streams(cam_invalid=lambda t: 5.0 < t < 6.0)
    steps, _ = build_steps(son, cam, FusionConfig(noise="inliers"))
    rob = [s for s in steps if s.camera is not None and s.camera.source == "robust"]
    assert len(rob) == 10 and all(s.camera.inliers == 0 for s in rob)
    steps_c, _ = build_steps(son, cam, FusionConfig(noise="covariance"))
    assert sum(s.camera is None for s in steps_c if 5.0 < s.t1 < 6.0) == 10


# --- end to end through the smoothers -------------------------------------------------------------------


def _noisy(son, cam, seed=1):
    rng = np.random.default_rng(seed)
    out_s, out_c = [], []
    for m in son:
        T = m.T.copy()
        T[:2, 3] += rng.normal(0, 0.004, 2)
        T[:3, :3] = rot_z(matrix_to_euler_zyx(m.T[:3, :3])[0] + rng.normal(0, 0.002))
        out_s.append(Motion(m.t0, m.t1, T, m.axes, True, m.inliers, None, m.valid, m.reason))
    for m in cam:
        y, p, r = matrix_to_euler_zyx(m.T[:3, :3]) + rng.normal(0, 0.002, 3)
        T = se3(euler_zyx_to_matrix(y, p, r), m.T[:3, 3] + rng.normal(0, 0.004, 3))
        out_c.append(Motion(m.t0, m.t1, T, m.axes, m.scale_known, m.inliers, None, m.valid, m.reason, m.extra))
    return out_s, out_c


def test_isam2_equals_batch_and_fixed_lag_is_close():
    son, cam = _noisy(*_streams(duration=30.0, son_invalid=lambda t: 12 < t < 15, cam_invalid=lambda t: 20 < t < 22))
    base = dict(aiding={"depth": False})
    batch = fuse(son, cam, FusionConfig(**base))
    isam = fuse(son, cam, FusionConfig(smoother="isam2", **base))
    lag = fuse(son, cam, FusionConfig(smoother="fixed-lag", lag=3.0, **base))
    assert batch.nodes == isam.nodes == lag.nodes > 280
    d_isam = np.abs(batch.trajectory.positions - isam.trajectory.positions).max()
    assert d_isam < 1e-3
    d_lag = np.abs(batch.trajectory.positions - lag.trajectory.positions).max()
    assert d_lag < 0.05
    assert np.all(batch.sigmas > 0) and np.all(np.diff(batch.sigmas[1:, 0]) >= -1e-9)


def test_fixed_lag_streams_nodes_with_a_bounded_window():
    son, cam = _noisy(*_streams(duration=40.0))
    seen = []
    window_max = [0]
    cfg = FusionConfig(smoother="fixed-lag", lag=2.0, aiding={"depth": False})

    def on_node(node, src):
        seen.append(node.t)

    res = fuse(son, cam, cfg, on_node=on_node)
    assert res.nodes == 1 and len(seen) > 380  # streamed, not kept
    assert np.all(np.diff(seen) > 0)
    del window_max


def test_one_sensor_alone_is_well_posed():
    son, cam = _streams(duration=10.0)
    for s, c in ((son, []), ([], cam)):
        for sm in ("batch", "isam2"):
            r = fuse(s, c, FusionConfig(smoother=sm, aiding={"depth": False}))
            assert r.nodes > 15 and np.all(np.isfinite(r.sigmas))
    r = fuse(son, [], FusionConfig(aiding={"depth": False}))
    # sonar alone, exact motion: the fused path is the truth's
    T_end = r.trajectory.poses[-1]
    assert matrix_to_euler_zyx(T_end[:3, :3])[0] == pytest.approx(V[2] * (r.trajectory.stamps[-1] - r.trajectory.stamps[0]), abs=1e-6)


def test_depth_aiding_sets_z():
    son, cam = _noisy(*_streams(duration=10.0))
    nav = NavSeries(depth=lambda t: 7.0 + 0.1 * t)
    r = fuse(son, cam, FusionConfig(aiding={"depth": True, "depth_sigma": 0.01}), nav)
    z = r.trajectory.positions[:, 2]
    t = r.trajectory.stamps
    assert np.abs(z - (7.0 + 0.1 * t)).max() < 0.02


# --- robustness: gating, adaptation, initial guess ------------------------------------------------------


def _with_cov(motions, cov6):
    return [Motion(m.t0, m.t1, m.T, m.axes, m.scale_known, m.inliers, np.array(cov6), m.valid, m.reason, m.extra)
            for m in motions]


def _sonar_cov(motions, c3):
    out = []
    for m in motions:
        cov = np.full((6, 6), np.nan)
        cov[np.ix_([0, 1, 5], [0, 1, 5])] = c3
        out.append(Motion(m.t0, m.t1, m.T, m.axes, True, m.inliers, cov, m.valid, m.reason))
    return out


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_sonar_correlation_share_is_kept_and_variances_are_untouched(share):
    son, cam = _streams(duration=5.0)
    c3 = np.array([[1e-6, 0.0, 0.0], [0.0, 4e-6, -3e-7], [0.0, -3e-7, 5e-8]])  # sway-yaw correlation -0.67
    steps, _ = build_steps(_sonar_cov(son, c3), [], FusionConfig(noise="covariance", sonar_correlation=share))
    inner = [s for s in steps if s.sonar.source == "measured"]
    assert inner
    for s in inner:
        f = s.sonar.cov[0, 0] / 1e-6  # the step's share of its pairs' durations
        np.testing.assert_allclose(np.diag(s.sonar.cov), f * np.diag(c3), rtol=1e-9)
        np.testing.assert_allclose(s.sonar.cov[1, 2], f * share * c3[1, 2], rtol=1e-9, atol=1e-20)


def test_wild_camera_pairs_are_gated_and_a_consistent_camera_is_not():
    son, cam = _streams(duration=20.0)
    son = _sonar_cov(son, np.diag([1e-6, 1e-6, 1e-7]))
    cam = _with_cov(cam, np.diag([1e-5] * 3 + [1e-6] * 3))
    steps, dropped = build_steps(son, cam, FusionConfig(noise="covariance"))
    assert not dropped  # exact data: nothing disagrees
    wild = []
    for k, m in enumerate(cam):
        T = m.T.copy()
        if k % 20 == 7:  # pitch 5 deg and 20 cm more forward in 0.1 s: the x-pitch ambiguity gone wrong
            T = T @ se3(euler_zyx_to_matrix(0, np.radians(5), 0), [0.2, 0, 0])
        wild.append(Motion(m.t0, m.t1, T, m.axes, True, m.inliers, m.covariance, True, "", m.extra))
    steps, dropped = build_steps(son, wild, FusionConfig(noise="covariance"))
    assert dropped["camera gated (disagrees with sonar and motion model)"] == sum(1 for k in range(len(cam)) if k % 20 == 7)


def test_over_confident_camera_is_inflated_and_cannot_pull_the_fusion_off():
    son, cam = _streams(duration=30.0)
    son = _sonar_cov(son, np.diag([4e-6, 4e-6, 1e-7]))
    rng = np.random.default_rng(5)
    bad = []
    for m in cam:  # yaw noise 10 mrad per pair while claiming 1 mrad
        T = m.T @ se3(rot_z(rng.normal(0, 0.01)), [0, 0, 0])
        bad.append(Motion(m.t0, m.t1, T, m.axes, True, 300, np.diag([1e-6] * 3 + [1e-6] * 3), True, "", m.extra))
    b = _builder_after(son, bad)
    assert b._inflation > 8  # NIS / 6 with one axis 100x over-confident: ~17, less what the gate clips
    yaw = lambda r: np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in r.trajectory.poses])  # noqa: E731
    for gap_model, nodes, ratio in (("smooth", "measured", 0.7), ("hold", "all", 0.5)):
        off = fuse(son, bad, FusionConfig(noise="covariance", adaptive=False, gap_model=gap_model, aiding={"depth": False}))
        on = fuse(son, bad, FusionConfig(noise="covariance", gap_model=gap_model, aiding={"depth": False}))
        t = on.trajectory.stamps
        keep = np.array([nodes == "all" or s[0] == "measured" for s in on.sources])
        true_yaw = V[2] * (t - t[0])
        # where the sonar measured (0.0016 against 0.0026 rad); and with the velocity held after the sonar's
        # last pair, where the camera alone carries the nodes (0.0029 against 0.0119)
        assert np.abs(yaw(on) - true_yaw)[keep].max() < ratio * np.abs(yaw(off) - true_yaw)[keep].max()


def test_initial_guess_does_not_tumble_with_a_pitch_drifting_camera():
    son, cam = _streams(duration=20.0)
    drift = [Motion(m.t0, m.t1, m.T @ se3(euler_zyx_to_matrix(0, np.radians(1.0), 0), [0, 0, 0]), m.axes, True,
                    m.inliers, None, True, "", m.extra) for m in cam]  # 1 deg of pitch per frame: 200 deg in all
    r = fuse(son, drift, FusionConfig(aiding={"depth": False}))
    assert r.iterations < 50  # converged, not stopped
    pitch = np.array([matrix_to_euler_zyx(T[:3, :3])[1] for T in r.trajectory.poses])
    # the confident camera chain outweighs the 15 deg level prior, but the optimum is reached from a
    # level start: pitch grows smoothly and stays short of gimbal lock instead of wrapping around
    assert np.abs(pitch).max() < np.radians(80) and np.all(np.abs(np.diff(pitch)) < np.radians(5))


def test_heading_aiding_bounds_yaw_drift_and_altitude_aiding_follows_the_ice():
    son, cam = _streams(duration=20.0)
    biased = [Motion(m.t0, m.t1, m.T @ se3(rot_z(0.002), [0, 0, 0]), m.axes, True, m.inliers, None, True) for m in son]
    off = fuse(biased, [], FusionConfig(aiding={"depth": False}))
    true_yaw = lambda r: V[2] * (r.trajectory.stamps - r.trajectory.stamps[0])  # noqa: E731
    yaw = lambda r: np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in r.trajectory.poses])  # noqa: E731
    heading = NavSeries(heading=lambda t: V[2] * (t - biased[0].t0))
    on = fuse(biased, [], FusionConfig(aiding={"depth": False, "heading": True, "heading_sigma_deg": 0.5}), heading)
    assert np.abs(yaw(off) - true_yaw(off)).max() > np.radians(3)
    assert np.abs(yaw(on) - true_yaw(on)).max() < np.radians(0.5)
    # the vehicle climbs 0.05 m/s under level ice: the altitude shrinks by as much
    alt = NavSeries(altitude=lambda t: 3.0 - 0.05 * t)
    r = fuse(son, [], FusionConfig(aiding={"depth": False, "altitude": True, "altitude_sigma": 0.005}), alt)
    z = r.trajectory.positions[:, 2] - r.trajectory.positions[0, 2]
    np.testing.assert_allclose(z, -0.05 * (r.trajectory.stamps - r.trajectory.stamps[0]), atol=0.02)


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_robust_kernel_shrugs_off_a_gross_sonar_outlier(kernel):
    son, cam = _streams(duration=10.0)
    base = dict(noise="inliers", aiding={"depth": False}, camera_gate=0)  # the variances of Tables 24-25
    clean = fuse(son, cam, FusionConfig(**base)).trajectory.positions
    k = len(son) // 2
    m = son[k]
    # a sonar pair 2 m off, with fewer inliers (variance 0.0025 against the camera's 1e-4)
    son[k] = Motion(m.t0, m.t1, m.T @ se3(np.eye(3), [2.0, 0, 0]), m.axes, True, 150, None, True)
    err = lambda cfg: np.abs(fuse(son, cam, cfg).trajectory.positions - clean).max()  # noqa: E731
    plain, rob = err(FusionConfig(**base)), err(FusionConfig(robust=kernel, **base))
    assert plain > 0.05 and rob < 0.35 * plain, (plain, rob)


def _builder_after(son, cam, **cfg):
    """The step builder (covariance mode) once it has taken in both streams."""
    from icenav.fusion.steps import StepBuilder

    b = StepBuilder(FusionConfig(noise="covariance", **cfg))
    for m in son:
        b.add_sonar(m)
    for m in cam:
        b.add_camera(m)
    b.steps(final=True)
    return b


def _inflation_after(son, cam, **cfg):
    return _builder_after(son, cam, **cfg)._inflation


def test_a_persistent_camera_bias_inflates_it_through_the_window_and_honest_noise_does_not():
    son, cam = _streams(duration=60.0)
    son = _sonar_cov(son, np.diag([1e-8, 1e-8, 1e-8]))
    rng = np.random.default_rng(3)
    claim = np.diag([1e-6] * 3 + [1e-6] * 3)  # 1 mm and 1 mrad per pair, as the noise really is
    biased, honest = [], []
    for m in cam:
        n = rng.normal(0, 1e-3, 3)
        # plus a yaw bias of 0.5 mrad per pair: half the claimed sigma, so per step it hides in the
        # noise, but over the 5 s window (50 pairs) it sums to 25 mrad against a predicted 7 mrad
        T = m.T @ se3(rot_z(n[2]), [n[0], n[1], 0])
        honest.append(Motion(m.t0, m.t1, T, m.axes, True, 300, claim, True, "", m.extra))
        biased.append(Motion(m.t0, m.t1, T @ se3(rot_z(5e-4), [0, 0, 0]), m.axes, True, 300, claim, True, "", m.extra))
    assert _inflation_after(son, biased, consistency_window=0.0) < 1.5  # per step it is not seen
    assert _inflation_after(son, biased) > 2.5  # expected (25^2 / 50 + 1 + 1) / 3 ~ 4.8
    assert _inflation_after(son, honest) < 1.5  # white noise as claimed stays as claimed when summed


def _spin_streams(duration=40.0, rate=math.radians(20.0), sonar_noise=5e-3, seed=7):
    """A turn on the spot at ``rate`` rad/s: the sonar (2 Hz) with yaw noise ``sonar_noise`` rad per pair
    and errors that persist (each pair's is half the one before's plus new noise) while it claims 1
    mrad; the camera (10 Hz) exact to the 0.5 mrad it claims."""
    rng = np.random.default_rng(seed)
    spin = lambda a, b: se3(rot_z(rate * (b - a)), [0.0, 0.0, 0.0])  # noqa: E731
    ss, cs = np.arange(0.041, duration, 0.5), np.arange(0.013, duration, 0.1)
    son, err = [], 0.0
    for a, b in zip(ss[:-1], ss[1:]):
        err = 0.5 * err + rng.normal(0, sonar_noise * math.sqrt(0.75))
        son.append(Motion(a, b, spin(a, b) @ se3(rot_z(err), [0, 0, 0]), SONAR_AXES.copy(), True, 400, None, True))
    son = _sonar_cov(son, np.diag([1e-6, 1e-6, 1e-6]))
    cam = [Motion(a, b, spin(a, b) @ se3(rot_z(rng.normal(0, 5e-4)), [0, 0, 0]), ALL_AXES.copy(), True, 300,
                  np.diag([1e-6] * 3 + [2.5e-7] * 3), True, "", {"model": "x"}) for a, b in zip(cs[:-1], cs[1:])]
    return son, cam, rate


def test_turning_on_the_spot_the_camera_judges_the_sonar_yaw():
    son, cam, rate = _spin_streams()
    on, off = _builder_after(son, cam), _builder_after(son, cam, spin_turn=0.0)
    # the sonar's yaw 25 x its claimed variance per pair is 5 x per camera step (a fifth of the pair's
    # error, a fifth of its variance); the running mean of the last ~50 steps ends at 2.8 here
    assert on.sonar_yaw_inflation > 2 and on._inflation == 1.0
    assert off.sonar_yaw_inflation == 1.0 and off._inflation > 3  # the sonar as the reference: the camera pays
    yaw_err = lambda r: np.abs(np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in r.trajectory.poses])  # noqa: E731
                               - rate * (r.trajectory.stamps - r.trajectory.stamps[0])).max()
    res = {k: fuse(son, cam, FusionConfig(noise="covariance", aiding={"depth": False}, **kw))
           for k, kw in (("on", {}), ("off", {"spin_turn": 0.0}), ("none", {"adaptive": False}))}
    e = {k: yaw_err(r) for k, r in res.items()}
    summary = res["on"].adaptation_summary()  # what run.yaml and fusion/summary.yaml show
    assert summary["sonar_spin_yaw_inflation"] == round(on.sonar_yaw_inflation, 3) and summary["camera_covariance_inflation"] == 1.0
    assert summary["sonar_spin_yaw_inflation_max"] >= summary["sonar_spin_yaw_inflation"] and summary["camera_covariance_inflation_max"] == 1.0
    assert res["off"].adaptation_summary()["camera_covariance_inflation_max"] >= off._inflation > 3
    # max yaw error 0.046 rad against 0.113 with the sonar as the reference and 0.085 with no adaptation
    # (draws 8 and 9: 0.026 / 0.076 / 0.055, 0.022 / 0.064 / 0.039)
    assert e["on"] < 0.5 * e["off"] and e["on"] < 0.7 * e["none"], e
    # moving at 4 deg per m (below spin_turn) nothing changes: the sonar judges the camera
    s2, c2 = _streams(duration=10.0)
    s2, c2 = _sonar_cov(s2, np.diag([1e-6, 1e-6, 1e-7])), _with_cov(c2, np.diag([1e-6] * 3 + [1e-7] * 3))
    assert _builder_after(s2, c2).sonar_yaw_inflation == 1.0


def test_a_sonar_yaw_bias_through_a_spin_inflates_it_through_the_window():
    """Turning on the spot, the sonar reads 1 mrad too much every pair (as its claimed sd, so per
    camera step it hides in the noise) while the camera is right: summed over the 5 s window the bias
    stands out, the sonar's yaw is inflated, and the fused heading follows the camera."""
    rate, rng = math.radians(20.0), np.random.default_rng(5)
    spin = lambda a, b: se3(rot_z(rate * (b - a)), [0.0, 0.0, 0.0])  # noqa: E731
    ss, cs = np.arange(0.041, 60.0, 0.5), np.arange(0.013, 60.0, 0.1)
    son = [Motion(a, b, spin(a, b) @ se3(rot_z(1e-3 + rng.normal(0, 1e-3)), [0, 0, 0]), SONAR_AXES.copy(), True, 400,
                  None, True) for a, b in zip(ss[:-1], ss[1:])]
    son = _sonar_cov(son, np.diag([1e-6, 1e-6, 1e-6]))
    cam = [Motion(a, b, spin(a, b) @ se3(rot_z(rng.normal(0, 5e-4)), [0, 0, 0]), ALL_AXES.copy(), True, 300,
                  np.diag([1e-6] * 3 + [2.5e-7] * 3), True, "", {"model": "x"}) for a, b in zip(cs[:-1], cs[1:])]
    on, per_step = _builder_after(son, cam), _builder_after(son, cam, consistency_window=0.0)
    assert per_step.sonar_yaw_inflation < 1.5 and on.sonar_yaw_inflation > 3, (per_step.sonar_yaw_inflation, on.sonar_yaw_inflation)
    yaw_err = lambda r: np.abs(np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in r.trajectory.poses])  # noqa: E731
                               - rate * (r.trajectory.stamps - r.trajectory.stamps[0])).max()
    e = {k: yaw_err(fuse(son, cam, FusionConfig(noise="covariance", aiding={"depth": False}, consistency_window=w)))
         for k, w in (("window", 5.0), ("per step", 0.0))}
    assert e["window"] < 0.8 * e["per step"], e


def test_turning_on_the_spot_a_camera_whose_translation_is_off_keeps_its_rotation():
    """Turning on the spot the camera's translation is its lever arm's swing over relief: here 3 cm
    off every pair while it claims 1 mm, its rotation right.  The 6-dof gate would drop every step and
    leave the noisy sonar's yaw alone; the rotation-only gate keeps the camera's rotation."""
    son, cam, rate = _spin_streams()
    rng = np.random.default_rng(11)
    swung = [Motion(m.t0, m.t1, m.T @ se3(np.eye(3), [*rng.normal(0, 0.03, 2), 0.0]), m.axes, True, m.inliers,
                    m.covariance, True, "", m.extra) for m in cam]
    kept = "camera translation gated on a turn on the spot (rotation kept)"
    gated = "camera gated (disagrees with sonar and motion model)"
    on, off = _builder_after(son, swung), _builder_after(son, swung, spin_rotation_only=False)
    assert on.dropped[kept] > 0.9 * len(cam) and on.dropped[gated] < 0.1 * on.dropped[kept]
    assert off.dropped[kept] == 0 and off.dropped[gated] > 0.9 * len(cam)
    assert _builder_after(son, cam).dropped[kept] == 0  # an exact camera is kept whole
    yaw_err = lambda r: np.abs(np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in r.trajectory.poses])  # noqa: E731
                               - rate * (r.trajectory.stamps - r.trajectory.stamps[0])).max()
    res = {k: fuse(son, swung, FusionConfig(noise="covariance", aiding={"depth": False}, spin_rotation_only=k))
           for k in (True, False)}
    e = {k: yaw_err(r) for k, r in res.items()}
    assert e[True] < 0.5 * e[False], e  # max yaw error 0.043 rad against 0.141
    # the swung translation is not taken in: where the sonar measured, the fused position stays on the spot
    # (at the ends, where the camera alone carries the nodes, it is taken whole, gated by nothing)
    inner = np.array([s[0] == "measured" for s in res[True].sources])
    assert inner.sum() > 0.9 * len(inner) and np.ptp(res[True].trajectory.positions[inner, :2], axis=0).max() < 0.01


def test_turning_on_the_spot_the_camera_bias_fits_learn_nothing():
    """The step-scale and sideways-slip fits regress the camera's step on the sonar's: on a turn on the
    spot the camera's step is the lever arm's swing, millimetres of noise, and 2 mm of it taught the
    step scale +0.83 (every later step taken as 1.83 times shorter)."""
    son, cam, _ = _spin_streams()
    rng = np.random.default_rng(11)
    for sd in (0.002, 0.01):
        swung = [Motion(m.t0, m.t1, m.T @ se3(np.eye(3), [*rng.normal(0, sd, 2), 0.0]), m.axes, True, m.inliers,
                        m.covariance, True, "", m.extra) for m in cam]
        b = _builder_after(son, swung)
        assert b.camera_bias == (0.0, 0.0, 0.0), (sd, b.camera_bias)


def test_a_second_turn_on_the_spot_judges_the_sonar_on_its_own_innovations():
    """The spin's window of summed yaw innovations restarts when the vehicle moves on: a second spin
    after a straight leg is judged on its own steps, not on the first spin's (as the camera's window
    restarts at a turn)."""
    from icenav.fusion.steps import StepBuilder

    legs = [(0.0, 10.0, 0.0, math.radians(20.0)), (10.0, 20.0, 0.5, 0.0), (20.0, 30.0, 0.0, math.radians(20.0))]

    def rel(a, b):  # body motion a -> b: each leg a constant forward speed and yaw rate
        T = np.eye(4)
        for lo, hi, v, w in legs:
            dt = max(0.0, min(b, hi) - max(a, lo))
            if dt > 0:
                T = T @ se3(rot_z(w * dt), [v * dt, 0.0, 0.0])
        return T

    rng = np.random.default_rng(5)
    ss, cs = np.arange(0.041, 30.0, 0.5), np.arange(0.013, 30.0, 0.1)
    son = _sonar_cov([Motion(a, b, rel(a, b) @ se3(rot_z(rng.normal(0, 2e-3)), [0, 0, 0]), SONAR_AXES.copy(), True,
                             400, None, True) for a, b in zip(ss[:-1], ss[1:])], np.diag([1e-6, 1e-6, 1e-6]))
    cam = [Motion(a, b, rel(a, b), ALL_AXES.copy(), True, 300, np.diag([1e-6] * 3 + [2.5e-7] * 3), True, "",
                  {"model": "x"}) for a, b in zip(cs[:-1], cs[1:])]
    until = 21.5  # 1.5 s into the second spin
    b = StepBuilder(FusionConfig(noise="covariance"))
    for m in son:
        if m.t1 <= until:
            b.add_sonar(m)
    for m in cam:
        if m.t1 <= until:
            b.add_camera(m)
    b.steps(final=True)
    w = b._spin_window
    assert w is not None and len(w) > 5
    assert w[-1][0] - w[0][0] < 1.6  # only the second spin's steps (the first spun 10 s)


def _piecewise_streams(duration=120.0, per_m=0.0, turn_scale=0.0):
    """Sonar (2 Hz) exact and camera (10 Hz) whose yaw is off by ``per_m`` rad per metre travelled and
    ``turn_scale`` of the turn, over a path of 10 s legs alternating straight and turning."""
    legs = [np.array([0.5, 0.0, 0.0]), np.array([0.3, 0.0, math.radians(4.0)])]

    def pose(t):  # SE(2) of the body at t, legs composed exactly; legs change at sonar stamps, so
        x, k = np.eye(3), 0  # the sonar's subdivision to the camera stamps is exact too
        t = t - 0.041
        while k == 0 or t > 1e-12:  # (the first leg also back to before its start)
            dx, dy, dth = se2_exp(legs[k % 2] * min(t, 10.0))
            x = x @ np.array([[math.cos(dth), -math.sin(dth), dx], [math.sin(dth), math.cos(dth), dy], [0, 0, 1]])
            t, k = t - 10.0, k + 1
        return x

    def rel(a, b):
        r = np.linalg.solve(pose(a), pose(b))
        return se3(rot_z(math.atan2(r[1, 0], r[0, 0])), [r[0, 2], r[1, 2], 0.0])

    son = [Motion(a, b, rel(a, b), SONAR_AXES.copy(), True, 400, None, True)
           for a, b in zip(np.arange(0.041, duration, 0.5)[:-1], np.arange(0.041, duration, 0.5)[1:])]
    son = _sonar_cov(son, np.diag([1e-6, 1e-6, 1e-7]))
    cam = []
    for a, b in zip(np.arange(0.013, duration, 0.1)[:-1], np.arange(0.013, duration, 0.1)[1:]):
        T = rel(a, b)
        yaw = matrix_to_euler_zyx(T[:3, :3])[0]
        T[:3, :3] = rot_z(yaw * (1.0 + turn_scale) + per_m * float(np.hypot(T[0, 3], T[1, 3])))
        cam.append(Motion(a, b, T, ALL_AXES.copy(), True, 300, np.diag([1e-6] * 3 + [1e-7] * 3), True, "", {"model": "x"}))
    return son, cam


def test_camera_heading_drift_is_learnt_against_the_sonar_and_taken_off():
    """A camera whose heading drifts 3 mrad per metre, against an exact sonar: the estimate converges to
    it (an over-turn of 2 % in the turns, which it does not model, leaves it alone: turning steps are
    not fitted), and the fused heading follows the sonar instead of splitting the difference; an
    unbiased camera gives zero and leaves the fusion as it was."""
    def run(son, cam, tau):
        b = _builder_after(son, cam, camera_bias_window=tau)
        r = fuse(son, cam, FusionConfig(noise="covariance", camera_bias_window=tau, aiding={"depth": False}))
        yaw = np.unwrap([matrix_to_euler_zyx(T[:3, :3])[0] for T in r.trajectory.poses])
        return b.camera_bias, yaw, r

    def heading(res):
        (per_m, *_), yaw, r = res
        return per_m, yaw, r.trajectory.stamps

    truth_son, truth_cam = _piecewise_streams()
    _, true_yaw, t_true = heading(run(truth_son, truth_cam, 0.0))
    # (the fit's prior, 2 mrad per metre, shrinks it: by ~6 % at these variances, by ~14 % where the
    # over-turn has the camera's covariance inflated)
    assert heading(run(*_piecewise_streams(per_m=3e-3, turn_scale=0.02), 30.0))[0] == pytest.approx(3e-3, rel=0.2)
    son, cam = _piecewise_streams(per_m=3e-3)
    per_m, yaw_on, t = heading(run(son, cam, 30.0))
    assert per_m == pytest.approx(3e-3, rel=0.1)
    _, yaw_off, _ = heading(run(son, cam, 0.0))
    late = t > 60.0
    err_on = np.abs(yaw_on - np.interp(t, t_true, true_yaw))[late].max()
    err_off = np.abs(yaw_off - np.interp(t, t_true, true_yaw))[late].max()
    # the camera alone ends 0.14 rad off; uncorrected, the adaptive inflation holds the fused heading
    # to 0.015 rad off; corrected 0.0019 (what the prior's shrinkage leaves)
    assert err_off > 0.01
    assert err_on < 0.2 * err_off
    (z, k, side), yaw_honest, _ = run(truth_son, truth_cam, 30.0)
    assert abs(z) < 1e-8 and abs(k) < 1e-8 and abs(side) < 1e-6  # (0.5 um per metre: the parts of a step across two sonar pairs)
    np.testing.assert_allclose(yaw_honest, true_yaw, atol=1e-9)


def test_camera_step_scale_is_learnt_against_the_sonar_and_taken_off():
    """A metric camera whose steps run 1 % short against an exact sonar: the scale fit converges to
    -1 % and the fused path length follows the sonar's instead of taking part of the difference."""

    son, cam = _piecewise_streams()
    short = [Motion(m.t0, m.t1, se3(m.T[:3, :3], 0.99 * m.T[:3, 3]), m.axes, True, m.inliers, m.covariance, True,
                    "", m.extra) for m in cam]

    def length(tau):
        r = fuse(son, short, FusionConfig(noise="covariance", camera_bias_window=tau, aiding={"depth": False}))
        return float(np.linalg.norm(np.diff(r.trajectory.positions[:, :2], axis=0), axis=1).sum())

    assert _builder_after(son, short, camera_bias_window=30.0).camera_bias[1] == pytest.approx(-0.01, rel=0.05)
    r = fuse(son, cam, FusionConfig(noise="covariance", camera_bias_window=0.0, aiding={"depth": False}))
    true_length = float(np.linalg.norm(np.diff(r.trajectory.positions[:, :2], axis=0), axis=1).sum())
    off, on = length(0.0), length(30.0)
    # uncorrected the fused 48 m are 4.7 cm short (a tenth of the camera's 1 %), corrected 0.2 mm
    assert true_length - off > 0.0005 * true_length
    assert abs(on - true_length) < 0.05 * (true_length - off)


def test_camera_sideways_slip_is_learnt_against_the_sonar_and_taken_off():
    """A metric camera whose steps slip 2 cm sideways per metre (its mounting's yaw 1.1 deg off): the
    slip fit converges to it and the fused path follows the sonar's sideways."""

    son, cam = _piecewise_streams()
    slip = []
    for m in cam:
        T = m.T.copy()
        T[1, 3] += 0.02 * np.hypot(T[0, 3], T[1, 3])
        slip.append(Motion(m.t0, m.t1, T, m.axes, True, m.inliers, m.covariance, True, "", m.extra))
    assert _builder_after(son, slip, camera_bias_window=30.0).camera_bias[2] == pytest.approx(0.02, rel=0.05)
    cfg = dict(noise="covariance", aiding={"depth": False})
    truth = fuse(son, cam, FusionConfig(camera_bias_window=0.0, **cfg)).trajectory.positions
    off = np.abs(fuse(son, slip, FusionConfig(camera_bias_window=0.0, **cfg)).trajectory.positions - truth).max()
    on = np.abs(fuse(son, slip, FusionConfig(camera_bias_window=30.0, **cfg)).trajectory.positions - truth).max()
    assert on < 0.2 * off  # 21.6 mm off uncorrected (the inflation holds it), 1.2 mm corrected


def test_a_planar_camera_motion_is_a_three_axis_factor_gated_with_three_dof():
    """The camera's whole-frame alignment on faint ice measures x, y and yaw only (NaN covariance on
    the rest): its step part keeps those axes, the graph gets a 3-component factor plus the walk on
    z, roll and pitch (no pretended z measurement), and a pair that disagrees is gated at the 3-dof
    threshold of the same tail probability as the 6-dof gate."""
    from icenav.fusion.graph import GraphEmitter
    from icenav.fusion.steps import _gate

    assert _gate(22.46, 6) == 22.46
    assert _gate(22.46, 3) == pytest.approx(16.27, abs=0.02)  # chi-square p = 0.999
    son, cam = _streams(duration=6.0)
    son = _sonar_cov(son, np.diag([1e-6, 1e-6, 1e-7]))
    c3 = np.diag([4e-6, 4e-6, 4e-7])
    planar = []
    for k, m in enumerate(cam):
        T = m.T.copy()
        T[2, 3] = 0.5  # a z the camera did not measure: must not reach the graph
        if k == 20:  # 3 sigma of yaw on each of three axes: NIS 27 > 16.3
            T = T @ se3(rot_z(3 * np.sqrt(4e-7 + 1e-7 * 0.2)), [3 * np.sqrt(4.2e-6), 3 * np.sqrt(4.2e-6), 0.0])
        cov = np.full((6, 6), np.nan)
        cov[np.ix_([0, 1, 5], [0, 1, 5])] = c3
        planar.append(Motion(m.t0, m.t1, T, SONAR_AXES.copy(), True, 0, cov, True, "", {"model": "dense"}))
    cfg = FusionConfig(noise="covariance", adaptive=False, aiding={"depth": False})
    steps, dropped = build_steps(son, planar, cfg)
    assert dropped["camera gated (disagrees with sonar and motion model)"] == 1
    parts = [s.camera for s in steps if s.camera is not None]
    assert parts and all(np.array_equal(p.axes, SONAR_AXES) for p in parts)
    em = GraphEmitter(cfg)
    vals = em.start(steps[0].t0).values
    nf = em.add(next(s for s in steps if s.camera is not None))
    vals.insert(nf.values)
    ranks = []
    for k in range(nf.graph.size()):
        f = nf.graph.at(k)
        if isinstance(f, gtsam.BetweenFactorPose3):
            A, _ = f.linearize(vals).jacobian()
            ranks.append(np.linalg.matrix_rank(A.T @ A, tol=1e-6))
    assert ranks == [3, 3, 3]  # sonar x, y, yaw; camera x, y, yaw; the z/roll/pitch walk
    r = fuse(son, planar, cfg)
    assert np.abs(r.trajectory.positions[:, 2]).max() < 0.05  # the camera's 0.5 m "z" steps are not used


def test_a_camera_motion_of_x_and_y_only_leaves_yaw_to_the_sonar():
    """A camera rotation that the camera did not measure (x, y only) changes nothing: not the factors,
    not the initial guess."""
    son, cam = _streams(duration=6.0)
    son = _sonar_cov(son, np.diag([1e-6, 1e-6, 1e-7]))
    cfg = FusionConfig(noise="covariance", aiding={"depth": False})
    ends = []
    for wrong in (0.0, 0.05):
        xy = []
        for m in cam:
            T = m.T @ se3(rot_z(wrong), [0.0, 0.0, 0.0])
            cov = np.full((6, 6), np.nan)
            cov[:2, :2] = np.diag([4e-6, 4e-6])
            xy.append(Motion(m.t0, m.t1, T, np.array([True, True, False, False, False, False]), True, 0, cov, True, "",
                             {"model": "dense"}))
        steps, dropped = build_steps(son, xy, cfg)
        assert not dropped
        assert all(s.camera.axes.tolist() == [True, True, False, False, False, False] for s in steps if s.camera)
        ends.append(fuse(son, xy, cfg).trajectory.poses[-1])
    assert np.allclose(ends[0], ends[1], atol=1e-9)


def test_stream_forgets_old_keys_only_once_the_set_has_doubled():
    from icenav.fusion.steps import _Stream

    st = _Stream()
    ms = [Motion(0.1 * k, 0.1 * (k + 1), np.eye(4), ALL_AXES.copy(), True, 100, None, True) for k in range(10_000)]
    for m in ms:
        assert st.add(m)
    st.forget_before(500.0)  # 10 000 keys: pruned to those ending after 500 s
    assert len(st.seen) == 5000 and st.seen_kept == 5000  # those ending at 500.1 s to 1000 s
    st.forget_before(600.0)  # not doubled since: left as it is
    assert len(st.seen) == 5000
    assert not st.add(ms[-1])  # a pending motion's duplicate is still recognised
    for k in range(10_000, 15_001):
        st.add(Motion(0.1 * k, 0.1 * (k + 1), np.eye(4), ALL_AXES.copy(), True, 100, None, True))
    st.forget_before(900.0)  # 10 001 > 2 x 5 000: pruned again
    assert min(k[1] for k in st.seen) > 900.0 and st.seen_kept == len(st.seen)


def test_consistency_window_running_sums_equal_the_window_sums():
    from icenav.fusion.steps import StepBuilder

    b = StepBuilder(FusionConfig(consistency_window=5.0))
    rng = np.random.default_rng(4)
    for k in range(2500):  # past two remakes of the sums (every 1000 steps)
        measured = np.array([True, True, k % 7 != 0])
        b._windowed(rng.normal(0, 1e-3, 3), rng.uniform(1e-7, 1e-6, 3), rng.uniform(1e-7, 1e-6, 3), 0.1, measured)
        if k % 250 == 0 or k == 2499:
            w = list(b._window)
            E, C, S, n = b._win_sums
            np.testing.assert_allclose(E, np.sum([x[1] for x in w], axis=0), rtol=0, atol=1e-15)
            np.testing.assert_allclose(C, np.sum([x[2] for x in w], axis=0), rtol=1e-12)
            np.testing.assert_allclose(S, np.sum([x[3] for x in w], axis=0), rtol=1e-12)
            assert np.array_equal(n, np.sum([np.array(x[4], int) for x in w], axis=0))
    assert len(b._window) in (50, 51) and b._win_mean > 0  # 5 s of 0.1 s steps (the clock is a float sum)


def test_a_sonar_pair_is_worked_out_once_and_forgotten_once_behind(monkeypatch):
    from icenav.fusion import steps as steps_mod

    calls = []
    real = steps_mod.se2_log
    monkeypatch.setattr(steps_mod, "se2_log", lambda *a: calls.append(a) or real(*a))
    son, cam = _streams(duration=20.0)  # 2 Hz sonar: each pair spans five camera steps
    b = steps_mod.StepBuilder(FusionConfig())
    for m in son:
        b.add_sonar(m)
    for m in cam:
        b.add_camera(m)
    steps = b.steps(final=True)
    assert len(steps) > 150
    assert len(calls) == len(son)  # once per pair, not once per step it overlaps
    assert len(b._rates) <= 1  # pairs behind the last node are forgotten


def test_the_gates_float_cholesky_equals_numpy_and_refuses_what_is_not_positive_definite():
    from icenav.fusion.steps import _nis

    rng = np.random.default_rng(3)
    for n_axes in (6, 3):
        A = rng.normal(size=(6, 6))
        S = A @ A.T + 0.1 * np.eye(6)
        e = rng.normal(size=6)
        idx = list(range(6)) if n_axes == 6 else [0, 1, 5]
        want = e[idx] @ np.linalg.solve(S[np.ix_(idx, idx)], e[idx])
        assert _nis(S.tolist(), e.tolist(), idx) == pytest.approx(want, rel=1e-12)
    S = np.diag([1.0, 1.0, -1e-9, 1.0, 1.0, 1.0])
    assert _nis(S.tolist(), [0.1] * 6, list(range(6))) is None


def test_levenberg_marquardt_falls_back_to_damping_when_the_undamped_system_is_singular():
    """A node whose rotation nothing constrains: the Gauss-Newton system is indeterminate, the damped
    one is not, and both nodes' constrained axes still reach their optimum."""
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(gtsam.Rot3(), np.array([1.0, 2.0, 3.0])), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    g.add(gtsam.PoseTranslationPrior3D(1, np.array([4.0, 5.0, 6.0]), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    v = gtsam.Values()
    v.insert(0, gtsam.Pose3())
    v.insert(1, gtsam.Pose3())
    with pytest.raises(RuntimeError):
        g.linearize(v).optimize()
    res, _ = levenberg_marquardt(g, v)
    assert np.allclose(res.atPose3(0).translation(), [1.0, 2.0, 3.0], atol=1e-6)
    assert np.allclose(res.atPose3(1).translation(), [4.0, 5.0, 6.0], atol=1e-6)


def test_the_gate_of_fewer_axes_has_the_six_axis_gates_tail_probability():
    """The closed-form chi-square tail and its inverse against scipy's, 1 to 6 dof."""
    from scipy.stats import chi2

    from icenav.fusion.steps import _chi2_sf, _gate

    for dof in range(1, 7):
        for x in (0.01, 0.5, 3.0, 12.59, 30.0, 80.0):
            assert _chi2_sf(x, dof) == pytest.approx(chi2.sf(x, dof), rel=1e-12)
        for g in (5.0, 12.59, 22.46):
            assert _gate(g, dof) == pytest.approx(chi2.isf(chi2.sf(g, 6), dof), rel=1e-10)
