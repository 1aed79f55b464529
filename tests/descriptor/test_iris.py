"""The LiDAR-Iris baseline on images built by hand."""

import numpy as np

from poleimage.descriptor.iris import IrisConfig, iris_codes, iris_distances, log_gabor_bank


def _img(seed: int, p: float = 0.03) -> np.ndarray:
    return (np.random.default_rng(seed).random((80, 360)) < p).astype(np.uint8)


def test_log_gabor_bank_peaks_at_its_wavelengths() -> None:
    bank = log_gabor_bank(360)
    cfg = IrisConfig()
    f = np.fft.fftfreq(360)
    for s in range(cfg.scales):
        peak = f[np.argmax(bank[s])]
        assert abs(1 / peak - cfg.min_wavelength * cfg.mult**s) < 0.1 * cfg.min_wavelength * cfg.mult**s
    assert np.all(bank[:, f <= 0] == 0)


def test_rolled_image_is_at_distance_zero_and_others_are_near_a_half() -> None:
    a, b = _img(1), _img(2)
    codes = iris_codes(np.stack([np.roll(a, 123, axis=1), b]))
    d = iris_distances(iris_codes(a), codes)
    assert d.shape == (1, 2)
    assert d[0, 0] < 1e-4
    assert 0.3 < d[0, 1] < 0.6


def test_distance_is_the_fraction_of_differing_valid_bits_at_the_best_shift() -> None:
    a = _img(3)
    b = a.copy()
    b[:40] = _img(4)[:40]  # half the rows replaced
    ca, cb = iris_codes(a), iris_codes(b)
    both = ca.valid[0] & cb.valid[0]
    expected = ((ca.bits[0] ^ cb.bits[0]) & both).sum() / both.sum()  # at shift 0, which is the best
    assert abs(iris_distances(ca, cb)[0, 0] - expected) < 1e-3


def test_empty_image_is_at_distance_one() -> None:
    d = iris_distances(iris_codes(np.zeros((80, 360), np.uint8)), iris_codes(_img(5)))
    assert d[0, 0] == 1.0
