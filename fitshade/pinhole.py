"""The pinhole camera's pixel-to-surface mapping on the host, without JAX.

`shared/DESIGN.md`: the camera sits at the eye-space origin looking along −z; with
focal length `f = (W/2)/tan(fov/2)` pixels and principal point `(px, py)` (the image
centre by default) pixel coordinates `(x, y)` are the ray `((x − px)/f, −(y − py)/f,
−1)`; the unit sphere's centre `c` is in eye space, sphere radii. The fit's pixel
selection uses these in float64, as `fitshade.disc` does for the orthographic
camera; `fitshade.scene.Pinhole` is the same mapping for traced code (rendering).
"""

import math

import numpy as np

from .disc import grid_offsets


def focal_length(width: int, fov: float) -> float:
    """`f` in pixels for a horizontal field of view of `fov` degrees."""
    return (width / 2) / math.tan(math.radians(fov) / 2)


def principal_point(width: int, height: int, principal=None) -> tuple[float, float]:
    """`(px, py)` in pixel coordinates: `principal`, or the image centre."""
    if principal is None:
        return width / 2, height / 2
    px, py = (float(value) for value in principal)
    return px, py


def rays(x: np.ndarray, y: np.ndarray, focal: float, principal) -> np.ndarray:
    """The unnormalised ray directions `(..., 3)` through pixel coordinates `x`, `y`."""
    px, py = principal
    u, v = np.broadcast_arrays((x - px) / focal, (py - y) / focal)
    return np.stack([u, v, -np.ones_like(u)], axis=-1)


def intersect(directions: np.ndarray, centre) -> tuple[np.ndarray, np.ndarray]:
    """`(hit, point)`: whether each ray from the origin meets the unit sphere at
    `centre`, and the nearer meeting point (0 where it misses).

    The nearer root of `a t² − 2 b t + c = 0` is taken as `c / (b + √(b² − a c))`,
    which does not cancel.
    """
    centre = np.asarray(centre, np.float64)
    a = np.sum(directions * directions, axis=-1)
    b = directions @ centre
    c = centre @ centre - 1
    discriminant = b * b - a * c
    hit = (discriminant > 0) & (b > 0)
    root = np.sqrt(np.maximum(discriminant, 0))
    t = np.where(hit, c / np.where(hit, b + root, 1), 0)
    return hit, t[..., None] * directions


def wholly_inside(height: int, width: int, focal: float, principal, centre,
                  margin: float = 0.0) -> np.ndarray:
    """`(H, W)`: the pixels whose centre and four corners' rays meet the sphere;
    with `margin`, the corners of the pixel's square widened by `margin` pixels
    on every side (the footprint of a blurred pixel).

    The outline (the tangent cone's section) is convex, so such a pixel's whole
    square is inside; these are the only pixels a fit uses.
    """
    inside = _hits(np.arange(width) + 0.5, np.arange(height)[:, None] + 0.5, focal,
                   principal, centre)
    if margin == 0:
        # Neighbouring pixels share corners: the (H + 1) × (W + 1) grid is tested
        # once.
        corners = _hits(np.arange(width + 1.0), np.arange(height + 1.0)[:, None],
                        focal, principal, centre)
        for rows in (slice(None, -1), slice(1, None)):
            for columns in (slice(None, -1), slice(1, None)):
                inside &= corners[rows, columns]
        return inside
    x, y = np.arange(width) + 0.5, np.arange(height)[:, None] + 0.5
    half = 0.5 + margin
    for dx in (-half, half):
        for dy in (-half, half):
            inside &= _hits(x + dx, y + dy, focal, principal, centre)
    return inside


def _hits(x: np.ndarray, y: np.ndarray, focal: float, principal, centre
          ) -> np.ndarray:
    """Whether the rays through pixel coordinates `x`, `y` (broadcasting) meet the
    sphere: `(D·C)² > |D|² (|C|² − 1)` with `D·C > 0`, as `intersect` decides."""
    px, py = principal
    cx, cy, cz = (float(value) for value in centre)
    u, v = (x - px) / focal, (py - y) / focal
    b = u * cx + v * cy - cz
    a = u * u + v * v + 1
    return (b * b - a * (cx * cx + cy * cy + cz * cz - 1) > 0) & (b > 0)


def sample_geometry(index: np.ndarray, width: int, offsets, focal: float,
                    principal, centre) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(point, normal, view)`, each `(n², P, 3)` in float64, at the `n×n`
    sub-samples of the pixels with flat indices `index` (whose footprint must lie
    inside the outline): the surface point (eye space), the unit normal and the
    unit direction towards the camera. `offsets`: the `n` sample positions per
    side (`fitshade.disc.grid_offsets`; a `PixelResponse`'s are
    `fitshade.response.PixelResponse.offsets`)."""
    rows, columns = np.divmod(index, width)
    offsets = grid_offsets(offsets)
    n = offsets.size
    sub_x = columns[None, None, :] + offsets[None, :, None]  # one row of n offsets
    sub_y = rows[None, None, :] + offsets[:, None, None]  # one column of n offsets
    directions = rays(sub_x, sub_y, focal, principal)
    _, point = intersect(directions, centre)
    normal = _normalise(point - np.asarray(centre, np.float64))
    view = -_normalise(directions)
    return tuple(x.reshape(n * n, index.size, 3) for x in (point, normal, view))


def _normalise(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
