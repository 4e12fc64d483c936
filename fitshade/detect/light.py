"""The light's direction from the highlight or, without one, from the diffuse shading.

NumPy only. The estimate is a start: `fit(..., free=Free(light=True))` refines it.
"""

import numpy as np

from ..disc import disc_coordinates
from . import _cone
from ._input import DetectionError, check_image


def estimate_light(linear, sphere, *, clipped=None, fov=None
                   ) -> tuple[float, float, float]:
    """A unit light direction `(x, y, z)` (eye space: +y up, +z to the viewer).

    From the highlight when there is a compact one: its normal `N_h` is the halfway
    vector of light and view for both Phong and Blinn, so `L = 2(N_h·V)N_h − V`
    (`V = (0, 0, 1)` for the orthographic camera, the direction back to the
    pinhole at the highlight otherwise). Otherwise from the diffuse shading, a
    least-squares fit of `a + b N·L` over the lit pixels. Either way the light is
    taken to be directional; the estimate is a start for the fit to refine.

    **Arguments:**

    - `linear`: `(H, W, 3)` linear image.
    - `sphere`: `(cx, cy, r)` in pixels; with `fov`, the sphere's eye-space centre
      `(x, y, z)` in sphere radii (as `find_sphere_centre` gives it).
    - `clipped`: optional `(H, W)` bool mask of saturated pixels: left out of the
      shading fit, and counted as the brightest part of the highlight.
    - `fov`: the pinhole camera's horizontal field of view in degrees; None for the
      orthographic camera.

    **Raises:**

    `DetectionError` when the sphere shows neither shading nor a highlight.
    """
    image = check_image(linear)
    if fov is None:
        inside, normal, view = _orthographic_surface(image.shape[:2], sphere)
    else:
        inside, normal, view = _pinhole_surface(image.shape[:2], _cone.check_fov(fov),
                                                _cone.check_centre(sphere))
    if np.count_nonzero(inside) < 16:
        raise DetectionError("the sphere is too small to estimate the light from")
    level = image.mean(axis=-1)
    saturated = inside & (False if clipped is None else np.asarray(clipped, bool))
    usable = inside & ~saturated
    highlight = _highlight_light(level, normal, view, inside, usable, saturated)
    if highlight is not None:
        return highlight
    diffuse = _diffuse_light(level[usable], normal[usable])
    if diffuse is None:
        raise DetectionError(
            "cannot estimate the light direction (no highlight or shading on the "
            "sphere); give --light X,Y,Z"
        )
    return diffuse


# ------------------------------------------------------------------------ helpers


_RIM_MARGIN = 1.5  # px inside the outline left out: edge pixels mix in background


def _orthographic_surface(shape, sphere):
    """`(inside, normal, view)` per pixel; `view` one vector for every pixel."""
    r = float(sphere[2])
    u, v = disc_coordinates(*shape, sphere)
    inside = u * u + v * v < (1 - _RIM_MARGIN / r) ** 2
    normal = np.stack([u, v, np.sqrt(np.maximum(1 - u * u - v * v, 0))], axis=-1)
    return inside, normal, np.array([0.0, 0.0, 1.0])


def _pinhole_surface(shape, fov, centre):
    """`(inside, normal, view)` per pixel, from each pixel's ray to the sphere."""
    height, width = shape
    f = _cone.focal_length(width, fov)
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    ray = _cone.rays(x, y, width, height, f)
    inside = _cone.depth(x, y, width, height, f, _cone.cone_of(centre)) > _RIM_MARGIN
    # The nearer root of |t·ray − c|² = 1.
    along = ray @ centre
    t = along - np.sqrt(np.maximum(along**2 - centre @ centre + 1, 0))
    normal = t[..., None] * ray - centre
    return inside, normal, -ray


def _highlight_light(level, normal, view, inside, usable, clipped):
    """The light from a compact highlight, or None when there is none."""
    diffuse = _diffuse_fit(level[usable], normal[usable])
    excess = np.where(inside, level, 0.0)
    if diffuse is not None:
        a, g = diffuse
        excess = np.where(inside, level - a - np.maximum(normal @ g, 0), 0.0)
    excess = np.where(clipped, max(float(excess.max()), 0.0), excess)
    peak = float(excess.max())
    centre = np.median(excess[inside])
    spread = 1.4826 * float(np.median(np.abs(excess[inside] - centre)))
    lift = peak - centre  # a highlight stands out from the sphere's typical level
    if lift <= 0 or lift < 10 * spread or lift < 0.02 * float(level[inside].max()):
        return None
    weight = np.where(inside, np.maximum(excess - centre - 0.5 * lift, 0), 0)
    n = np.tensordot(weight, normal, axes=([0, 1], [0, 1]))
    n = n / np.linalg.norm(n)
    # A half-maximum blob wider than about 30 degrees is no sharp highlight: the
    # lit-side truncation would bias its centroid.
    cos_spread = np.sum(weight * (normal @ n)) / np.sum(weight)
    if cos_spread < np.cos(np.radians(30)) and diffuse is not None:
        return None
    v = view if view.ndim == 1 else np.tensordot(weight, view, axes=([0, 1], [0, 1]))
    v = v / np.linalg.norm(v)
    light = 2 * (n @ v) * n - v
    return tuple(float(c) for c in light / np.linalg.norm(light))


def _diffuse_fit(level, normal):
    """`(a, g)` with `level ≈ a + max(N·g, 0)` over the lit pixels, or None.

    Iterated: the lit pixels are those with `N·g` clearly positive, and pixels far
    above the fit (a highlight) are dropped.
    """
    if level.size < 16:
        return None
    keep = level > np.percentile(level, 10)
    g = None
    for _ in range(6):
        if np.count_nonzero(keep) < 16:
            return None
        basis = np.concatenate([np.ones((np.count_nonzero(keep), 1)), normal[keep]],
                               axis=1)
        coef = np.linalg.lstsq(basis, level[keep], rcond=None)[0]
        a, g = coef[0], coef[1:]
        strength = np.linalg.norm(g)
        if not strength > 0:
            return None
        cos = normal @ (g / strength)
        residual = level - a - normal @ g
        spread = 1.4826 * np.median(np.abs(residual[keep]))
        keep = (cos > 0.1) & (residual < 3 * spread + 1e-9)
    return a, g


def _diffuse_light(level, normal):
    fit = _diffuse_fit(level, normal)
    if fit is None:
        return None
    a, g = fit
    strength = float(np.linalg.norm(g))
    # Shading must stand out from the level's spread for the direction to mean much.
    if strength < 1e-6 or strength < 0.02 * max(float(np.max(np.abs(level))), 1e-12):
        return None
    return tuple(float(c) for c in g / strength)

