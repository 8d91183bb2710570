"""texture_covariance against spectra measured by a plain FFT of large periodic textures: a sharp,
high-contrast checker (edge harmonics up to the texel Nyquist rate) and a smooth texture (Gaussian
spectrum). The reference moment is the amplitude-weighted second moment along x of the unwindowed
spectrum of a 512 x 512 texture without its mean; texture_covariance sees a 64 x 64 window of it."""
import numpy as np
import pytest

from core import covariance as cv


def checker(n, cell, lo, hi):
    i = np.arange(n) // cell
    return np.where((i[:, None] + i[None, :]) % 2 == 0, hi, lo).astype(np.float64)


def smooth(n, s, rng):
    """Texture whose power spectrum is Gaussian with std s cycles/texel per axis, mean 0.5."""
    f = np.fft.fftfreq(n)
    g = np.exp(-(f[:, None] ** 2 + f[None, :] ** 2) / (4 * s ** 2))
    noise = np.real(np.fft.ifft2(np.fft.fft2(rng.normal(size=(n, n))) * g))
    return 0.5 + 0.15 * noise / noise.std()


def reference_moment(img):
    F = np.abs(np.fft.fft2(img - img.mean()))
    fx = np.fft.fftfreq(img.shape[1])[None, :]
    return (F * fx * fx).sum() / F.sum()


@pytest.mark.parametrize("cell", [4, 8, 16])
def test_checker_keeps_edge_harmonics(cell):
    big = checker(512, cell, 0.15, 0.85)
    C = cv.texture_covariance(big[:64, :64], 1.0)
    fundamental = (0.5 / cell) ** 2                    # per-axis square of the (1, 1) harmonic
    ref = reference_moment(big)
    assert C[0, 0] >= 0.5 * ref                        # the mean's weight costs at most half
    assert C[0, 0] >= 2.0 * fundamental                # far more than the fundamental alone
    assert C[0, 0] <= 0.25 and abs(C[0, 0] / C[1, 1] - 1) < 0.05


def test_low_relative_contrast_checker_gets_little():
    hi = cv.texture_covariance(checker(64, 8, 0.15, 0.85), 1.0)
    lo = cv.texture_covariance(checker(64, 8, 0.49, 0.51), 1.0)    # 4 % contrast about the mean
    dark = cv.texture_covariance(checker(64, 8, 0.0, 0.02), 1.0)   # dim but full contrast
    assert lo[0, 0] < 0.2 * hi[0, 0] and dark[0, 0] > 0.5 * hi[0, 0]


@pytest.mark.parametrize("s", [0.02, 0.04])
def test_smooth_texture_not_overestimated(s):
    t = smooth(512, s, np.random.default_rng(3))
    C = cv.texture_covariance(t[:64, :64], 1.0)
    ref = reference_moment(t)                          # 2 s^2: amplitude std is sqrt(2) s
    assert 0.1 * ref <= C[0, 0] <= 1.2 * ref
