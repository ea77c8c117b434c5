"""Faint-ice camera odometry: the learnt light pattern, the whole-frame Euclidean alignment and its
covariance, and the estimator's use of them on rendered first-year ice."""

import cv2
import numpy as np
import pytest

from icenav.camera import faint
from icenav.camera.odometry import CameraOdometry
from icenav.config import CameraConfig
from icenav.core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, se3
from icenav.core.types import PLANAR_AXES
from icenav.io.odometry import CAMERA_COLUMNS, as_written, camera_row
from icenav.sim.camera import CameraRenderer
from icenav.sim.mission import camera_spec
from icenav.sim.world import IceWorld


def test_sequence_flat_is_the_mean_of_the_frames_before_the_pair():
    f = faint.SequenceFlat(frames=3, min_frames=2)
    frames = [np.full((4, 5), float(k), np.float32) for k in range(7)]
    f.push(0, frames[0])
    f.push(0, frames[0])  # the same frame again (img1 of one pair is img0 of the next): counted once
    f.push(1, frames[1])
    assert f.count == 0 and f.flat() is None
    for k in range(2, 4):
        f.push(k, frames[k])
    assert f.count == 2 and np.allclose(f.flat(), 0.5)  # frames 0, 1: not 2, 3 (the pair)
    for k in range(4, 7):
        f.push(k, frames[k])
    assert f.count == 3 and np.allclose(f.flat(), 3.0)  # the last three before the pair 5, 6
    f.push(7, np.zeros((2, 2), np.float32))  # another frame size starts again
    assert f.count == 0


def _texture(seed, waves=40):
    """A smooth random texture f(x, y) (unit variance, wavelengths 15-60 px) that can be evaluated
    anywhere, so a warped copy is exact (no interpolation of the test image)."""
    rng = np.random.default_rng(seed)
    k = rng.uniform(2 * np.pi / 60, 2 * np.pi / 15, waves)
    th, ph = rng.uniform(0, np.pi, waves), rng.uniform(0, 2 * np.pi, waves)
    kx, ky = (k * np.cos(th))[:, None, None], (k * np.sin(th))[:, None, None]
    return lambda X, Y: (np.cos(kx * X + ky * Y + ph[:, None, None]).sum(0) / np.sqrt(waves / 2)).astype(np.float32)


def _warped_pair(f, angle, t, h=120, w=160):
    """(d0, d1) with d0(x) = d1(W x), W the rotation by ``angle`` about the pixel origin then ``t``."""
    Y, X = np.mgrid[0:h, 0:w].astype(float)
    A = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    P = np.linalg.solve(A, np.stack([X.ravel(), Y.ravel()]) - np.asarray(t, float)[:, None])
    return f(X, Y), f(P[0].reshape(h, w), P[1].reshape(h, w))


def test_alignment_recovers_a_known_euclidean_motion_and_its_covariance_predicts_the_scatter():
    """A smooth texture turned by 0.3 deg and shifted (2.3, -1.4) px, with fresh pixel noise: the warp
    is recovered without bias, and over noise realisations the errors scatter as the Gauss-Newton
    covariance says (within a factor 1.6 in sigma on every parameter)."""
    a, t = np.radians(0.3), (2.3, -1.4)
    base, moved = _warped_pair(_texture(0), a, t)
    h, w = base.shape
    mask = np.zeros((h, w), np.uint8)
    mask[8:-8, 8:-8] = 1
    rng = np.random.default_rng(1)
    smooth = 1.0
    errs, sds = [], []
    for _ in range(25):
        d0 = cv2.GaussianBlur(base + 0.6 * rng.standard_normal((h, w)).astype(np.float32), (0, 0), smooth)
        d1 = cv2.GaussianBlur(moved + 0.6 * rng.standard_normal((h, w)).astype(np.float32), (0, 0), smooth)
        W, rho = faint.align(d0, d1, mask, None, 100, 1e-6)
        assert W is not None and rho > 0.5
        C = faint.covariance(d0, d1, W, mask, smooth)
        errs.append([np.arctan2(W[1, 0], W[0, 0]) - a, W[0, 2] - t[0], W[1, 2] - t[1]])
        sds.append(np.sqrt(np.diag(C)))
    errs, sds = np.array(errs), np.array(sds)
    # bias: within 3 standard errors, plus ECC's own interpolation error (noise-free: 0.006 deg, 0.01 px)
    assert np.all(np.abs(errs.mean(0)) < 3 * sds.mean(0) / np.sqrt(len(errs)) + [2e-4, 0.02, 0.02]), (errs.mean(0), sds.mean(0))
    ratio = errs.std(0) / sds.mean(0)
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6)), ratio


