"""Sub-pixel points on a silhouette's outline, read across it from a close guess.

Shared by the circle (orthographic) and the ellipse (pinhole) detectors: each hands
in its outline as a function of a parameter in [0, 1) that gives points on the
guessed outline and their outward unit normals in the image.
"""

from typing import NamedTuple

import numpy as np

_STEP = 0.125
_OFFSETS = np.arange(-6.0, 3.0 + _STEP / 2, _STEP)  # along a normal, from the outline
_DEPTHS = np.array([1.5, 2.5, 3.5, 4.5])  # where the level inside the edge is read
_RAYS_PER_SECTOR = 8  # rays about 1 px apart, averaged in sectors against noise
# The level 4.5 px inside a silhouette over that 1.5 px inside: sqrt(3) for a dark
# rim; far more only for something that fades out smoothly, like a highlight.
MAX_GROWTH = 4.0


class Edges(NamedTuple):
    """What `edge_points` reads off an outline."""

    points: np.ndarray  # (n, 2) sub-pixel outline points, pixels
    weights: np.ndarray  # (n,) in (0, 1]: how far each stands out
    growth: float  # the level 4.5 px inside the edge over that 1.5 px inside
    arc: float  # degrees of the outline (by its parameter) that gave a point


def bilinear(image, x, y):
    """`image` sampled at pixel coordinates `(x, y)` (centres at `j + 0.5`)."""
    height, width = image.shape[:2]
    fx = np.clip(x - 0.5, 0, width - 1)
    fy = np.clip(y - 0.5, 0, height - 1)
    j0 = np.minimum(np.floor(fx).astype(int), width - 2)
    i0 = np.minimum(np.floor(fy).astype(int), height - 2)
    tx, ty = fx - j0, fy - i0
    if image.ndim == 3:
        tx, ty = tx[..., None], ty[..., None]
    top = image[i0, j0] * (1 - tx) + image[i0, j0 + 1] * tx
    bottom = image[i0 + 1, j0] * (1 - tx) + image[i0 + 1, j0 + 1] * tx
    return top * (1 - ty) + bottom * ty


def circle_outline(circle):
    """`circle` `(cx, cy, r)` as an outline for `edge_points`, and its length."""
    cx, cy, r = circle

    def outline(t):
        angle = 2 * np.pi * t
        normal = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        return np.array([cx, cy]) + r * normal, normal

    return outline, 2 * np.pi * r


def edge_points(signal, sigma, threshold, outline, length):
    """Sub-pixel outline points: where the profile across the edge, averaged over a
    short sector of normals to the guessed outline, falls to the value a
    half-covered pixel would have. Sectors whose profile leaves the image (where
    the frame cuts the sphere) give no point: the frame is not the outline.

    The profile is the signal's component along the sector's own colour difference
    from the background, so noise averages out instead of adding up. The level next
    to the edge is not constant: near the rim `N·L` goes like `a + b·sqrt(depth)`.
    That model, fitted to the levels one to five pixels in, gives the value of a
    half-covered pixel, `a/2 + b·(2/3)·0.5**1.5`. Sectors where the sphere does not
    stand out from the background give no point.

    **Arguments:**

    - `signal`: `(H, W, C)`, the image less its background.
    - `sigma`, `threshold`: the background's noise and the level that marks the
      sphere.
    - `outline`: maps parameters `t` `(n,)` in [0, 1) to points `(n, 2)` on the
      guessed outline and their outward unit normals `(n, 2)`, in pixels.
    - `length`: the outline's length in pixels.

    **Returns:**

    `Edges`: the points, their weights, `growth` (the median over the visible
    sectors of the level 4.5 px inside the edge over that 1.5 px inside) and
    `arc`, the degrees of outline whose sectors gave a point.
    """
    sectors = max(16, int(length / _RAYS_PER_SECTOR))
    count = sectors * _RAYS_PER_SECTOR
    base, normal = outline((np.arange(count) + 0.5) / count)
    steps = np.concatenate([_OFFSETS, -_DEPTHS])
    xs = base[:, 0, None] + normal[:, 0, None] * steps
    ys = base[:, 1, None] + normal[:, 1, None] * steps
    height, width = signal.shape[:2]
    within = (xs > 0.5) & (xs < width - 0.5) & (ys > 0.5) & (ys < height - 0.5)
    within = np.all(within.reshape(sectors, -1), axis=1)
    samples = bilinear(signal, xs, ys)  # (rays, steps, channels)
    samples = samples.reshape(sectors, _RAYS_PER_SECTOR, len(steps), -1).mean(axis=1)
    inner = samples[:, len(_OFFSETS):]  # (sectors, depths, channels)
    direction = inner.mean(axis=1)
    norm = np.linalg.norm(direction, axis=-1, keepdims=True)
    direction = direction / np.maximum(norm, 1e-30)
    profile = np.einsum("soc,sc->so", samples[:, : len(_OFFSETS)], direction)
    levels = np.einsum("sdc,sc->sd", inner, direction)
    basis = np.stack([np.ones_like(_DEPTHS), np.sqrt(_DEPTHS)], axis=-1)
    coef = np.linalg.lstsq(basis, levels.T, rcond=None)[0]  # (2, sectors)
    half = 0.5 * coef[0] + (2 / 3) * 0.5**1.5 * coef[1]
    noise = sigma / np.sqrt(_RAYS_PER_SECTOR)
    visible = within & (half > max(4 * noise, 0.5 * threshold))
    level = profile - half[:, None]
    start = np.searchsorted(_OFFSETS, -1.5)
    mid_point, mid_normal = outline((np.arange(sectors) + 0.5) / sectors)
    points, strength, sector = [], [], []
    for k in np.flatnonzero(visible):
        row = level[k, start:]
        below = np.flatnonzero(row <= 0)
        if below.size == 0 or below[0] == 0:
            continue
        m = below[0]
        a, b = row[m - 1], row[m]
        offset = _OFFSETS[start + m - 1] + _STEP * a / (a - b)
        if abs(offset) > 2:
            continue
        points.append(mid_point[k] + mid_normal[k] * offset)
        strength.append(half[k])
        sector.append(k)
    # Where the rim fades into the background (near the terminator) the profile
    # model holds least: such points count less, the faintest not at all.
    strength = np.asarray(strength) / max(strength, default=1.0)
    use = strength > 0.05
    points = np.asarray(points).reshape(-1, 2)[use]
    ratio = levels[visible, -1] / np.maximum(levels[visible, 0], 1e-30)
    growth = float(np.median(ratio)) if ratio.size else 1.0
    arc = 360.0 * np.unique(np.asarray(sector, int)[use]).size / sectors
    return Edges(points, np.minimum(strength[use] / 0.5, 1.0), growth, arc)
