"""The epipolar refit of a turn over relief: Sampson errors, the rotation and translation direction
refined to them, and the residual flow of frames aligned by a homography."""

import cv2
import numpy as np

from icenav.camera.dense import residual_tracks
from icenav.camera.epipolar import refine_epipolar, sampson_errors, sampson_jacobian
from icenav.camera.plane import exp_so3, hat, log_so3


def _scene(rng, n=400):
    """Points 2-2.5 m up in front of a camera (a dome-like spread of depths), and a small motion."""
    xy = rng.uniform(-0.7, 0.7, (n, 2))
    z = 2.5 - 0.45 * np.exp(-((xy[:, 0] - 0.3) ** 2 + (xy[:, 1] - 0.2) ** 2) / 0.2)  # a 0.45 m dome off-centre
    X0 = np.column_stack([xy * z[:, None] / 2.5, z])
    R = exp_so3(np.array([0.002, -0.001, np.radians(5.0)]))
    t = np.array([0.035, 0.002, 0.0])  # a lever arm's translation while turning
    X1 = X0 @ R.T + t
    return X0[:, :2] / X0[:, 2:3], X1[:, :2] / X1[:, 2:3], R, t


def test_sampson_errors_vanish_on_exact_correspondences_and_grow_off_the_epipolar_line():
    x0, x1, R, t = _scene(np.random.default_rng(0))
    E = hat(t) @ R
    assert np.abs(sampson_errors(E, x0, x1)).max() < 1e-12
    # moving a point 1e-3 across its epipolar line gives a distance of 1e-3 (first order)
    l1 = np.column_stack([x0, np.ones(len(x0))]) @ E.T  # epipolar lines in image 1
    n = l1[:, :2] / np.linalg.norm(l1[:, :2], axis=1, keepdims=True)
    d = sampson_errors(E, x0, x1 + 1e-3 * n)
    assert np.allclose(np.abs(d), 1e-3 / np.sqrt(2), rtol=0.2)  # Sampson splits the error between the images


def test_refine_epipolar_recovers_rotation_and_direction_whatever_the_depths():
    x0, x1, R, t = _scene(np.random.default_rng(1))
    R_start = exp_so3(np.array([0.0, 0.0, 0.004])) @ R  # 0.23 deg off in yaw, as a plane fit over the dome
    t_start = t + np.array([0.0, 0.004, 0.001])  # and 7 deg off in direction
    R2, t2, rms, _ = refine_epipolar(R_start, t_start, x0, x1)
    assert np.degrees(np.linalg.norm(log_so3(R2 @ R.T))) < 1e-4
    assert np.degrees(np.arccos(t2 @ t / np.linalg.norm(t2) / np.linalg.norm(t))) < 0.01
    assert np.isclose(np.linalg.norm(t2), np.linalg.norm(t_start))  # the length is kept
    assert rms < 1e-9


def test_refine_epipolar_with_noise_and_outliers_stays_close():
    rng = np.random.default_rng(2)
    x0, x1, R, t = _scene(rng)
    x1 = x1 + rng.normal(0, 0.2 / 457, x1.shape)  # 0.2 px
    x1[:20] += rng.uniform(-0.012, 0.012, (20, 2))  # 5 % wild tracks, up to 5.5 px
    R2, _, _, _ = refine_epipolar(R, t, x0, x1)
    err = np.degrees(log_so3(R2 @ R.T))
    # 35 mm of baseline: the direction trades with roll and pitch, the yaw stays within its noise
    assert np.linalg.norm(err) < 0.1 and abs(err[2]) < 0.02, err


