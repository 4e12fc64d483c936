"""What every detector shares: its one error type and the check of its input image."""

import numpy as np


class DetectionError(ValueError):
    """The image does not show a sphere (or its light) clearly; one-line message."""


def check_image(linear) -> np.ndarray:
    """`linear` as a float64 `(H, W, 3)` array (a grey `(H, W)` one repeated), or a
    `DetectionError` saying why it cannot hold a sphere."""
    image = np.asarray(linear, dtype=np.float64)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=-1)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise DetectionError(f"expected an (H, W, 3) image, got shape {image.shape}")
    height, width = image.shape[:2]
    if min(height, width) < 8:
        raise DetectionError(f"image is too small to hold a sphere ({width}x{height})")
    if not np.all(np.isfinite(image)):
        raise DetectionError("image contains NaN or inf")
    return image

