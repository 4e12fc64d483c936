"""How an image's pixels were sampled, read off the sphere's silhouette.

A point-sampled renderer (one sample at each pixel centre) leaves a hard outline:
each pixel is wholly sphere or wholly background. An anti-aliased one leaves the
pixels that the outline crosses partly covered, in steps of `1/K²` for `K×K`
samples, continuously for a box filter. The pixels along the outline are compared
with what each `K` predicts there, given the background, the sphere's shading just
inside the outline and the exact sample positions.
"""

from typing import NamedTuple

import numpy as np

from . import _cone, _edge_spread, _outline
from ._input import DetectionError, check_image

_CANDIDATES = (1, 2, 3, 4)  # what a fit may use; a box filter fits as the last
_BOX_PER_SIDE = 4  # the box filter's model: this many soft samples per side
_DEFAULT = 2  # the sampling to fit with when the outline does not tell
_SECTOR_PX = 6.0  # arc length of one sector of the shading model
_INNER = (1.0, 5.0)  # depths (px) inside the outline the shading model is fitted on
_OUTER = (-4.0, -1.0)  # depths of the background ring (negative: outside)
_EDGE = np.sqrt(0.5) + 0.05  # pixels whose square the outline may cross
_SEARCH = 0.3  # how far (px) the given outline may be off
# (error px, Gauss-Newton steps) per refit of the shading model
_PLACING = ((0.3, 2), (0.1, 1))
_MAX_EDGE = 600  # edge pixels read at most: enough to place and to decide
_MIN_CONTRAST = 8.0  # an edge pixel informs when its contrast is this many sigma
_MIN_RADIUS = 8.0  # smaller outlines cross too few pixels to tell the samplings apart
_MIN_BACKGROUND = 16  # fewer background pixels than this: the image is all sphere
_MIN_INFORMATIVE = 24  # fewer informative edge pixels than this decide nothing
_MIN_MARGIN = 9.0  # the winner's lead (in chi²) for the evidence to decide
_CLIPPED_SHARE = 0.2  # this share of zeros outside: the noise was clipped at black
_CLIP = 16.0  # squared-residual cap: one odd pixel cannot outvote the outline


def estimate_supersample(linear, sphere, *, coverage=None, fov=None
                         ) -> tuple[int, bool]:
    """The `K×K` pixel sampling to fit an image with, from its silhouette's edge.

    Along the outline each pixel's value is compared with what `K×K` point samples
    of the pixel would give (`K = 1`: its centre only), for `K = 1 … 4` and for a
    box filter (the mean over the pixel's area). The prediction mixes the
    background (the median of a ring just outside) with the sphere's shading, as
    fitted just inside the outline, over the part of each sample grid that falls
    inside. The shading model is exact for Lambert plus ambient light near the
    rim: along a radius at depth `t` px, `N·L = a + b·t + c·√(t(2 − t/r))`, fitted
    per short arc to the pixels one to five pixels inside, each sampling allowing
    for how much its own pixels average that curve. Noise that a file clipped at
    black is modelled as such. The given outline is first refined by fitting the
    box model (to a few hundredths of a pixel where the outline stands out all
    round). Only a band about ten pixels wide along the outline is read.

    **Arguments:**

    - `linear`: `(H, W, 3)` linear image (or `(H, W)` grey).
    - `sphere`: `(cx, cy, r)` in pixels, as `find_sphere` gives it (a few tenths
      of a pixel off is fine); with `fov`, the sphere's eye-space centre
      `(x, y, z)` in sphere radii, as `find_sphere_centre` gives it.
    - `coverage`: optional `(H, W)` alpha in [0, 1]; when it shows a silhouette it
      is used instead of the colours.
    - `fov`: the pinhole camera's horizontal field of view in degrees; None for
      the orthographic camera. The pinhole camera's elliptical outline is read
      the same way, its depths measured across the ellipse.

    **Returns:**

    `(K, known)`: `K` in 1…4, where a box filter and any `K ≥ 4` give 4. `known`
    is False when the outline does not stand out from the background enough to
    tell (a dark limb on a dark background, a sphere that fills the image, a
    radius under 8 px), and then `K` is 2; it is also False when the best
    sampling explains the outline only a little better than another (then `K` is
    still the best one's).

    **Raises:**

    `DetectionError` for an image that cannot hold a sphere, or a bad `sphere`.
    """
    image = check_image(linear)
    reading = _read_sampling(_signal(image, coverage), _outline_of(image, sphere, fov))
    return reading.supersample, reading.decided


class _Reading(NamedTuple):
    """What the unblurred samplings make of the outline: the `K` to fit with,
    whether the evidence decides it, which of `_SAMPLINGS` scored best, and the
    refined outline (None where the outline cannot be read)."""

    supersample: int
    decided: bool
    best: int
    outline: object


_UNREAD = _Reading(_DEFAULT, False, _CANDIDATES.index(_DEFAULT), None)


