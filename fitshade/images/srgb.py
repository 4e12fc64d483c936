"""The sRGB transfer curve (IEC 61966-2-1), the exact piecewise form."""

import numpy as np


def _float_array(x) -> np.ndarray:
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    return x


def srgb_encode(linear) -> np.ndarray:
    """Linear values to sRGB-encoded ones (IEC 61966-2-1, the exact piecewise curve).

    **Arguments:**

    - `linear`: an array of any shape. Negative values are clipped to 0; values above 1
      are not clipped (the curve simply continues).

    **Returns:**

    An array of the same shape; floating input keeps its dtype, anything else becomes
    float64.
    """
    x = np.maximum(_float_array(linear), 0)
    # The power is taken of max(x, threshold) so that no branch sees a value it
    # should not (np.where evaluates both).
    power = 1.055 * np.maximum(x, 0.0031308) ** (1 / 2.4) - 0.055
    return np.where(x <= 0.0031308, 12.92 * x, power).astype(x.dtype, copy=False)


def srgb_decode(encoded) -> np.ndarray:
    """sRGB-encoded values to linear ones (IEC 61966-2-1, the exact piecewise curve).

    **Arguments:**

    - `encoded`: an array of any shape, code values scaled to [0, 1]; values outside
      [0, 1] are clipped to it first.

    **Returns:**

    An array of the same shape in [0, 1]; floating input keeps its dtype, anything
    else becomes float64.
    """
    x = np.clip(_float_array(encoded), 0, 1)
    power = ((np.maximum(x, 0.04045) + 0.055) / 1.055) ** 2.4
    return np.where(x <= 0.04045, x / 12.92, power).astype(x.dtype, copy=False)
