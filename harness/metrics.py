"""Image-quality scores for warped frames against ground truth (pure numpy, no I/O).

All images are linear float RGB as the layers store them, compared after clipping to [0, 1]
(what ``final.png`` shows). A ``mask`` restricts a score to some pixels (for example the
reflective ones, or those the warp defined); scores over an empty mask are NaN.

* ``psnr``: 10 log10(1 / MSE) over the masked pixels and all channels.
* ``ssim``: structural similarity (Wang et al. 2004) per channel with an 11-tap Gaussian
  window, sigma 1.5, K1 = 0.01, K2 = 0.03, data range 1; the SSIM map is averaged over
  channels and then over the masked pixels.
* ``flip``: NVIDIA's FLIP (the ``flip-evaluator`` package), LDR, mean over masked pixels.
* ``temporal_flicker``: how much the error itself changes from one displayed frame to the
  next: mean over pixels of | e_t - e_(t-1) |, e the per-pixel mean absolute error.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.floating]
Mask = NDArray[np.bool_]

SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5  # 11 taps: radius int(3.5 * 1.5 + 0.5) = 5
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def _clipped(image: Image) -> NDArray[np.float64]:
    return np.clip(np.asarray(image, np.float64), 0.0, 1.0)


def _check(a: Image, b: Image, mask: Mask | None) -> Mask:
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} and {b.shape}")
    if mask is None:
        return np.ones(a.shape[:2], np.bool_)
    if mask.shape != a.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match the images {a.shape[:2]}")
    return np.asarray(mask, np.bool_)


def psnr(a: Image, b: Image, mask: Mask | None = None) -> float:
    """Peak signal-to-noise ratio in dB (inf for identical pixels, NaN for an empty mask)."""
    mask = _check(a, b, mask)
    if not mask.any():
        return float("nan")
    mse = float(np.mean((_clipped(a) - _clipped(b))[mask] ** 2))
    return float("inf") if mse == 0.0 else float(10.0 * np.log10(1.0 / mse))


def ssim_map(a: Image, b: Image) -> NDArray[np.float64]:
    """Per-pixel SSIM averaged over channels, shape (H, W)."""
    from scipy import ndimage  # the harness extra: scoring is the harness's

    x, y = _clipped(a), _clipped(b)
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]

    def blur(image: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.empty_like(image)
        for channel in range(image.shape[-1]):
            out[..., channel] = ndimage.gaussian_filter(
                image[..., channel], SSIM_SIGMA, mode="reflect", truncate=SSIM_TRUNCATE
            )
        return out

    mean_x, mean_y = blur(x), blur(y)
    var_x = blur(x * x) - mean_x**2
    var_y = blur(y * y) - mean_y**2
    cov = blur(x * y) - mean_x * mean_y
    numerator = (2 * mean_x * mean_y + SSIM_C1) * (2 * cov + SSIM_C2)
    denominator = (mean_x**2 + mean_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2)
    result: NDArray[np.float64] = (numerator / denominator).mean(axis=-1)
    return result


def ssim(a: Image, b: Image, mask: Mask | None = None) -> float:
    mask = _check(a, b, mask)
    if not mask.any():
        return float("nan")
    return float(ssim_map(a, b)[mask].mean())


def flip_map(reference: Image, test: Image) -> NDArray[np.float32]:
    """Per-pixel FLIP error in [0, 1] (LDR), shape (H, W)."""
    import flip_evaluator

    error, _, _ = flip_evaluator.evaluate(
        np.ascontiguousarray(_clipped(reference), np.float32),
        np.ascontiguousarray(_clipped(test), np.float32),
        "LDR",
        applyMagma=False,
        computeMeanError=False,
    )
    result: NDArray[np.float32] = np.asarray(error, np.float32).reshape(reference.shape[:2])
    return result


def flip(reference: Image, test: Image, mask: Mask | None = None) -> float:
    mask = _check(reference, test, mask)
    if not mask.any():
        return float("nan")
    return float(flip_map(reference, test)[mask].mean())


def error_map(a: Image, b: Image) -> NDArray[np.float64]:
    """Per-pixel mean absolute error over channels, (H, W)."""
    result: NDArray[np.float64] = np.abs(_clipped(a) - _clipped(b)).mean(axis=-1)
    return result


def temporal_flicker(
    previous_error: NDArray[np.floating],
    error: NDArray[np.floating],
    mask: Mask | None = None,
) -> float:
    """Mean | e_t - e_(t-1) | over the masked pixels of two consecutive error maps."""
    if previous_error.shape != error.shape:
        raise ValueError("error maps differ in shape")
    mask = np.ones(error.shape, np.bool_) if mask is None else mask
    if not mask.any():
        return float("nan")
    return float(np.abs(np.asarray(error, np.float64) - previous_error)[mask].mean())