def _outline_of(image, sphere, fov):
    if fov is None:
        return _outline.circle(_check_sphere(sphere))
    return _outline.pinhole(*image.shape[1::-1], _cone.check_fov(fov),
                            _cone.check_centre(sphere))


def _read_sampling(signal, outline) -> _Reading:
    band = None if outline.radius < _MIN_RADIUS else _gather(signal, outline)
    if band is not None:
        band = _whole_arcs(band, outline)
    if band is None:
        return _UNREAD
    # The shading model is refitted each time the outline moves: depths read off a
    # an outline 0.2 px off skew it, and it would hold the outline there. On a
    # part of the outline (a frame cuts the sphere) the centre and the radius
    # trade off, and the outline is read where it is given.
    sigma = None
    placing = _PLACING if (np.unique(band.sector).size
                           >= _PLACED_SHARE * band.sectors) else ()
    for error, steps in placing:
        edge = _fit_edge(band, outline, _EDGE + error, _PLACER_SPREAD, sigma)
        if edge is None:
            return _UNREAD
        sigma = edge.sigma
        outline = _refine(edge, outline, steps)
    edge = _fit_edge(band, outline, _EDGE, _SCORED_SPREADS, sigma)
    if edge is None:
        return _UNREAD
    scores, informative = _scores(edge, outline)
    if informative < _MIN_INFORMATIVE:
        return _UNREAD
    # The last score is the box filter's, which fits as the finest candidate.
    choice = np.minimum(np.arange(len(scores)), len(_CANDIDATES) - 1)
    best = int(np.argmin(scores))
    rivals = scores[choice != choice[best]]
    decided = bool(np.min(rivals) - scores[best] >= _MIN_MARGIN)
    return _Reading(_CANDIDATES[choice[best]], decided, best, outline)


def _signal(image, coverage):
    """The colours, or the alpha channel when it shows a silhouette."""
    if coverage is not None:
        alpha = np.clip(np.asarray(coverage, dtype=np.float64), 0, 1)
        if alpha.shape == image.shape[:2] and np.any(alpha < 0.5):
            return alpha[..., None]
    return image


def _check_sphere(sphere):
    try:
        circle = np.array([float(value) for value in sphere])
    except (TypeError, ValueError):
        circle = np.zeros(0)
    if circle.shape != (3,) or not np.all(np.isfinite(circle)) or circle[2] <= 0:
        raise DetectionError(
            f"sphere must be finite (cx, cy, r) with r > 0, got {sphere!r}"
        )
    return circle


def _sampling_layout(samplings):
    """All the samplings' offsets from the pixel centre side by side, `(a + 0.5)/K
    − 0.5` in x and y, with the matrix that averages each one's columns, which of
    them are soft and their `K`."""
    offsets_x, offsets_y, owners = [], [], []
    for index, (per_side, _) in enumerate(samplings):
        steps = (np.arange(per_side) + 0.5) / per_side - 0.5
        x, y = np.meshgrid(steps, steps)
        offsets_x.append(x.ravel())
        offsets_y.append(y.ravel())
        owners.append(np.full(per_side * per_side, index))
    owner = np.concatenate(owners)
    mean = (owner[:, None] == np.arange(len(samplings))).astype(float)
    mean /= mean.sum(axis=0)
    soft = np.array([samplings[k][1] for k in owner])
    per_side = np.array([samplings[k][0] for k in owner], dtype=float)
    return np.concatenate(offsets_x), np.concatenate(offsets_y), mean, soft, per_side


def _spread(samplings):
    """The variance of each sampling's sample offsets along any direction,
    `(1 − 1/K²)/12`, `1/12` for the box: how much it averages a pixel."""
    return np.array([1 / 12 if soft else (1 - 1 / k**2) / 12 for k, soft in samplings])


# The samplings scored, `(K, soft)`: K×K point samples for K = 1…4, then the box
# (soft samples: each a ramp one sample wide, so that their mean is the area's).
_SAMPLINGS = [*((k, False) for k in _CANDIDATES), (_BOX_PER_SIDE, True)]
_SCORED = _sampling_layout(_SAMPLINGS)
# A coarser soft sampling suffices to place the outline (as a box).
_PLACER = _sampling_layout([(2, True)])
_SCORED_SPREADS = _spread(_SAMPLINGS)
_PLACER_SPREAD = _spread([(2, True)])


class _Band(NamedTuple):
    """The pixels near the outline, sorted by sector, and the background."""

    x: np.ndarray  # pixel centres, in pixels
    y: np.ndarray
    values: np.ndarray  # (n, channels)
    sector: np.ndarray  # (n,) which short arc of the outline a pixel belongs to
    arc: np.ndarray  # (n,) px along the outline from its sector's middle
    sectors: int
    background: np.ndarray  # (channels,) the median of the ring outside
    spread: np.ndarray  # (channels,) the noise there, from the median deviation
    clipped: bool  # whether the background's noise was clipped at 0 (black)


