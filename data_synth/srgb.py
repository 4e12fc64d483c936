"""The sRGB transfer curve of IEC 61966-2-1, exactly (never a plain 2.2 power)."""

import numpy as np

# The linear segment ends at this linear value / this encoded value. The two are not
# exactly each other's image (12.92 · 0.0031308 = 0.040449936); the standard's
# curve jumps by about 3e-8 there, which is below any 16-bit code step.
_LINEAR_KNEE = 0.0031308
_ENCODED_KNEE = 0.04045


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Encode linear values with the sRGB curve.

    Values ≤ 0.0031308 (negative ones included, as noise makes them) follow the line
    `12.92 x`; above, `1.055 x^(1/2.4) − 0.055`. Nothing is clipped: values above 1
    encode above 1, and `quantise` clips.

    **Returns:**

    A float64 array of the same shape.
    """
    x = np.asarray(linear, dtype=np.float64)
    # The power is taken of the clamped value so that negative inputs raise no warning.
    curve = 1.055 * np.maximum(x, _LINEAR_KNEE) ** (1 / 2.4) - 0.055
    return np.where(x <= _LINEAR_KNEE, 12.92 * x, curve)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """Decode sRGB-encoded values to linear, the inverse of `srgb_encode`.

    Values ≤ 0.04045 follow `c / 12.92`; above, `((c + 0.055)/1.055)^2.4`.

    **Returns:**

    A float64 array of the same shape.
    """
    c = np.asarray(encoded, dtype=np.float64)
    curve = ((np.maximum(c, _ENCODED_KNEE) + 0.055) / 1.055) ** 2.4
    return np.where(c <= _ENCODED_KNEE, c / 12.92, curve)
