import numpy as np
import pytest

from icenav.core.robust import MAD_TO_SIGMA, mad_sigma, median


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64, np.uint8])
@pytest.mark.parametrize("n", [1, 2, 3, 10, 11, 25600, 25601])
def test_median_is_numpys_bit_for_bit(dtype, n):
    rng = np.random.default_rng(n)
    for _ in range(10):
        x = (rng.normal(size=n) * 100 + 120).astype(dtype)
        assert median(x) == float(np.median(x))
        assert median(x.reshape(1, -1)) == float(np.median(x))


def test_median_of_known_values_and_empty():
    assert median(np.array([3.0, 1.0, 2.0])) == 2.0
    assert median(np.array([4.0, 1.0, 3.0, 2.0])) == 2.5
    assert np.isnan(median(np.array([])))


def test_mad_sigma_of_a_gaussian_and_numpys_formula():
    rng = np.random.default_rng(0)
    x = rng.normal(5.0, 2.0, 200001).astype(np.float32)
    assert mad_sigma(x) == pytest.approx(2.0, rel=0.01)
    want = MAD_TO_SIGMA * float(np.median(np.abs(x - np.median(x))))
    assert mad_sigma(x) == want
    c = float(np.median(x))
    assert mad_sigma(x, c) == want