class _Edge(NamedTuple):
    """The pixels the outline may cross, and the shading model there."""

    x: np.ndarray  # pixel centres
    y: np.ndarray
    values: np.ndarray  # (m, channels)
    background: np.ndarray  # (channels,)
    # (m, samplings, 3, channels): the profile's coefficients (less the background)
    # for each sampling the model was fitted for.
    shading: np.ndarray
    sigma: np.ndarray  # (channels,): the noise, or the model's own misfit
    clipped: bool  # as `_Band.clipped`


def _gather(signal, outline, depths=(_OUTER[0] - _SEARCH, _INNER[1] + _SEARCH),
            ring=_OUTER[1] - _SEARCH) -> _Band | None:
    """The pixels whose centres lie within the band of `depths` the model reads
    (by default for any outline up to `_SEARCH` px from this one), inside the
    image; the background is read where the depth is below `ring`. None when the
    background ring outside is (nearly) missing."""
    (cx, cy), r = outline.centre, outline.radius
    height, width = signal.shape[:2]
    outer = r - depths[0]
    top, bottom = max(0, int(cy - outer)), min(height, int(np.ceil(cy + outer)) + 1)
    left, right = max(0, int(cx - outer)), min(width, int(np.ceil(cx + outer)) + 1)
    if top >= bottom or left >= right:
        return None
    y = np.arange(top, bottom) + 0.5
    x = np.arange(left, right) + 0.5
    depth = outline.depth(x[None, :], y[:, None])
    rows, cols = np.nonzero((depth >= depths[0]) & (depth <= depths[1]))
    x, y = x[cols], y[rows]
    values = signal[rows + top, cols + left]
    depth = depth[rows, cols]
    outside = values[depth <= ring]
    if len(outside) < _MIN_BACKGROUND:
        return None
    background = np.median(outside, axis=0)
    spread = 1.4826 * np.median(np.abs(outside - background), axis=0)
    # A file cannot hold the negative half of the noise on a black background.
    clipped = bool(np.mean(outside <= 0.0) > _CLIPPED_SHARE)
    # Sectors and arcs are fixed by the given outline: they only group pixels.
    sectors = max(8, int(round(2 * np.pi * r / _SECTOR_PX)))
    angle = np.arctan2(y - cy, x - cx) + np.pi  # in [0, 2π]
    sector = np.minimum((angle * (sectors / (2 * np.pi))).astype(int), sectors - 1)
    arc = r * (angle - (sector + 0.5) * (2 * np.pi / sectors))
    order = np.argsort(sector, kind="stable")
    return _Band(x[order], y[order], values[order], sector[order], arc[order],
                 sectors, background, spread, clipped)


_WHOLE_ARC = 3  # pixels an arc needs outside and inside the outline to be read
_PLACED_SHARE = 0.75  # the share of arcs read for the outline to be placed anew


def _whole_arcs(band: _Band, outline) -> _Band | None:
    """`band` without the arcs that the image does not hold on both sides of the
    outline (where the frame cuts the sphere): their edge pixels have no
    background of their own to be compared with. None when none is left."""
    depth = outline.depth(band.x, band.y)
    outside = np.bincount(band.sector[depth < -1.5], minlength=band.sectors)
    inside = np.bincount(band.sector[depth > 1.5], minlength=band.sectors)
    whole = (outside >= _WHOLE_ARC) & (inside >= _WHOLE_ARC)
    keep = whole[band.sector]
    if not np.any(keep):
        return None
    return band._replace(x=band.x[keep], y=band.y[keep], values=band.values[keep],
                         sector=band.sector[keep], arc=band.arc[keep])


def _profile(depth, r):
    """The shading profile's functions of the depth `t` px inside the outline:
    `1`, `t` and `√(t(2 − t/r))` (`r·n_z` of the sphere at that depth), 0 outside."""
    t = np.maximum(depth, 0.0)
    return np.ones_like(t), t, np.sqrt(t * np.maximum(2.0 - t / r, 0.0))


def _rim_curvature(depth, r):
    """Half the second derivative of `√(t(2 − t/r))` in t, for t > 0."""
    g = depth * (2.0 - depth / r)
    slope = 2.0 - 2.0 * depth / r
    return (-4.0 * g / r - slope**2) / (8.0 * g**1.5)


