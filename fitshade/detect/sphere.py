"""Finding the sphere's silhouette in an image, for `--sphere auto`.

NumPy only (the CLI runs this before JAX is imported). The background level is read
off the image's border, the pixels that differ from it form the sphere's mask, a
robust circle fit (RANSAC, then least squares) finds the outline among the mask's
boundary points, and sub-pixel edge points along rays from the centre refine it. Only
the part of the outline that stands out from the background enters the fit, so a
sphere whose unlit side is as dark as the background is still found from its lit arc;
when too little of the outline is visible the answer is an error, not a guess.
"""

from typing import NamedTuple

import numpy as np

from ._circle_fit import (
    INLIER_PX,
    MIN_RADIUS,
    arc_degrees,
    geometric_fit,
    near_circle,
    ransac_circle,
    robust_fit,
)
from ._edges import MAX_GROWTH, circle_outline, edge_points
from ._input import DetectionError, check_image

MIN_ARC_DEGREES = 120  # less visible outline than this is too little to trust
_EDGE_TOLERANCE = 0.5  # how far (px) the circle may poke out of the image


def find_sphere(linear, *, coverage=None) -> tuple[float, float, float]:
    """The sphere's silhouette `(cx, cy, r)` in pixels (pixel centres at `j + 0.5`).

    **Arguments:**

    - `linear`: `(H, W, 3)` linear image of one sphere on a uniform background (any
      colour; it is estimated from the image's border).
    - `coverage`: optional `(H, W)` alpha in [0, 1] (an RGBA file's alpha); when it
      shows a silhouette it is used instead of the colours.

    **Returns:**

    `(cx, cy, r)` as floats. On noiseless anti-aliased images the centre and radius
    are within a few tenths of a pixel.

    **Raises:**

    `DetectionError` when the image is too small or uniform, when no round outline
    stands out from the background, when too little of it is visible to tell, or when
    the sphere is not wholly inside the image.
    """
    image = check_image(linear)
    height, width = image.shape[:2]
    s = silhouette(image, coverage)
    points = s.points
    circle = ransac_circle(points, max(width, height))
    if circle is None:
        raise DetectionError("no round outline found in the image")
    for _ in range(3):
        inliers = near_circle(points, circle, INLIER_PX)
        circle = geometric_fit(points[inliers], circle)
    if arc_degrees(points[inliers], circle) < MIN_ARC_DEGREES:
        raise DetectionError(
            "cannot tell the sphere's outline from the background (too little of "
            "it is visible); give --sphere CX,CY,R"
        )
    for _ in range(2):
        edges, weights, growth = edge_points(
            s.difference, s.sigma, s.threshold, *circle_outline(circle)
        )
        # Inside a silhouette the level rises slowly (at most like sqrt(depth));
        # the fading edge of a highlight on a black sphere rises steeply, and has
        # no sharp edge to find.
        if growth > MAX_GROWTH or len(edges) < 6:
            raise DetectionError(
                "cannot tell the sphere's outline from the background (only a "
                "highlight stands out); give --sphere CX,CY,R"
            )
        circle = robust_fit(edges, circle, weights)
    _check_circle(circle, s.mask, width, height)
    cx, cy, r = circle
    return float(cx), float(cy), float(r)


class Silhouette(NamedTuple):
    """What both detectors read off the image before fitting an outline."""

    difference: np.ndarray  # (H, W, C) signal minus the background's level
    sigma: float  # the background's noise
    threshold: float  # the contrast that counts as the sphere
    mask: np.ndarray  # (H, W) the largest connected region above it
    points: np.ndarray  # (N, 2) its boundary pixels' centres


def silhouette(image, coverage) -> Silhouette:
    """The largest region that stands out from the background, and its boundary.

    **Raises:**

    `DetectionError` when nothing stands out or the region is only a few pixels.
    """
    signal, background, sigma = _signal(image, coverage)
    contrast = np.sqrt(np.sum((signal - background) ** 2, axis=-1))
    # |noise| of 3 channels has a median of about 1.54 sigma; 6 sigma is never noise.
    threshold = max(6 * sigma, 1e-3 * float(contrast.max()), 1e-7)
    if not np.any(contrast > threshold):
        raise DetectionError("no sphere found (nothing stands out from the background)")
    mask = _largest_component(contrast > threshold)
    points = _boundary_points(mask)
    if len(points) < 8:
        raise DetectionError("no sphere found (the object is only a few pixels)")
    return Silhouette(signal - background, sigma, threshold, mask, points)


