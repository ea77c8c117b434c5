"""Lens models against OpenCV's own projection."""

import cv2
import numpy as np
import pytest

from icenav.core.lens import CameraIntrinsics


def _points(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.45, 0.45, n), np.ones(n)]) * rng.uniform(0.5, 3, n)[:, None]


def test_radtan_matches_opencv():
    K = CameraIntrinsics.from_fov(640, 480, 70, dist=(-0.15, 0.05, 0.001, -0.0008, 0.01))
    P = _points()
    ours = K.project(P)
    cv, _ = cv2.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K.K, np.array(K.dist))
    assert np.abs(ours - cv.reshape(-1, 2)).max() < 1e-6


def test_fisheye_matches_opencv():
    K = CameraIntrinsics(640, 480, 300, 300, 319.5, 239.5, "fisheye", (0.05, -0.01, 0.002, 0.0))
    P = _points()
    ours = K.project(P)
    cv, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K.K, np.array(K.dist))
    assert np.abs(ours - cv.reshape(-1, 2)).max() < 1e-6


@pytest.mark.parametrize("model,dist", [("radtan", (-0.15, 0.05, 0.001, -0.0008, 0.0)), ("fisheye", (0.05, -0.01, 0.0, 0.0))])
def test_rays_reproject_to_their_pixels(model, dist):
    K = CameraIntrinsics(640, 480, 457, 457, 319.5, 239.5, model, dist)
    rays = K.pixel_rays()
    px = K.project(rays.reshape(-1, 3)).reshape(480, 640, 2)
    v, u = np.mgrid[0:480, 0:640]
    assert np.abs(px[..., 0] - u).max() < 1e-3 and np.abs(px[..., 1] - v).max() < 1e-3


def test_dict_round_trip():
    K = CameraIntrinsics.from_fov(320, 240, 60, dist=(-0.1, 0.02, 0, 0, 0))
    K2 = CameraIntrinsics.from_dict(K.to_dict())
    assert np.allclose(K2.K, K.K) and K2.dist == K.dist and K2.model == K.model


def test_unknown_model_is_rejected():
    with pytest.raises(ValueError, match="distortion model"):
        CameraIntrinsics(10, 10, 1, 1, 5, 5, "kb9")


@pytest.mark.parametrize("model,dist", [("radtan", (-0.15, 0.05, 0.001, -0.0008, 0.0)), ("fisheye", (0.05, -0.01, 0.0, 0.0))])
def test_undistort_stopped_at_a_tolerance_is_the_converged_inverse(model, dist):
    K = CameraIntrinsics(640, 480, 457, 457, 319.5, 239.5, model, dist)
    v, u = np.mgrid[0:480:7, 0:640:7].astype(float)
    xd, yd = (u - K.cx) / K.fx, (v - K.cy) / K.fy
    x, y = K.undistort(xd, yd, tol=1e-15)
    x_ref, y_ref = K.undistort(xd, yd)  # every iteration (30)
    assert max(np.abs(x - x_ref).max(), np.abs(y - y_ref).max()) < 1e-14
    dx, dy = K.distort(x, y)
    # 30 fixed-point iterations invert radtan to rounding; this fisheye converges more slowly (~3e-10)
    assert max(np.abs(dx - xd).max(), np.abs(dy - yd).max()) < (1e-14 if model == "radtan" else 1e-9)
    e, f = K.undistort(np.zeros(0), np.zeros(0), tol=1e-15)  # no points
    assert e.size == f.size == 0