def _fit_edge(band: _Band, outline, reach, spreads, sigma=None) -> _Edge | None:
    """The pixels within `reach` px of `outline`, with the shading model fitted to
    the ring just inside it for samplings of the given `spreads` (see `_spread`);
    None when there are too few. Without `sigma`, the noise is estimated from the
    fit's residual."""
    r = outline.radius
    depth = outline.depth(band.x, band.y)
    inner = np.flatnonzero((depth >= _INNER[0]) & (depth <= _INNER[1]))
    edge = _spaced(np.flatnonzero(np.abs(depth) < reach), _MAX_EDGE)
    if len(edge) < 16 or len(inner) < 32:
        return None
    values = band.values[inner]
    profile = _profile(depth[inner], r)
    arc, sector = band.arc[inner], band.sector[inner]
    coef, change = _shading_model(values, profile, _rim_curvature(depth[inner], r),
                                  arc, sector, band.sectors)
    k, s = band.sector[edge], band.arc[edge][:, None]
    # Each sampling averages the pixels the model is fitted to as much as it
    # averages the edge pixels: (m, samplings, 3, channels).
    level = _at_pixels(coef, k, s) - band.background * _LEVEL
    change = _at_pixels(change, k, s)
    shading = level[:, None] + spreads[:, None, None] * change[:, None]
    if sigma is None:
        fitted = _at_pixels(coef, sector, arc[:, None])
        residual = values - np.einsum("fn,nfc->nc", np.stack(profile), fitted)
        noise = 1.4826 * np.median(np.abs(residual), axis=0)
        # Noiseless images still leave the model's own misfit, of about this size.
        rim_level = level[:, 0] + level[:, 2]
        floor = max(2e-3 * float(np.max(np.abs(rim_level))), 1e-6)
        sigma = np.maximum(np.maximum(band.spread, noise), floor)
    return _Edge(band.x[edge], band.y[edge], band.values[edge], band.background,
                 shading, sigma, band.clipped)


_LEVEL = np.array([1.0, 0.0, 0.0])[:, None]  # which profile function is the level