def test_alignment_from_the_phase_correlation_start_finds_a_large_shift():
    """Beyond ECC's reach from no motion (it finds no alignment from there): the phase correlation's
    peak gives the start.  A broadband texture (smoothed noise; integer shifts keep the copy exact)."""
    big = cv2.GaussianBlur(np.random.default_rng(2).standard_normal((160, 200)).astype(np.float32), (0, 0), 3.0)
    d0, d1 = big[20:140, 20:180], big[13:133, 26:186]  # d0(x) = d1(x + (-6, 7))
    W, rho = faint.align(d0, d1, np.ones(d0.shape, np.uint8), None, 50, 1e-5)
    assert W is not None and rho > 0.95
    assert np.allclose(W[:, 2], [-6.0, 7.0], atol=0.05) and abs(W[1, 0]) < 1e-3


@pytest.fixture(scope="module")
def first_year_glide():
    """41 up-looking frames over first-year ice: 5 cm surge and 0.1 deg yaw per frame, 2.5 m below."""
    w = IceWorld("first-year", 5, [])
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    r = CameraRenderer(w, spec, seed=1)
    step = se3(euler_zyx_to_matrix(np.radians(0.1), 0, 0), [0.05, 0.0, 0.0])
    T = [se3(np.eye(3), [20.0, 0.0, w.ice_draft + 2.5])]
    for _ in range(40):
        T.append(T[-1] @ step)
    return spec, [r.render(P, k)[0] for k, P in enumerate(T)]


def _run(est, imgs, first, last):
    return [est.estimate(imgs[i], imgs[i + 1], 0.1 * i, 0.1 * (i + 1), 2.5, index=i) for i in range(first, last)]


def test_first_year_pairs_get_a_planar_estimate_where_the_sparse_fit_fails(first_year_glide):
    """Sparse tracks on translating first-year ice: most pairs rejected (measured 4 of 30 valid, those
    off by -45 % in step).  With the whole-frame alignment every pair after the light pattern's first
    frames is estimated, as x, y and yaw with a covariance on those axes only; measured step error
    -6 mm mean, 6 mm sd; yaw 0.37 deg rms (the simulator's first-year texture is below one grey level)."""
    spec, imgs = first_year_glide
    sparse = _run(CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography"), imgs, 0, 40)  # the default
    assert sum(m.valid for m in sparse) <= 12
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", faint="dense", faint_min_frames=8)
    ms = _run(est, imgs, 0, 40)
    warm = ms[:9]
    assert all("light pattern" in m.reason for m in warm if not m.valid)
    later = ms[9:]
    assert sum(m.valid for m in later) >= 0.9 * len(later), [m.reason for m in later if not m.valid]
    dense = [m for m in later if m.valid and m.extra["model"] == "dense"]
    assert len(dense) >= 0.8 * len(later)
    for m in dense:
        assert np.array_equal(m.axes, PLANAR_AXES) and m.scale_known
        c = m.covariance
        assert np.all(np.isfinite(c[np.ix_([0, 1, 5], [0, 1, 5])])) and np.all(np.isnan(c[2:5, :]))
        assert np.all(np.linalg.eigvalsh(c[np.ix_([0, 1, 5], [0, 1, 5])]) > 0)
    step = np.array([m.T[0, 3] for m in dense])
    yaw = np.degrees([matrix_to_euler_zyx(m.T[:3, :3])[0] for m in dense])
    assert abs(step.mean() - 0.05) < 0.012 and step.std() < 0.015, (step.mean(), step.std())
    assert np.sqrt(np.mean((yaw - 0.1) ** 2)) < 0.8


def test_dense_rows_read_back_with_their_axes(first_year_glide):
    spec, imgs = first_year_glide
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", faint="dense", faint_min_frames=8)
    m = next(m for m in _run(est, imgs, 0, 20) if m.valid and m.extra["model"] == "dense")
    back = as_written("camera", camera_row(m))
    assert np.array_equal(back.axes, PLANAR_AXES) and back.extra["model"] == "dense"
    k = np.ix_([0, 1, 5], [0, 1, 5])
    assert np.allclose(back.covariance[k], m.covariance[k], rtol=1e-3)
    assert len(camera_row(m)) == len(CAMERA_COLUMNS)


def test_frames_from_different_places_and_textured_ice_are_not_aligned(first_year_glide):
    """Two first-year frames 50 m apart: rejected with a reason.  Multi-year frames whose sparse fit
    fails are not aligned whole either: their contrast is the lamp's shading of the relief, which
    moves with the camera (rendered multi-year pairs: step -33 %)."""
    spec, imgs = first_year_glide
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", faint="dense", faint_min_frames=8)
    _run(est, imgs, 0, 15)
    w = IceWorld("first-year", 5, [])
    far = CameraRenderer(w, spec, seed=1).render(se3(np.eye(3), [70.0, 30.0, w.ice_draft + 2.5]), 99)[0]
    m = est.estimate(imgs[15], far, 1.5, 1.6, 2.5, index=15)
    assert not m.valid and "dense:" in m.reason
    mw = IceWorld("multi-year", 5, [])
    r = CameraRenderer(mw, spec, seed=1)
    T0 = se3(np.eye(3), [20.0, 0.0, mw.ice_draft + 2.5])
    n = CameraOdometry(spec.intrinsics, spec.T_body_sensor).p.faint_min_frames + 4
    frames = [r.render(T0 @ se3(np.eye(3), [0.05 * k, 0.0, 0.0]), k)[0] for k in range(n)]
    blind = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", faint="dense", min_tracks=10 ** 6)
    ms = _run(blind, frames, 0, n - 1)
    assert not any(m.valid for m in ms)
    assert all("contrast" in m.reason for m in ms[-3:]), ms[-1].reason


def test_faint_state_is_rebuilt_exactly_from_replay_from(first_year_glide):
    """Resumed at any frame, the pairs equal the uninterrupted stream's once the pairs from
    ``replay_from`` (the keyframe's, and the light pattern's frames before it) are estimated again."""
    spec, imgs = first_year_glide
    make = lambda: CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", keyframe_max=5,  # noqa: E731
                                  faint="dense", faint_frames=10, faint_min_frames=6)
    whole = _run(make(), imgs, 0, 30)
    assert sum(m.valid and m.extra["model"] == "dense" for m in whole[20:30]) >= 8
    for start in (23, 27):
        est = make()
        first = est.replay_from(start)
        assert first == start - start % 5 - 10
        _run(est, imgs, first, start)
        again = _run(est, imgs, start, 30)
        for a, b in zip(whole[start:], again):
            assert a.valid == b.valid and np.array_equal(a.T, b.T), (a.reason, b.reason)


