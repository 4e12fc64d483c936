"""Finding a sphere's eye-space centre in a pinhole camera's image, for
`--sphere auto` with `--fov`.

NumPy only. The sphere's mask comes from the background as in `find_sphere`. Under
a pinhole camera the rays through the outline graze the sphere: they all make the
same angle `β` with the sphere's direction `a`, so `d·w = 1` with `w = a / cos β`
for every unit outline ray `d`, a linear equation in `w`. RANSAC over triples of
the mask's boundary rays finds the outline among them (the unlit side of a sphere
may be as dark as the background), sub-pixel edge points read across the outline
refine it by robustly weighted linear least squares, and then `a = w/|w|`,
`distance = 1/sin β`. As for the circle, only the outline that stands out from
the background and lies inside the image enters: the frame may cut the sphere.
"""

import numpy as np

from . import _cone
from ._circle_fit import INLIER_PX, RNG_SEED
from ._edges import MAX_GROWTH, edge_points
from ._input import DetectionError, check_image
from .sphere import (
    FIRST_ARC_DEGREES,
    MIN_ARC_DEGREES,
    REFINEMENTS,
    check_arc,
    first_found,
    framed_degrees,
    silhouettes,
)

_RANSAC_DRAWS = 400
_MIN_RADIUS_PX = 4.0


def find_sphere_centre(linear, fov, *, coverage=None) -> tuple[float, float, float]:
    """The eye-space centre `(x, y, z)` of the unit sphere a pinhole camera saw.

    **Arguments:**

    - `linear`: `(H, W, 3)` linear image of one sphere on a uniform background.
    - `fov`: the camera's horizontal field of view in degrees, in (0, 180); the
      principal point is the image's centre and pixels are square.
    - `coverage`: optional `(H, W)` alpha in [0, 1]; when it shows a silhouette it
      is used instead of the colours.

    **Returns:**

    `(x, y, z)` in sphere radii, camera at the origin looking along −z (so
    `z < −1`). The direction is found far better than the distance, which hangs on
    the outline's angular size.

    **Raises:**

    `DetectionError` when no sphere's outline stands out from the background, or
    too little of it is visible (or lies inside the image).
    """
    image = check_image(linear)
    height, width = image.shape[:2]
    f = _cone.focal_length(width, _cone.check_fov(fov))
    return first_found(lambda s: _centre(s, height, width, f),
                       silhouettes(image, coverage))


def _centre(s, height, width, f):
    boundary = _cone.rays(s.points[:, 0], s.points[:, 1], width, height, f)
    w = _ransac_cone(boundary, f)
    if w is None:
        raise DetectionError("no round outline found in the image")
    for _ in range(3):
        inliers = _pixel_residual(boundary, w, f) < INLIER_PX
        w = _linear_fit(boundary[inliers])
    flag = "--sphere-centre X,Y,Z"
    check_arc(_arc_degrees(boundary[inliers], w), FIRST_ARC_DEGREES,
              _framed(w, width, height, f), flag)
    for _ in range(REFINEMENTS):
        edges = edge_points(s.difference, s.sigma, s.threshold,
                            *_cone.outline(w, width, height, f))
        if edges.growth > MAX_GROWTH or len(edges.points) < 6:
            raise DetectionError(
                "cannot tell the sphere's outline from the background (only a "
                f"highlight stands out); give {flag}"
            )
        w = _robust_fit(_cone.rays(edges.points[:, 0], edges.points[:, 1], width,
                                   height, f), edges.weights, f)
    check_arc(edges.arc, MIN_ARC_DEGREES, _framed(w, width, height, f), flag)
    _check_outline(w, width, height, f)
    return tuple(float(c) for c in _cone.centre_of(w))


# ------------------------------------------------------------------------ helpers


def _plausible(w):
    """Cones in front of the camera (axis along −z) narrower than a half-space."""
    norm = np.linalg.norm(w, axis=-1)
    return (norm > 1 + 1e-9) & (w[..., 2] < 0)


def _pixel_residual(d, w, f):
    """About how far (px) unit rays `d` lie from the outline of cone `w`: the angle
    off the cone, at about `f` pixels per radian."""
    norm = np.linalg.norm(w)
    cos_gamma = np.clip(d @ w / norm, -1, 1)
    return f * np.abs(np.arccos(cos_gamma) - np.arccos(1 / norm))


def _ransac_cone(d, f):
    """The cone `w` through the most rays, from exact solves on random triples."""
    rng = np.random.default_rng(RNG_SEED)
    best, best_count = None, 0
    for _ in range(4):  # in blocks, so that memory stays small
        picks = rng.integers(0, len(d), size=(_RANSAC_DRAWS // 4, 3))
        systems = d[picks]  # (draws, 3, 3): three rays each
        solvable = np.abs(np.linalg.det(systems)) > 1e-12
        w = np.full((len(picks), 3), np.nan)
        ones = np.ones((np.count_nonzero(solvable), 3, 1))
        w[solvable] = np.linalg.solve(systems[solvable], ones)[..., 0]
        for k in np.flatnonzero(solvable & _plausible(w)):
            count = np.count_nonzero(_pixel_residual(d, w[k], f) < INLIER_PX)
            if count > best_count:
                best, best_count = w[k], count
    return None if best_count < 8 else best


def _linear_fit(d, weights=None):
    """Least-squares `w` of `d·w = 1`; each residual is `tan β` times the ray's
    angle off the cone, so all rays count alike."""
    weights = np.ones(len(d)) if weights is None else weights
    return np.linalg.lstsq(d * weights[:, None], weights, rcond=None)[0]


def _robust_fit(d, weights, f):
    """`_linear_fit` that drops rays far from the consensus (3 MAD, ≥ 0.1 px)."""
    keep = np.ones(len(d), bool)
    for _ in range(3):
        w = _linear_fit(d[keep], weights[keep])
        residual = _pixel_residual(d, w, f)
        spread = 1.4826 * np.median(residual[keep])
        keep = residual < max(3 * spread, 0.1)
        if np.count_nonzero(keep) < 8:
            break
    return w


def _arc_degrees(d, w) -> float:
    """How much of the cone's circle of rays (degrees, in 10° bins) `d` cover."""
    axis = w / np.linalg.norm(w)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array(
        [0.0, 1.0, 0.0])
    across = np.cross(axis, helper)
    other = np.cross(axis, across)
    angles = np.degrees(np.arctan2(d @ other, d @ across)) % 360
    counts = np.bincount((angles // 10).astype(int), minlength=36)
    expected = len(d) / 36
    return 10.0 * np.count_nonzero(counts >= max(2, 0.2 * expected))


def _framed(w, width, height, f) -> float:
    """Degrees of the outline of cone `w` inside the image (none for a cone that
    is not in front of the camera)."""
    if not (np.all(np.isfinite(w)) and _plausible(w)):
        return 0.0
    return framed_degrees(_cone.outline(w, width, height, f)[0], width, height)


def _check_outline(w, width, height, f):
    if not (np.all(np.isfinite(w)) and _plausible(w)):
        raise DetectionError("no sphere found (no round outline in front of the "
                             "camera)")
    _, length = _cone.outline(w, width, height, f)
    if length < 2 * np.pi * _MIN_RADIUS_PX:
        raise DetectionError("no sphere found (no round outline of 4 px or more)")
