"""What a camera or an image file does to a render: noise and integer quantisation."""

import numpy as np


def add_noise(image: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """Add independent Gaussian noise of standard deviation `sigma` to every value.

    The noise is in *linear* radiance units: add it to the render before any sRGB
    encoding or quantisation, as a sensor would. The result is not clipped.

    **Arguments:**

    - `image`: linear values, any shape.
    - `sigma`: standard deviation, ≥ 0; 0 returns an unchanged copy.
    - `seed`: seeds `numpy.random.default_rng`, so equal seeds give equal noise.

    **Returns:**

    A float64 array of the same shape.
    """
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma!r}")
    image = np.asarray(image, dtype=np.float64)
    noise = np.random.default_rng(seed).normal(0.0, sigma, size=image.shape)
    return image + noise


def quantise(values01: np.ndarray, bits: int) -> np.ndarray:
    """Turn values in [0, 1] into integer codes `0 … 2^bits − 1`.

    Values are clipped to [0, 1], scaled by `2^bits − 1` and rounded to the nearest
    code (an exact tie goes to the even code, as `numpy.rint` does). Code `c` thus
    stands for the value `c / (2^bits − 1)`.

    **Arguments:**

    - `values01`: encoded values (sRGB-encoded, or linear for a linear file).
    - `bits`: 8 or 16.

    **Returns:**

    A `uint8` (8 bits) or `uint16` (16 bits) array of the same shape.
    """
    dtypes = {8: np.uint8, 16: np.uint16}
    if bits not in dtypes:
        raise ValueError(f"bits must be 8 or 16, got {bits!r}")
    values = np.asarray(values01, dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise ValueError("cannot quantise NaN or infinite values")
    top = 2**bits - 1
    return np.rint(np.clip(values, 0.0, 1.0) * top).astype(dtypes[bits])