def test_residual_tracks_add_the_flow_a_homography_misses():
    """d1 is d0 moved by a homography plus a local bump of 1 px; given the homography alone, the
    residual tracks find where the grid points really went."""
    rng = np.random.default_rng(3)
    h, w = 240, 320
    d0 = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.5)
    th = np.radians(2.0)
    H = np.array([[np.cos(th), -np.sin(th), 3.0], [np.sin(th), np.cos(th), -2.0], [0, 0, 1.0]])  # dense-frame px
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    bump = np.exp(-((u - 220) ** 2 + (v - 120) ** 2) / (2 * 30.0 ** 2)).astype(np.float32)  # 1 px along x at (220, 120)
    # x1 = H x0 + (bump(x1), 0): d1 at x1 shows d0 at x0 = H^-1 (x1 - (bump(x1), 0))
    p = np.stack([u - bump, v, np.ones_like(u)], -1) @ np.linalg.inv(H).T
    xs, ys = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
    d1 = cv2.remap(d0, np.float32(xs), np.float32(ys), cv2.INTER_CUBIC)
    mask = np.zeros((h, w), np.uint8)
    mask[15:-15, 15:-15] = 1
    scale = 0.5
    S = np.diag([scale, scale, 1.0])
    S[:2, 2] = 0.5 * scale - 0.5
    H_full = np.linalg.inv(S) @ H @ S  # the same map in full-frame px
    a0, a1 = residual_tracks(d0, d1, H_full, scale, mask, step=12, win=15)
    assert len(a0) > 200
    # the truth in dense-frame px
    g0 = (a0 + 0.5) * scale - 0.5
    q = np.column_stack([g0, np.ones(len(g0))]) @ H.T
    q = q[:, :2] / q[:, 2:3]
    q0 = q.copy()
    for _ in range(10):  # x1 = H x0 + bump(x1): fixed point (the bump's slope is below 0.03)
        q[:, 0] = q0[:, 0] + cv2.remap(bump, np.float32(q[:, 0:1]), np.float32(q[:, 1:2]), cv2.INTER_LINEAR).ravel()
    got = (a1 + 0.5) * scale - 0.5
    err = np.linalg.norm(got - q, axis=1)
    near = np.linalg.norm(g0 - [220, 120], axis=1) < 20
    assert np.median(err) < 0.05 and np.percentile(err, 95) < 0.15
    assert near.sum() > 5 and err[near].max() < 0.15  # the bump is followed, not smoothed away


def test_residual_tracks_of_frames_without_a_common_view_are_empty_not_an_error():
    d0 = np.random.default_rng(4).normal(0, 1, (240, 320)).astype(np.float32)
    mask = np.zeros((240, 320), np.uint8)
    a0, a1 = residual_tracks(d0, d0, np.eye(3), 0.5, mask, step=12, win=15)  # nothing counts
    assert a0.shape == (0, 2) and a1.shape == (0, 2)
    mask[20:-20, 20:-20] = 1
    far = np.array([[1.0, 0, 2000.0], [0, 1, 0], [0, 0, 1]])  # the second frame would be far off to the side
    a0, a1 = residual_tracks(d0, d0, far, 0.5, mask, step=12, win=15)
    assert a0.shape == (0, 2) and a1.shape == (0, 2)
    flat = np.full((240, 320), 0.5, np.float32)  # no texture: LK finds nothing it can trust
    a0, _ = residual_tracks(flat, flat, np.eye(3), 0.5, mask, step=12, win=15)
    assert len(a0) < 50  # below parallax_min_tracks: the refit is not tried


def test_sampson_jacobian_matches_finite_differences():
    """The analytic derivatives of the Sampson errors along directions of E against central
    differences, on noisy correspondences (non-zero errors, so both terms of the quotient count)."""
    rng = np.random.default_rng(4)
    x0, x1, R, t = _scene(rng)
    x1 = x1 + rng.normal(0, 1e-3, x1.shape)
    E = hat(t / np.linalg.norm(t)) @ R
    dEs = [rng.normal(size=(3, 3)) for _ in range(4)]
    r, J = sampson_jacobian(E, dEs, x0, x1)
    assert np.allclose(r, sampson_errors(E, x0, x1), rtol=1e-12, atol=1e-15)
    h = 1e-6
    for k, dE in enumerate(dEs):
        num = (sampson_errors(E + h * dE, x0, x1) - sampson_errors(E - h * dE, x0, x1)) / (2 * h)
        assert np.allclose(J[:, k], num, rtol=1e-5, atol=1e-9 * np.abs(num).max())
