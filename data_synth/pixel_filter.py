"""A pixel's value from samples: K×K point samples, or the mean over its area (box).

Every renderer here hands a function of the image-plane coordinates `(u, v)` (any
array shape) to `pixel_mean`, which decides where to sample it.
"""

from collections.abc import Callable

import numpy as np

# `supersample="box"`: on the pixels the silhouette crosses, this many midpoint
# samples per side; elsewhere the shading is smooth and Gauss-Legendre nodes
# integrate it far more accurately than that many midpoints would.
BOX_SAMPLES = 16
_GAUSS_NODES = 4


def samples_per_side(supersample) -> int:
    """K for `supersample=K`, `BOX_SAMPLES` for `"box"`; a clear error otherwise."""
    if isinstance(supersample, str) and supersample == "box":
        return BOX_SAMPLES
    if (
        isinstance(supersample, str)
        or int(supersample) != supersample
        or supersample < 1
    ):
        raise ValueError(
            f"supersample must be an integer >= 1 or 'box', got {supersample!r}"
        )
    return int(supersample)


def pixel_mean(
    width: int,
    height: int,
    sphere: tuple[float, float, float],
    supersample: int | str,
    sample: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    silhouette_radius: float | None = None,
    edge_pixels: np.ndarray | None = None,
) -> np.ndarray:
    """Each pixel's value: the mean of `sample(u, v)` over its samples.

    **Arguments:**

    - `sphere`: `(cx, cy, r)`; a point `(x, y)` of the image is
      `u = (x − cx)/r`, `v = (cy − y)/r`.
    - `supersample`: K, the mean of K×K samples at
      `(j + (a + 0.5)/K, i + (b + 0.5)/K)`; or `"box"`, the mean over the pixel's
      area: `BOX_SAMPLES`×`BOX_SAMPLES` such samples on the pixels whose square the
      silhouette crosses (the samples `coverage` counts), and a 4×4 Gauss-Legendre
      product rule on the others, where the integrand is smooth.
    - `sample`: maps `u`, `v` of any shape `S` to values of shape `S + (C,)`.
    - `silhouette_radius`: the silhouette's radius in pixels (the pixels it crosses
      are those whose centre is within `√½` of it).
    - `edge_pixels`: instead of `silhouette_radius`, a `(height, width)` boolean
      mask of the pixels the silhouette may cross (an outline that is no circle).

    **Returns:**

    A float64 array of shape `(height, width, C)`.
    """
    if supersample != "box":
        per_side = samples_per_side(supersample)
        steps = (np.arange(per_side) + 0.5) / per_side
        weights = np.full(per_side, 1.0 / per_side)
        return _product_rule(width, height, sphere, sample, steps, weights)
    nodes, weights = np.polynomial.legendre.leggauss(_GAUSS_NODES)
    total = _product_rule(width, height, sphere, sample, (nodes + 1) / 2, weights / 2)
    cx, cy, r = sphere
    if edge_pixels is None:
        x = np.arange(width) + 0.5
        y = np.arange(height) + 0.5
        distance = np.hypot(x[None, :] - cx, y[:, None] - cy)
        edge_pixels = np.abs(distance - silhouette_radius) < np.sqrt(0.5) + 1e-9
    rows, cols = np.nonzero(edge_pixels)
    steps = (np.arange(BOX_SAMPLES) + 0.5) / BOX_SAMPLES
    offset_x, offset_y = (grid.ravel() for grid in np.meshgrid(steps, steps))
    u = (cols[:, None] + offset_x[None, :] - cx) / r
    v = (cy - (rows[:, None] + offset_y[None, :])) / r
    total[rows, cols] = sample(u, v).mean(axis=1)
    return total


def _product_rule(width, height, sphere, sample, steps, weights):
    """`Σ_a Σ_b w_a w_b sample(point at offsets (steps[a], steps[b]))` per pixel."""
    cx, cy, r = sphere
    total = None
    for offset_y, weight_y in zip(steps, weights):
        for offset_x, weight_x in zip(steps, weights):
            u = (np.arange(width) + offset_x - cx) / r
            v = (cy - (np.arange(height) + offset_y)) / r
            values = sample(*np.broadcast_arrays(u[None, :], v[:, None]))
            term = weight_x * weight_y * values
            total = term if total is None else total + term
    return total