# ------------------------------------------------------------------------ helpers


def _signal(image, coverage):
    """`(signal, background, sigma)`: what separates sphere from background.

    The colours, with the background's colour and noise read off the image's border;
    or the alpha channel when it shows a silhouette.
    """
    if coverage is not None:
        alpha = np.clip(np.asarray(coverage, dtype=np.float64), 0, 1)
        # An opaque alpha channel says nothing about the silhouette.
        if alpha.shape == image.shape[:2] and np.any(alpha < 0.5):
            return alpha[..., None], np.zeros(1), 0.0
    frame = np.concatenate(
        [image[:2].reshape(-1, 3), image[-2:].reshape(-1, 3),
         image[:, :2].reshape(-1, 3), image[:, -2:].reshape(-1, 3)]
    )
    background = np.median(frame, axis=0)
    border = np.sqrt(np.sum((frame - background) ** 2, axis=-1))
    return image, background, float(np.median(border)) / 1.54


def _largest_component(mask) -> np.ndarray:
    """The largest 4-connected region of `mask`, by union-find over row runs."""
    runs = []  # (row, start, stop)
    by_row: list[list[int]] = []
    for i, row in enumerate(mask):
        padded = np.concatenate([[False], row, [False]])
        changes = np.flatnonzero(padded[1:] != padded[:-1])
        by_row.append(list(range(len(runs), len(runs) + len(changes) // 2)))
        runs.extend((i, a, b) for a, b in zip(changes[::2], changes[1::2]))
    parent = list(range(len(runs)))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for i in range(1, len(by_row)):
        # Both rows' runs are sorted: walk them together, joining overlaps.
        above, here = by_row[i - 1], by_row[i]
        p = q = 0
        while p < len(above) and q < len(here):
            _, pa, pb = runs[above[p]]
            _, a, b = runs[here[q]]
            if pa < b and a < pb:
                parent[root(here[q])] = root(above[p])
            if pb < b:
                p += 1
            else:
                q += 1
    sizes: dict[int, int] = {}
    for k, (_, a, b) in enumerate(runs):
        top = root(k)
        sizes[top] = sizes.get(top, 0) + b - a
    best = max(sizes, key=sizes.get)
    out = np.zeros_like(mask)
    for k, (i, a, b) in enumerate(runs):
        if root(k) == best:
            out[i, a:b] = True
    return out


def _boundary_points(mask) -> np.ndarray:
    """Centres `(x, y)` of mask pixels next to a non-mask pixel inside the image."""
    outside = ~mask
    edge = np.zeros_like(mask)
    edge[1:] |= outside[:-1]
    edge[:-1] |= outside[1:]
    edge[:, 1:] |= outside[:, :-1]
    edge[:, :-1] |= outside[:, 1:]
    rows, cols = np.nonzero(mask & edge)
    return np.stack([cols + 0.5, rows + 0.5], axis=-1)


def _check_circle(circle, mask, width, height):
    cx, cy, r = circle
    if not np.all(np.isfinite(circle)) or r < MIN_RADIUS:
        raise DetectionError("no sphere found (no round outline of 4 px or more)")
    tol = _EDGE_TOLERANCE
    if cx - r < -tol or cy - r < -tol or cx + r > width + tol or cy + r > height + tol:
        raise DetectionError(
            f"the sphere (centre {cx:.1f},{cy:.1f}, radius {r:.1f}) is not wholly "
            f"inside the {width}x{height} image"
        )
    rows, cols = np.nonzero(mask)
    outside = np.hypot(cols + 0.5 - cx, rows + 0.5 - cy) > r + 2
    if np.count_nonzero(outside) > 0.02 * np.pi * r * r:
        raise DetectionError(
            "no sphere found (the object is not round: much of it lies outside "
            "the best circle)"
        )

