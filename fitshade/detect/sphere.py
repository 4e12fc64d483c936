"""Finding the sphere's silhouette in an image, for `--sphere auto`.

NumPy only (the CLI runs this before JAX is imported). The background level is read
off the image's border, the pixels that differ from it form the sphere's mask, a
robust circle fit (RANSAC, then least squares) finds the outline among the mask's
boundary points, and sub-pixel edge points along rays from the centre refine it. Only
the part of the outline that stands out from the background and lies inside the
image enters the fit: a sphere whose unlit side is as dark as the background is
found from its lit arc, and one that the frame cuts from its arc inside the image;
when too little of the outline is visible the answer is an error, not a guess.
"""

from typing import NamedTuple

import numpy as np

from ._circle_fit import (
    INLIER_PX,
    MIN_RADIUS,
    arc_degrees,
    circle_covariance,
    consensus,
    geometric_fit,
    near_circle,
    ransac_circle,
    robust_fit,
)
from ._edges import MAX_GROWTH, circle_outline, edge_points
from ._input import DetectionError, check_image

MIN_ARC_DEGREES = 120  # less visible outline than this is too little to trust
# The boundary of the thresholded mask shows less of a faint outline than the
# sub-pixel edges read along it do: before refining, half of the arc suffices.
FIRST_ARC_DEGREES = MIN_ARC_DEGREES / 2
REFINEMENTS = 3
# The part of a found circle's error (px, in each of cx, cy, r) that its edge
# points' residuals do not show: an edge offset that the circle absorbs (the same
# all round moves r; one that differs between the lit and the dark side moves
# the centre). On data_synth's 8-bit renders (128 and 256 px, noiseless and
# σ = 0.01) the found circles are 0.005-0.09 px off, the residuals' standard
# errors 0.006-0.026 px.
EDGE_BIAS_PX = 0.05


def find_sphere(linear, *, coverage=None, with_stderr=False):
    """The sphere's silhouette `(cx, cy, r)` in pixels (pixel centres at `j + 0.5`).

    **Arguments:**

    - `linear`: `(H, W, 3)` linear image of one sphere on a uniform background (any
      colour; it is estimated from the image's border). The frame may cut the
      sphere: only the outline inside the image is used.
    - `coverage`: optional `(H, W)` alpha in [0, 1] (an RGBA file's alpha, or a
      coverage mask); when it shows a silhouette it is used instead of the colours.
    - `with_stderr`: also return the circle's standard errors.

    **Returns:**

    `(cx, cy, r)` as floats. On noiseless anti-aliased images the centre and radius
    are within a few tenths of a pixel. The circle may reach outside the image.
    With `with_stderr`, `((cx, cy, r), (σcx, σcy, σr))`: each the circle fit's
    standard error from its edge points' residuals and `EDGE_BIAS_PX` together
    (in quadrature), the uncertainty `fit(..., sphere_uncertainty=)` takes.

    **Raises:**

    `DetectionError` when the image is too small or uniform, when no round outline
    stands out from the background, or when too little of it is visible (or lies
    inside the image) to tell.
    """
    image = check_image(linear)
    circle, stderr = first_found(lambda s: _circle(s, *image.shape[:2]),
                                 silhouettes(image, coverage))
    return (circle, stderr) if with_stderr else circle


def first_found(find, attempts):
    """`find` of the first of `attempts` where it raises no `DetectionError`; the
    last one's error where it does for all."""
    for attempt in attempts:
        try:
            return find(attempt)
        except DetectionError as exc:
            error = exc
    raise error


def _circle(s, height, width):
    points = s.points
    circle = ransac_circle(points, max(width, height))
    if circle is None:
        raise DetectionError("no round outline found in the image")
    for _ in range(3):
        inliers = near_circle(points, circle, INLIER_PX)
        circle = geometric_fit(points[inliers], circle)
    check_arc(arc_degrees(points[inliers], circle), FIRST_ARC_DEGREES,
              framed_degrees(circle_outline(circle)[0], width, height),
              "--sphere CX,CY,R")
    for _ in range(REFINEMENTS):
        edges = edge_points(s.difference, s.sigma, s.threshold,
                            *circle_outline(circle))
        # Inside a silhouette the level rises slowly (at most like sqrt(depth));
        # the fading edge of a highlight on a black sphere rises steeply, and has
        # no sharp edge to find.
        if edges.growth > MAX_GROWTH or len(edges.points) < 6:
            raise DetectionError(
                "cannot tell the sphere's outline from the background (only a "
                "highlight stands out); give --sphere CX,CY,R"
            )
        circle = robust_fit(edges.points, circle, edges.weights)
    check_arc(edges.arc, MIN_ARC_DEGREES,
              framed_degrees(circle_outline(circle)[0], width, height),
              "--sphere CX,CY,R")
    _check_circle(circle, s.mask, s.fringe)
    kept = consensus(edges.points, circle)
    covariance = circle_covariance(edges.points[kept], circle, edges.weights[kept])
    stderr = np.hypot(np.sqrt(np.maximum(np.diag(covariance), 0)), EDGE_BIAS_PX)
    cx, cy, r = circle
    return (float(cx), float(cy), float(r)), tuple(float(x) for x in stderr)


