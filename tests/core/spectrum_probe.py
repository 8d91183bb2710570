"""Brute-force spectrum probe: sample a light field densely on a grid over some of its dimensions
around a ray, window it with a Gaussian, FFT it and measure the covariance of the amplitude
spectrum in cycles per unit. Used by the covariance tests to check predictions against
measurements, in the spirit of paper section 7.1.

Sampling a slice (other dimensions fixed) measures the marginal of the spectrum over the probed
frequencies, whose covariance is the probed sub-block of the 5x5 prediction.
"""
from __future__ import annotations

import numpy as np

WINDOW_SIGMAS = 4.0    # the grid's half-width spans this many window standard deviations


def measure(field, dims, half_widths, n=32, center=None):
    """Measured spectrum covariance (k, k) over the probed dims (k = len(dims)).

    field: callable taking z (M, 5) float64 points -> (M,) radiance; dims: indices into
    (x, y, theta, phi, t); half_widths (k,) grid half-extent per probed dim; n points per dim;
    center (5,) the ray's coordinates (default 0). Returns (cov, window_cov): the window's own
    spectrum covariance (diagonal) is what the Gaussian window adds by convolution."""
    dims = list(dims)
    k = len(dims)
    hw = np.broadcast_to(np.asarray(half_widths, np.float64), (k,))
    step = 2.0 * hw / n
    axes = [(np.arange(n) - n // 2) * step[i] for i in range(k)]
    grids = np.meshgrid(*axes, indexing="ij")
    z = np.zeros((grids[0].size, 5)) + (np.zeros(5) if center is None else np.asarray(center, float))
    for i, dim in enumerate(dims):
        z[:, dim] += grids[i].reshape(-1)
    vals = np.asarray(field(z), np.float64).reshape(grids[0].shape)
    sig = hw / WINDOW_SIGMAS
    win = np.ones_like(vals)
    for i in range(k):
        shape = [1] * k
        shape[i] = n
        win = win * np.exp(-0.5 * (axes[i] / sig[i]) ** 2).reshape(shape)
    F = np.abs(np.fft.fftn(vals * win))
    freqs = np.meshgrid(*[np.fft.fftfreq(n, step[i]) for i in range(k)], indexing="ij")
    W = F / F.sum()
    cov = np.empty((k, k))
    for i in range(k):
        for j in range(k):
            cov[i, j] = np.sum(W * freqs[i] * freqs[j])
    return cov, np.diag(1.0 / (2.0 * np.pi * sig) ** 2)


def principal_angle_deg(A, B):
    """Angle (degrees, in [0, 90]) between the leading eigenvectors of symmetric A and B."""
    a = np.linalg.eigh(A)[1][:, -1]
    b = np.linalg.eigh(B)[1][:, -1]
    return float(np.degrees(np.arccos(min(1.0, abs(a @ b)))))


def eigen_ratios(A, B):
    """Ratios of the sorted eigenvalues of A over those of B."""
    return np.linalg.eigvalsh(A) / np.linalg.eigvalsh(B)


def correlation(A, i, j):
    """Correlation coefficient A_ij / sqrt(A_ii A_jj)."""
    return float(A[i, j] / np.sqrt(A[i, i] * A[j, j]))
