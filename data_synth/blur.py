"""A lens's blur: a Gaussian point-spread applied to an image, in float64."""

import math

import numpy as np


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Convolve an image with a Gaussian of `sigma` pixels, separably.

    The kernel is the Gaussian sampled at whole-pixel offsets out to
    `ceil(4·sigma)` and normalised to sum 1; beyond the frame the image repeats
    its edge pixels. To model a continuous point-spread on pixels of a finite
    size, render at `M` times the resolution, blur by `M·sigma` and average
    `M×M` blocks.

    **Arguments:**

    - `image`: `(height, width)` or `(height, width, channels)` values.
    - `sigma`: the standard deviation in pixels, ≥ 0; 0 returns an unchanged copy.

    **Returns:**

    A float64 array of the same shape.
    """
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma!r}")
    image = np.array(image, dtype=np.float64)
    if image.ndim not in (2, 3):
        raise ValueError(f"image must be (height, width[, channels]), got shape "
                         f"{image.shape}")
    if sigma == 0:
        return image
    radius = math.ceil(4 * sigma)
    offsets = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 * (offsets / sigma) ** 2)
    kernel /= kernel.sum()
    for axis in (0, 1):
        pad = [(0, 0)] * image.ndim
        pad[axis] = (radius, radius)
        padded = np.pad(image, pad, mode="edge")
        length = image.shape[axis]
        blurred = np.zeros_like(image)
        for weight, shift in zip(kernel, range(2 * radius + 1)):
            blurred += weight * np.take(padded, np.arange(shift, shift + length),
                                        axis=axis)
        image = blurred
    return image