def test_translation_only_alignment_measures_x_and_y(first_year_glide):
    """``faint_model: translation``: the whole-frame alignment gives x and y only (yaw NaN in the
    covariance, left to the other sensors), and the turn of the glide is not in its motion."""
    spec, imgs = first_year_glide
    est = CameraOdometry(spec.intrinsics, spec.T_body_sensor, "homography", faint="dense", faint_min_frames=8,
                         faint_model="translation")
    dense = [m for m in _run(est, imgs, 0, 30) if m.valid and m.extra["model"] == "dense"]
    assert len(dense) >= 15
    for m in dense:
        assert m.axes.tolist() == [True, True, False, False, False, False]
        assert np.all(np.isfinite(m.covariance[:2, :2])) and np.isnan(m.covariance[5, 5])
        assert abs(matrix_to_euler_zyx(m.T[:3, :3])[0]) < 1e-6
    step = np.array([m.T[0, 3] for m in dense])
    assert abs(step.mean() - 0.05) < 0.012 and step.std() < 0.015, (step.mean(), step.std())
    back = as_written("camera", camera_row(dense[0]))
    assert back.axes.tolist() == [True, True, False, False, False, False]


def test_scaled_homography_moves_a_shift_to_the_resized_frame_and_back():
    from icenav.camera.dense import scaled_homography

    H = np.array([[1.0, 0.0, 8.0], [0.0, 1.0, -4.0], [0.0, 0.0, 1.0]])  # 8 px right, 4 up at full size
    h = scaled_homography(H, 0.25)
    assert np.allclose(h, [[1, 0, 2.0], [0, 1, -1.0], [0, 0, 1]])
    assert np.allclose(scaled_homography(np.eye(3), 0.5), np.eye(3))
    R = np.array([[np.cos(0.1), -np.sin(0.1), 30.0], [np.sin(0.1), np.cos(0.1), 5.0], [1e-5, 0.0, 1.0]])
    assert np.allclose(scaled_homography(scaled_homography(R, 0.5), 2.0), R)
    # a pixel centre maps to the same place at either size: x_small = s (x + 0.5) - 0.5
    x = np.array([100.0, 50.0, 1.0])
    y = R @ x
    xs = np.array([0.5 * (x[0] + 0.5) - 0.5, 0.5 * (x[1] + 0.5) - 0.5, 1.0])
    ys = scaled_homography(R, 0.5) @ xs
    assert np.allclose(ys[:2] / ys[2], 0.5 * (y[:2] / y[2] + 0.5) - 0.5)
