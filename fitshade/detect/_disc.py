"""The orthographic sphere's one pixel-to-surface mapping (`shared/DESIGN.md`)."""

import numpy as np


def disc_coordinates(height: int, width: int, sphere) -> tuple[np.ndarray, np.ndarray]:
    """`(u, v)` of every pixel centre, `(H, W)` each, in sphere radii.

    The centre of pixel (row i, column j) is at `(j + 0.5, i + 0.5)`, y down, and maps
    to `u = (x − cx)/r`, `v = (cy − y)/r`: inside the silhouette where `u² + v² < 1`,
    with normal `(u, v, √(1 − u² − v²))`.
    """
    cx, cy, r = (float(value) for value in sphere)
    u = (np.arange(width) + 0.5 - cx) / r
    v = (cy - (np.arange(height) + 0.5)) / r
    return np.meshgrid(u, v)