class Silhouette(NamedTuple):
    """What both detectors read off the image before fitting an outline."""

    difference: np.ndarray  # (H, W, C) signal minus the background's level
    sigma: float  # the background's noise
    threshold: float  # the contrast that counts as the sphere
    mask: np.ndarray  # (H, W) the largest connected region above it
    points: np.ndarray  # (N, 2) its boundary pixels' centres
    # How far (px) beyond the outline the region may reach: a JPEG's ringing
    # joins it up to a block away.
    fringe: float = 2.0


def silhouette(image, coverage, smoothed=False) -> Silhouette:
    """The largest region that stands out from the background, and its boundary;
    with `smoothed`, the region is found on 3x3 means, a third as noisy (for a
    noisy image, so that the sphere's faint parts join it).

    Where the border is flat in 8-bit (or coarser) codes the noise is also read
    just outside that region, where a JPEG's ringing lies (the border, far from
    the sphere, shows none), and the region is found again above that noise.

    **Raises:**

    `DetectionError` when nothing stands out or the region is only a few pixels.
    """
    signal, background, sigma, flat = _signal(image, coverage)
    contrast = np.sqrt(np.sum((signal - background) ** 2, axis=-1))
    mask, threshold = _region(contrast, sigma)
    fringe = 2.0
    if smoothed:
        mean = np.sqrt(np.sum(_box_mean(signal - background) ** 2, axis=-1))
        mask, _ = _region(mean, sigma / 3)
    if flat:
        around = _dilated(mask, _RING_PX) & ~_dilated(mask, 1)
        if np.any(around):
            ringing = float(np.median(contrast[around])) / 1.54
            if ringing > sigma:
                sigma, fringe = ringing, float(_RING_PX)
                mask, threshold = _region(contrast, sigma)
    points = _boundary_points(mask)
    if len(points) < 8:
        raise DetectionError("no sphere found (the object is only a few pixels)")
    return Silhouette(signal - background, sigma, threshold, mask, points, fringe)


def silhouettes(image, coverage):
    """The silhouettes to try an outline on, in turn: `silhouette`'s, and for an
    image with noise (a faint outline's boundary is ragged in it) the one found
    on 3x3 means."""
    first = silhouette(image, coverage)
    yield first
    if first.sigma > 0 and first.difference.shape[-1] == 3:
        yield silhouette(image, coverage, smoothed=True)


_RING_PX = 8  # a JPEG block: how far its ringing reaches beyond an edge


def _region(contrast, sigma):
    """`(mask, threshold)`: the largest region of `contrast` above the threshold."""
    # |noise| of 3 channels has a median of about 1.54 sigma; 6 sigma is never noise.
    threshold = max(6 * sigma, 1e-3 * float(contrast.max()), 1e-7)
    if not np.any(contrast > threshold):
        raise DetectionError("no sphere found (nothing stands out from the background)")
    return _largest_component(contrast > threshold), threshold


def _box_mean(values):
    """The mean of each pixel's 3x3 neighbourhood (the edge pixels' own values
    repeated beyond the image)."""
    padded = np.pad(values, [(1, 1), (1, 1)] + [(0, 0)] * (values.ndim - 2),
                    mode="edge")
    height, width = values.shape[:2]
    total = sum(padded[i:i + height, j:j + width] for i in range(3) for j in range(3))
    return total / 9


def _dilated(mask, steps):
    """`mask` grown by `steps` pixels (4-neighbour steps)."""
    grown = mask.copy()
    for _ in range(steps):
        step = grown.copy()
        step[1:] |= grown[:-1]
        step[:-1] |= grown[1:]
        step[:, 1:] |= grown[:, :-1]
        step[:, :-1] |= grown[:, 1:]
        grown = step
    return grown


# ------------------------------------------------------------------------ helpers


