"""The shrunk-copy wide blur against OpenCV's Gaussian blur itself."""

import cv2
import numpy as np
import pytest

from icenav.core.blur import wide_blur


@pytest.mark.parametrize("shape", [(480, 640), (481, 643), (97, 37), (120, 160, 3)])
@pytest.mark.parametrize("sigma", [8.0, 20.0, 40.0])
def test_wide_blur_matches_gaussian_blur(shape, sigma):
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur((100 + 50 * rng.random(shape)).astype(np.float32), (0, 0), 2.0)
    img += np.linspace(0, 60, shape[1], dtype=np.float32)[None, :, None].squeeze(-1) if img.ndim == 2 else 0
    exact = cv2.GaussianBlur(img, (0, 0), sigma)
    out = wide_blur(img, sigma)
    assert out.shape == img.shape and out.dtype == np.float32
    assert np.abs(out - exact).max() < 1e-3 * exact.mean()


def test_narrow_blur_is_the_plain_call():
    img = np.random.default_rng(2).random((50, 60)).astype(np.float32)
    assert np.array_equal(wide_blur(img, 3.0), cv2.GaussianBlur(img, (0, 0), 3.0))