def _spaced(indices, most):
    """At most `most` of `indices`, evenly spaced: the band is sorted by sector, so
    a large sphere's outline is thinned out evenly all round."""
    return indices[:: -(-len(indices) // most)] if len(indices) > most else indices


def _at_pixels(coef, sector, arc):
    """The coefficients of the profile's three functions `(m, 3, channels)` at
    pixels of the given sectors and arc positions `(m, 1)`, from the per-sector
    `a, a', b, c, c'` `(sectors, 5, channels)`."""
    at = coef[sector]
    return np.stack([at[:, 0] + at[:, 1] * arc, at[:, 2], at[:, 3] + at[:, 4] * arc],
                    axis=1)


def _predict(edge: _Edge, outline, layout, shading, derivative=False):
    """The edge pixels' values `(m, samplings, channels)` for each sampling of a
    `_sampling_layout`, with its `shading` `(m, samplings, 3, channels)`; with
    `derivative`, also their derivative as the outline moves out, for the shading
    held fixed (soft samplings only)."""
    offset_x, offset_y, mean, soft, per_side = layout
    r = outline.radius
    t = outline.depth(edge.x[:, None] + offset_x, edge.y[:, None] + offset_y)
    hit = np.where(soft, np.clip(per_side * t + 0.5, 0.0, 1.0), t > 0)
    profile = _profile(t, r)
    # (m, samplings, 3): the mean of each profile function over the hits.
    moments = np.stack([(hit * f) @ mean for f in profile], axis=-1)
    prediction = edge.background + np.einsum("msf,msfc->msc", moments, shading)
    if edge.clipped:
        prediction, below = _clipped_mean(prediction, edge.sigma)
    if not derivative:
        return prediction, None
    ramp = np.where(soft & (hit > 0) & (hit < 1), per_side, 0.0)
    # d√(t(2 − t/r))/dt is unbounded at the outline; clamped, still integrable.
    slopes = (np.zeros_like(t), np.ones_like(t),
              (1.0 - t / r) / np.maximum(profile[2], 0.25))
    rates = np.stack(
        [(ramp * f + hit * g) @ mean for f, g in zip(profile, slopes)], axis=-1
    )
    rate = np.einsum("msf,msfc->msc", rates, shading)
    return prediction, rate * below if edge.clipped else rate


def _clipped_mean(value, sigma):
    """`(E[max(value + noise, 0)], its derivative)` for Gaussian noise of `sigma`:
    what a pixel near black reads once a file has clipped its noise."""
    z = value / sigma
    # The normal distribution function in tanh form (error below 2e-4).
    below = 0.5 * (1.0 + np.tanh(0.7978845608 * (z + 0.044715 * z**3)))
    density = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)
    return sigma * (z * below + density), below


def _refine(edge: _Edge, outline, steps):
    """The outline that best explains the edge pixels as box-filtered:
    Huber-weighted Gauss-Newton on its shift `(δx, δy, δr)`, each pixel's depth
    moving by `n·δc + δr` (n the outward normal at the pixel)."""
    for _ in range(steps):
        prediction, derivative = _predict(edge, outline, _PLACER,
                                          edge.shading, derivative=True)
        residual = ((edge.values - prediction[:, 0]) / edge.sigma).ravel()
        outward = outline.normal(edge.x, edge.y)
        geometry = np.concatenate([outward, np.ones((len(edge.x), 1))], axis=-1)
        jacobian = (derivative[:, 0] / edge.sigma)[:, :, None] * geometry[:, None, :]
        jacobian = jacobian.reshape(-1, 3)
        # Huber weights on the residuals' own scale: a least-squares step for the
        # bulk, less pull from the few pixels the model does not explain.
        scale = 3.0 * max(1.4826 * float(np.median(np.abs(residual))), 1.0)
        weight = np.minimum(1.0, scale / np.maximum(np.abs(residual), 1e-12))
        normal = (jacobian * weight[:, None]).T @ jacobian
        rhs = (jacobian * weight[:, None]).T @ residual
        ridge = 1e-9 * np.trace(normal) + 1e-30
        step = np.linalg.solve(normal + ridge * np.eye(3), rhs)
        outline = outline.moved(np.clip(step, -_SEARCH, _SEARCH))
    return outline


def _scores(edge: _Edge, outline):
    """Robust misfit of each sampling (`K = 1…4`, then box) over the pixels the
    outline crosses, and how many of them stand out from the background enough to
    tell the samplings apart."""
    prediction, _ = _predict(edge, outline, _SCORED, edge.shading)
    residual = (edge.values[:, None, :] - prediction) / edge.sigma
    scores = np.sum(np.minimum(np.sum(residual**2, axis=2), _CLIP), axis=0)
    # A pixel half covered, at depth 0.25 px: what separates it from background.
    box = edge.shading[:, -1]
    half = box[:, 0] + 0.25 * box[:, 1] + 0.7 * box[:, 2]
    contrast = np.sqrt(np.sum((0.5 * half / edge.sigma) ** 2, axis=1))
    return scores, int(np.count_nonzero(contrast > _MIN_CONTRAST))


def _shading_model(values, profile, curvature, arc, sector, sectors):
    """Per sector, `value ≈ a + a'·s + b·t + (c + c'·s)·√(t(2 − t/r))` (`s` the arc
    length from the sector's middle), fitted to the pixels just inside the outline.

    A pixel's value is the mean over its samples, not the value at its centre:
    `f(t) + ½ f''(t)·v` for samples whose offsets along the radius have variance
    `v`. The fit is made for `v = 0`, and `change` is the first-order change of the
    coefficients per unit of `v`.

    **Arguments:**

    - `values`: `(n, channels)`, sorted by `sector`.
    - `profile`: the three functions of depth of `_profile` at the pixels.
    - `curvature`: `½ f''` of the last of them at the pixels.

    **Returns:**

    `(coef, change)`, `(sectors, 5, channels)` each, holding `a, a', b, c, c'`.
    """
    one, depth, rim = profile
    basis = np.stack([one, arc, depth, rim, arc * rim], axis=1)
    size = basis.shape[1]
    channels = values.shape[1]
    # Each pixel's row: the basis against itself, the values and the curvature.
    against = np.concatenate(
        [basis, values, curvature[:, None], (arc * curvature)[:, None]], axis=1
    )
    sums = _sector_sums(basis, against, sector, sectors)
    normal, rhs = sums[:, :, :size], sums[:, :, size:]
    # A sector with few pixels (cut off by the image's border) falls back on the
    # mean level: the ridge keeps its system solvable.
    ridge = 1e-6 * (np.trace(normal, axis1=1, axis2=2) + 1.0)
    inverse = np.linalg.inv(normal + ridge[:, None, None] * np.eye(size))
    coef = inverse @ rhs[:, :, :channels]
    # The basis grows by v·(0, 0, 0, h, s·h): to first order the coefficients
    # move by −(XᵀX)⁻¹ Xᵀ(h·(c + c's)) per unit of v.
    pull = rhs[:, :, channels:channels + 1] * coef[:, None, 3] + (
        rhs[:, :, channels + 1:] * coef[:, None, 4]
    )
    return coef, -(inverse @ pull)


# --- the lens's blur ----------------------------------------------------------------

_BLUR_DEPTH = 12.0  # px each side of the outline the blur's fit reads
_BLUR_RING = -8.0  # the background's noise is read outside this depth
_BLUR_PIXELS = 2500  # band pixels read at most
_COARSE = np.linspace(0.0, 4.0, 17)  # the σ (px) tried first, up to the largest
_FINE_STEP = 0.05  # then this finely, a quarter pixel either side of the best
_FINE_REACH = 0.25
_SECTOR_MINIMUM = (6, 3, 6)  # pixels per sector outside, on and inside the outline
_OUTLIER = 25.0  # a pixel this many times the median χ² is not the outline's
_ARC_MISFIT = 2.0  # nor an arc this many times the median χ² per pixel
_PLACING_STEPS = 8
_SHARP = 0.3  # a blur below this (px) leaves the unblurred samplings' answer


class Response(NamedTuple):
    """How an image's pixels were sampled, read off the sphere's outline.

    - `supersample`: `K` of the `K×K` point samples per pixel (1 … 4; 4 stands
      for a box filter too).
    - `known`: whether the outline decides the response (see `estimate_response`).
    - `blur`: σ (px) of the Gaussian point-spread that follows the sampling.
    - `blur_stderr`: its standard error (px); `inf` where `known` is False.
    """

    supersample: int
    known: bool
    blur: float
    blur_stderr: float


def estimate_response(linear, sphere, *, coverage=None, fov=None) -> Response:
    """The pixel response, `K×K` samples then a Gaussian blur of σ px, from the
    sphere's outline.

    The samplings are first compared unblurred, as `estimate_supersample` does.
    Then each of them is fitted again with a Gaussian point-spread of σ (0 to 4
    px) over a band 12 px either side of the outline: per short arc, the
    background and the rim's shading (`a + a'·s + b·t + (c + c'·s)·√(t(2 − t/r))`
    at depth `t`) are linear in the blurred profile and solved in closed form
    for each σ, and σ minimises χ² (a fine grid, a parabola at its minimum). Only
    arcs where the sphere stands out from the background (8 noise sigmas, as
    for the sampling) and that the image holds on both sides of the outline are
    read, so a shadowed limb or a frame that cuts the sphere leaves σ unbiased.
    The standard error is the χ² curvature's, scaled by the reduced χ².

    Where the best σ is under 0.3 px, `K` and its `known` are those of the
    unblurred comparison and `blur` is the small σ fitted for that sampling.
    Above, the sampling and σ are those that fit best together; a rival
    sampling explains the outline then only with a σ that gives about the same
    spread, so `known` is True.

    **Arguments:** as `estimate_supersample`.

    **Returns:**

    A `Response`. Where the outline cannot be read (a dark limb on a dark
    background, a sphere that fills the image, a radius under 8 px), it is
    `Response(2, False, 0.0, inf)`.

    **Raises:**

    `DetectionError` for an image that cannot hold a sphere, or a bad `sphere`.
    """
    image = check_image(linear)
    signal = _signal(image, coverage)
    given = _outline_of(image, sphere, fov)
    reading = _read_sampling(signal, given)
    unknown = Response(reading.supersample, False, 0.0, float("inf"))
    # The blur's fit places the outline itself: placed for no blur, a blurred
    # outline's radius comes out too large.
    fit = None if given.radius < _MIN_RADIUS else _fit_blur(signal, given)
    if fit is None:
        return unknown
    sigma, stderr, chi2 = fit
    if reading.outline is not None and sigma[reading.best] < _SHARP:
        return Response(reading.supersample, reading.decided,
                        float(sigma[reading.best]), float(stderr[reading.best]))
    best = int(np.argmin(chi2))
    if reading.outline is None and sigma[best] < _SHARP:
        return unknown  # a sharp outline the unblurred samplings could not read
    k = _CANDIDATES[min(best, len(_CANDIDATES) - 1)]
    # Samplings the outline does not rule out give σ of their own: the spread
    # between them is part of σ's uncertainty.
    plausible = chi2 - chi2[best] < _MIN_MARGIN
    spread = float(np.max(np.abs(sigma[plausible] - sigma[best])))
    return Response(k, True, float(sigma[best]), float(np.hypot(stderr[best], spread)))


class _BlurBand(NamedTuple):
    """The band's pixels the blur is fitted to, with their samples' depths."""

    x: np.ndarray  # (n,) pixel centres
    y: np.ndarray
    depths: np.ndarray  # (n, samples of `_SCORED`) px inside the outline
    arc: np.ndarray  # (n,)
    sector: np.ndarray  # (n,), sorted
    sectors: int
    values: np.ndarray  # (n, channels)
    radius: float
    clipped: bool


def _fit_blur(signal, outline):
    """Per sampling of `_SAMPLINGS`, the σ (px) that fits the outline best, its
    standard error and its χ² `(3 × (samplings,))`; None when too few arcs of the
    outline stand out to read it."""
    band = _gather(signal, outline, (-_BLUR_DEPTH - _SEARCH, _BLUR_DEPTH + _SEARCH),
                   _BLUR_RING)
    if band is None:
        return None
    keep = _spaced(np.arange(len(band.x)), _BLUR_PIXELS)
    x, y = band.x[keep], band.y[keep]
    blur_band = _BlurBand(x, y, _sample_depths(outline, x, y), band.arc[keep],
                          band.sector[keep], band.sectors, band.values[keep],
                          outline.radius, band.clipped)
    # The noise where the image holds little of it (a render): the model's misfit.
    levels = np.abs(band.values - band.background)
    noise = np.maximum(band.spread, max(2e-3 * float(np.max(levels)), 1e-6))
    weight = _readable(blur_band, noise)
    if weight is None:
        return None
    readable = weight
    for _ in range(2):
        coarse = _grid(blur_band, _COARSE, noise, weight)
        best = np.unravel_index(np.argmin(coarse), coarse.shape)
        # Inside, only as deep as the blur reaches: a terminator deeper in puts a
        # kink in the shading that no arc's model holds.
        reach = _INNER[1] + 3.0 * _COARSE[best[0]]
        weight = _explained(blur_band, _COARSE[best[0]], best[1], noise,
                            readable * (blur_band.depths.mean(axis=1) <= reach))
        if outline is not None:
            outline = _place(blur_band, outline, _COARSE[np.argmin(coarse[:, -1])],
                             noise, weight)
            blur_band = blur_band._replace(depths=_sample_depths(outline, x, y))
            outline = None  # placed once; then the grid is read again
    starts = _COARSE[np.argmin(coarse, axis=0)]
    fine = np.arange(max(starts.min() - _FINE_REACH, 0.0),
                     min(starts.max() + _FINE_REACH, _COARSE[-1]) + 1e-9, _FINE_STEP)
    chi2 = _grid(blur_band, fine, noise, weight)
    # Each arc's background and shading: six coefficients per channel.
    used = np.unique(blur_band.sector[weight > 0])
    dof = max(int(np.sum(weight > 0)) * len(noise) - 6 * len(used) * len(noise), 1)
    results = [_parabola_minimum(fine, chi2[:, i]) for i in range(chi2.shape[1])]
    sigma, curvature, least = (np.array(v) for v in zip(*results))
    stderr = np.sqrt(2.0 / np.maximum(curvature, 1e-300) * least / dof)
    return sigma, np.where(curvature > 0, stderr, np.inf), least


def _sample_depths(outline, x, y):
    offset_x, offset_y = _SCORED[:2]
    return outline.depth(x[:, None] + offset_x, y[:, None] + offset_y)


def _grid(band, sigmas, noise, weight):
    """χ² `(sigmas, samplings)`."""
    return np.array([_chi2(band, s, noise, weight)[0] for s in sigmas])


def _explained(band, sigma, index, noise, weight):
    """The weights less the pixels, and the arcs, that the model at this blur and
    sampling does not explain: a highlight or a speck, the shading's kink where
    the terminator crosses the band."""
    share = _chi2(band, sigma, noise, weight)[1][:, index]
    typical = max(float(np.median(share[weight > 0])), 1e-12)
    weight = weight * (share <= _OUTLIER * typical)
    count = np.bincount(band.sector, weight, minlength=band.sectors)
    total = np.bincount(band.sector, weight * share, minlength=band.sectors)
    per_pixel = total / np.maximum(count, 1)
    usual = np.median(per_pixel[count > 0])
    return weight * (per_pixel <= _ARC_MISFIT * usual)[band.sector]


def _place(band, outline, sigma, noise, weight):
    """The outline moved `(δx, δy, δr)` to fit the box filter blurred by σ, σ
    fitted with it (a radius too large and a blur too small look alike near the
    rim): Gauss-Newton from σ of at least 0.1 px (so that the profile has a
    slope), each arc's background and shading solved again at each step."""
    step = 0.05  # px: the profile's slopes by central differences
    for _ in range(_PLACING_STEPS):
        sigma = max(sigma, 0.1)
        depths = _sample_depths(outline, band.x, band.y)

        def model(shift=0.0, blur=sigma, at=depths):
            return _blur_basis(band._replace(depths=at + shift), blur)[:, -1]

        basis = model()
        per_pixel = _sector_solve(basis, band.values, band.sector, band.sectors,
                                  weight)[band.sector]
        residual = ((band.values - np.einsum("nf,nfc->nc", basis, per_pixel))
                    / noise).ravel()
        rates = [np.einsum("nf,nfc->nc", (model(*plus) - model(*minus)) / (2 * step),
                           per_pixel) / noise
                 for plus, minus in (((step,), (-step,)),
                                     ((0.0, sigma + step), (0.0, sigma - step)))]
        geometry = np.concatenate([outline.normal(band.x, band.y),
                                   np.ones((len(band.x), 1))], axis=-1)
        jacobian = np.concatenate([rates[0][:, :, None] * geometry[:, None, :],
                                   rates[1][:, :, None]], axis=-1).reshape(-1, 4)
        weights = np.repeat(weight, len(noise))
        normal = (jacobian * weights[:, None]).T @ jacobian
        rhs = (jacobian * weights[:, None]).T @ residual
        ridge = 1e-9 * np.trace(normal) + 1e-30
        shift = np.clip(np.linalg.solve(normal + ridge * np.eye(4), rhs),
                        -_SEARCH, _SEARCH)
        outline = outline.moved(shift[:3])
        sigma = sigma + shift[3]
    return outline


def _readable(band: _BlurBand, noise):
    """Weights (1 read, 0 not) of the pixels of the arcs that stand out from the
    background and that the image holds on both sides of the outline; None when
    too few do."""
    centre = band.depths.mean(axis=1)
    counts = [np.bincount(band.sector[where], minlength=band.sectors)
              for where in (centre < -3.0, np.abs(centre) < 1.0, centre > 3.0)]
    whole = np.all([c >= m for c, m in zip(counts, _SECTOR_MINIMUM)], axis=0)
    # The jump at the outline in a model of moderate blur, as the sampling's
    # contrast: half the value at a quarter pixel inside, less the background.
    basis = _blur_basis(band, 0.5)[:, -1]
    coef = _sector_solve(basis, band.values, band.sector, band.sectors,
                         np.ones(len(centre)))
    jump = coef[:, 1] + 0.25 * coef[:, 3] + 0.7 * coef[:, 4] - coef[:, 0]
    contrast = np.sqrt(np.sum((0.5 * jump / noise) ** 2, axis=1))
    readable = whole & (contrast > _MIN_CONTRAST)
    weight = readable[band.sector].astype(float)
    if np.count_nonzero(readable) < 4 or np.sum(
            weight * (np.abs(centre) < 1.0)) < _MIN_INFORMATIVE:
        return None
    return weight


def _blur_basis(band: _BlurBand, sigma):
    """Each pixel's six functions `(n, samplings, 6)` for each sampling, blurred
    by σ: outside (the background's), inside, inside·s, t, rim, rim·s."""
    _, _, mean, soft, per_side = _SCORED
    r = band.radius
    # A soft sample's ramp counts as a Gaussian of its variance; the blur's mean
    # moves the outline in by σ²/2r (the tangential spread over its curvature).
    spread = np.sqrt(sigma**2 + np.where(soft, 1 / (12 * per_side**2), 0.0))
    inside, depth, rim = (f @ mean for f in _edge_spread.blurred_profile(
        band.depths - sigma**2 / (2 * r), spread, r))
    arc = band.arc[:, None]
    return np.stack([1.0 - inside, inside, arc * inside, depth, rim, arc * rim],
                    axis=-1)


def _chi2(band: _BlurBand, sigma, noise, weight):
    """χ² of each sampling `(samplings,)` at blur σ, the background and shading
    solved per arc, and each pixel's share `(n, samplings)`."""
    residual = _residual(band, _blur_basis(band, sigma), noise, weight)
    shares = np.sum((residual / noise) ** 2, axis=-1)
    return np.sum(shares * weight[:, None], axis=0), shares


def _residual(band: _BlurBand, basis, noise, weight):
    """The residual `(n, samplings, channels)` for every sampling's basis
    `(n, samplings, 6)` at once; where the file clipped the noise at black, the
    clipped mean is fitted by Gauss-Newton, each channel on its own."""
    coef = _sector_solve(basis, band.values[:, None], band.sector, band.sectors,
                         weight)
    prediction = np.einsum("nsf,nsfc->nsc", basis, coef[band.sector])
    if not band.clipped:
        return band.values[:, None] - prediction
    for channel, scale in enumerate(noise):
        values, fitted = band.values[:, None, channel], prediction[..., channel]
        for _ in range(2):
            mean, below = _clipped_mean(fitted, scale)
            coef = _sector_solve(below[..., None] * basis,
                                 (values - (mean - below * fitted))[..., None],
                                 band.sector, band.sectors, weight)
            fitted = np.einsum("nsf,nsf->ns", basis, coef[band.sector][..., 0])
        prediction[..., channel] = _clipped_mean(fitted, scale)[0]
    return band.values[:, None] - prediction


def _sector_solve(basis, values, sector, sectors, weight):
    """Weighted least squares of `values (n, ..., channels) ≈ basis · coef` per
    sector, for bases `(n, ..., functions)` (the `...` solved side by side),
    `coef (sectors, ..., functions, channels)`; the pixels come sorted by sector."""
    size = basis.shape[-1]
    values = np.broadcast_to(values, basis.shape[:-1] + values.shape[-1:])
    weight = weight.reshape((-1,) + (1,) * (basis.ndim - 1))
    against = np.concatenate([basis, values], axis=-1) * weight
    sums = _sector_sums(basis, against, sector, sectors)
    normal, rhs = sums[..., :size], sums[..., size:]
    ridge = 1e-9 * (np.trace(normal, axis1=-2, axis2=-1) + 1.0)
    return np.linalg.solve(normal + ridge[..., None, None] * np.eye(size), rhs)


def _sector_sums(basis, against, sector, sectors):
    """`Σ basis_i · against_j` per sector, `(sectors, ..., functions, columns)`:
    the pixels come sorted by sector; each sector's pixels are laid out in a row
    of their own (zeros after its last), so that the sums are one stack of matrix
    products; an empty sector sums to 0."""
    counts = np.bincount(sector, minlength=sectors)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    place = np.arange(len(sector)) - starts[sector]
    rows = (sectors, max(int(counts.max(initial=0)), 1))
    padded = [np.zeros(rows + x.shape[1:]) for x in (basis, against)]
    for target, x in zip(padded, (basis, against)):
        target[sector, place] = x
    # (sectors, ..., functions, pixels) @ (sectors, ..., pixels, columns)
    left, right = (np.moveaxis(x, 1, -2) for x in padded)
    return np.swapaxes(left, -1, -2) @ right


def _parabola_minimum(grid, chi2):
    """`(σ, curvature, χ²)` at the minimum of a parabola through the grid's
    points about its lowest (σ ≥ 0)."""
    low = int(np.argmin(chi2))
    window = slice(max(low - 3, 0), min(low + 4, len(grid)))
    c2, c1, c0 = np.polyfit(grid[window], chi2[window], 2)
    if c2 <= 0:
        return grid[low], 0.0, chi2[low]
    vertex = float(np.clip(-c1 / (2 * c2), 0.0, grid[-1]))
    return vertex, 2 * c2, max(float(np.polyval([c2, c1, c0], vertex)), 1e-300)