def _signal(image, coverage):
    """`(signal, background, sigma, flat)`: what separates sphere from background,
    and whether the background is flat in 8-bit (or coarser) codes, its noise no
    more than their step.

    The colours, with the background's colour and noise read off the image's border;
    or the alpha channel when it shows a silhouette.
    """
    if coverage is not None:
        alpha = np.clip(np.asarray(coverage, dtype=np.float64), 0, 1)
        # An opaque alpha channel says nothing about the silhouette.
        if alpha.shape == image.shape[:2] and np.any(alpha < 0.5):
            return alpha[..., None], np.zeros(1), 0.0, False
    background, noise = _border(image)
    step = quantisation_step(image, background)
    return image, background, max(noise, step), 0 < step and noise <= step


def background_level(image) -> tuple[np.ndarray, float]:
    """`(colour (3,), sigma)`: the background's colour and noise, read off the
    image's border (two pixels deep).

    Medians, so that a sphere which the frame cuts (less than half the border)
    does not count. The noise is at least the quantisation step of the image's
    values near the background's level: a flat background in an 8-bit file (a
    JPEG's, whose ringing spreads around the sphere) has no measurable noise, yet
    its codes are a step apart.
    """
    image = np.asarray(image, dtype=np.float64)
    background, noise = _border(image)
    return background, max(noise, quantisation_step(image, background))


def _border(image):
    """The median colour of the image's border and its noise (the median
    distance from it over 1.54: |noise| of 3 channels has that median)."""
    frame = np.concatenate(
        [image[:2].reshape(-1, 3), image[-2:].reshape(-1, 3),
         image[:, :2].reshape(-1, 3), image[:, -2:].reshape(-1, 3)]
    )
    background = np.median(frame, axis=0)
    border = np.sqrt(np.sum((frame - background) ** 2, axis=-1))
    return background, float(np.median(border)) / 1.54


# A channel of at most this many distinct values holds 8-bit codes (or fewer
# bits); finer quantisation is below any noise that matters here, and a
# continuous image's values near the background (an anti-aliased edge's partial
# coverage) are not a quantisation.
_MOST_CODES = 256
# The step is measured on this many distinct values either side of the
# background's; the median of their gaps ignores codes that no pixel holds.
_STEP_NEIGHBOURS = 4
# A step at most this share of the image's contrast: an image of a few levels
# (a drawing) has wide gaps that are not its quantisation.
_MOST_STEP_SHARE = 0.02


def quantisation_step(image, level) -> float:
    """The code step of an 8-bit (or coarser) image `(H, W, 3)` near `level`
    `(3,)`, in its own (linear) units, the largest over the channels; 0 for an
    image of finer or continuous values."""
    steps = [0.0]
    for channel in range(image.shape[-1]):
        values = np.unique(image[..., channel])
        if values.size > _MOST_CODES:
            continue
        at = int(np.searchsorted(values, level[channel]))
        near = values[max(0, at - _STEP_NEIGHBOURS): at + _STEP_NEIGHBOURS + 1]
        if near.size >= 3:
            steps.append(float(np.median(np.diff(near))))
    span = float(np.max(image) - np.min(image))
    return min(max(steps), _MOST_STEP_SHARE * span)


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


def framed_degrees(outline, width, height) -> float:
    """How much of an outline (degrees, by its parameter) lies inside the image."""
    ring, _ = outline((np.arange(360) + 0.5) / 360)
    inside = ((ring[:, 0] > 0) & (ring[:, 0] < width)
              & (ring[:, 1] > 0) & (ring[:, 1] < height))
    return float(np.count_nonzero(inside))


def check_arc(visible, least, framed, flag):
    """A `DetectionError` unless `visible` degrees of the outline (of `framed`
    inside the image) reach `least`, and `framed` reaches `MIN_ARC_DEGREES`; it
    says which is short."""
    if framed < MIN_ARC_DEGREES:
        raise DetectionError(
            f"too little of the sphere lies inside the image ({framed:.0f} "
            f"degrees of its outline, at least {MIN_ARC_DEGREES} needed); "
            f"give {flag}"
        )
    if visible >= least:
        return
    raise DetectionError(
        "cannot tell the sphere's outline from the background (too little of "
        f"it is visible); give {flag}"
    )


def _check_circle(circle, mask, fringe):
    cx, cy, r = circle
    if not np.all(np.isfinite(circle)) or r < MIN_RADIUS:
        raise DetectionError("no sphere found (no round outline of 4 px or more)")
    rows, cols = np.nonzero(mask)
    outside = np.hypot(cols + 0.5 - cx, rows + 0.5 - cy) > r + fringe
    if np.count_nonzero(outside) > 0.02 * np.pi * r * r:
        raise DetectionError(
            "no sphere found (the object is not round: much of it lies outside "
            "the best circle)"
        )
