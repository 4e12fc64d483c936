"""The pixels a fit uses and their geometry, computed once per scene and cached.

The fit supports the orthographic and the pinhole camera, each with a directional
or a point light. A pixel's geometry is its sub-sample normals (and, for the
pinhole, its sub-sample views; for a point light, its sub-sample light
directions), computed on the host in float64. For a light held fixed the whole
per-pixel part of the lobe (`log` of its cosine) is a constant that every solver
step reuses, whatever the camera and light. Only the orthographic camera with a
directional light has `L` and `V` as one vector each.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Bool, Float, Int

from .. import disc, kept_traces, pinhole, transmittance
from .._custom_types import Array
from .._vectors import dot, mean_samples, tiny
from ..models import AbstractSpecular, is_microfacet
from ..response import PixelResponse
from ..scene import Directional, Orthographic, Pinhole, Point, Scene
from .cache import BoundedCache, value_key
from .device import on_device
from .program_model import beckmann_flag, microfacet_samples, program_model

_PAD = 1024  # the smallest padded pixel count
_START_PIXELS = 512  # how many pixels the starting-exponent grid looks at
_REFERENCE_PIXELS = 256  # how many pixels the reference colours come from
NO_LOBE = -1e30  # log of a zero lobe: exp(alpha * this) is exactly 0, gradients 0
_NOISE_TRIPLES = 1024  # rows whose horizontal neighbours measure the noise
_TILES_ACROSS = 12  # tiles over the sphere's diameter, for the robust standard error
CLUSTERS = (_TILES_ACROSS + 1) ** 2  # tile ids are below this (13 × 13 at most)


class Lobe(eqx.Module):
    """What the light sets per pixel: `f·max(N·L, 0)` and `log` of the lobe cosine (a
    large negative number where the lobe is 0), and `log f` of the light's falloff
    `f`, so that `spec = mean(exp(alpha*log_cosine + log_falloff))`.

    For a microfacet model (`kind` `"microfacet"`) `log_cosine` is `−tan²θh`,
    `log_falloff` also holds the log of the per-sample weight `F/(4 N·V)`,
    `shape` the tangents the masking needs (`AbstractMicrofacet.features`), and
    `beckmann` (traced, so that one program serves both) whether the
    distribution is Beckmann's or GGX's."""

    cos_light: Float[Array, " P"]  # averaged over the pixel's sub-samples
    log_cosine: Float[Array, "S P"]  # per sub-sample
    log_falloff: Float[Array, "S P"] | None = None  # per sub-sample; None: f = 1
    shape: Float[Array, "2 S P"] | None = None  # microfacet models only
    kind: str = eqx.field(static=True, default="power")
    beckmann: Bool[Array, ""] | None = None  # microfacet models only


def lobe_samples(alpha: Array, log_cosine: Array, log_falloff: Array | None,
                 shape: Array | None = None, kind: str = "power",
                 beckmann: Array | None = None) -> Array:
    """`f·cosine^alpha` per sub-sample, from the logs of a `Lobe` (its
    derivative in `log alpha` is `alpha·log_cosine` times this); for the
    `"microfacet"` kind, the lobe of Beckmann's distribution where `beckmann`,
    else GGX's, from the `Lobe`'s features."""
    if kind != "power":
        return microfacet_samples(beckmann, alpha, log_cosine, log_falloff, shape)
    exponent = alpha * log_cosine
    if log_falloff is not None:
        exponent = exponent + log_falloff
    return jnp.exp(exponent)


def lobe_of(alpha: Array, lobe: Lobe) -> Array:
    """`lobe_samples` of a whole `Lobe`."""
    return lobe_samples(alpha, lobe.log_cosine, lobe.log_falloff, lobe.shape,
                        lobe.kind, lobe.beckmann)


class Tiles(eqx.Module):
    """Where each image tile's rows lie: the rows are ordered by tile within the lit
    rows and within the dark ones, so tile `t` is rows `starts[g, t]:ends[g, t]` of
    the two groups `g`, and sums per tile are a running sum read at those bounds
    instead of a scatter (which XLA on the CPU runs as a loop over the rows)."""

    starts: Int[Array, "2 C"]
    ends: Int[Array, "2 C"]


class Geometry(eqx.Module):
    """The interior pixels of one scene, padded to a size shared by similar scenes.

    `lobe` and `other_lobe` hold the fixed light's per-pixel lobe for the pixel
    sampling of the fit (`n×n` sub-samples at `PixelResponse.offsets`) and for
    another sampling (`PixelResponse.other`: another `K`, or one standard error
    more blur for a found one), which measures how much `alpha` depends on the
    sampling. The rows are ordered so that the pixels with a lobe come first:
    on the rest (often half the sphere) spec is 0 for every `alpha`, and the fit
    sums them once. `start` picks the pixels the starting grid looks at, and
    `reference` those for the colours the fit's sums are centred on (dark rows,
    which spec does not touch, where there are some). Within each group the rows
    are ordered by square tiles of the image (about 12 across the sphere; `tiles`
    says where each tile's rows lie), and `triples` names
    rows whose pixels are horizontal neighbours, where the noise is measured.
    """

    take: Int[Array, " P"]  # flat pixel index of each row (0 for padding)
    valid: Bool[Array, " P"]  # False for padding
    normal: Float[Array, "S P 3"]
    other_normal: Float[Array, "S2 P 3"]
    view: Float[Array, "S P 3"] | None  # per sub-sample (pinhole); None: (0, 0, 1)
    other_view: Float[Array, "S2 P 3"] | None
    lobe: Lobe  # cos_light (P,), log_cosine (S, L) for the first L rows
    other_lobe: Lobe
    start: Int[Array, " G"]  # ≤ _START_PIXELS rows for the starting grid
    reference: Int[Array, " R"]  # ≤ _REFERENCE_PIXELS rows, reference colours
    tiles: Tiles  # where each tile's rows lie, for the robust error
    triples: Int[Array, "3 T"]  # rows of horizontal neighbours (left, centre, right)
    # A rough diffuse term's transmittance table (`fitshade.transmittance.table`)
    # at the model's `diffuse_roughness`; None for the others.
    transmittance: Float[Array, " A"] | None = None

    @property
    def lit(self) -> int:
        """`L`: the rows that may hold a lobe come first; the rest have none."""
        return self.lobe.log_cosine.shape[1]


def orthographic_normals(scene: Scene, offsets: np.ndarray,
                         index: np.ndarray | None = None, margin: float = 0.0):
    """Interior pixel indices (unless given: those whose square widened by
    `margin` pixels lies inside the outline) and the normals at their sub-samples
    `offsets` per side, in NumPy (float64).

    The orthographic geometry is a closed form (`fitshade.disc`): computing it on
    the host, once, avoids dozens of small JAX dispatches at start-up.
    """
    s = scene.sphere
    sphere = (float(s.cx), float(s.cy), float(s.radius))
    if index is None:
        index = np.flatnonzero(disc.wholly_inside(scene.height, scene.width, sphere,
                                                  margin))
    return index, disc.sample_normals(index, scene.width, sphere, offsets)


class Samples(NamedTuple):
    """A scene's interior pixels and the host-side geometry of their sub-samples
    (NumPy, float64)."""

    index: np.ndarray  # (P,) flat pixel indices
    normal: np.ndarray  # (S, P, 3)
    light: np.ndarray  # (3,) for a directional light, else (S, P, 3)
    view: np.ndarray | None  # (S, P, 3) for the pinhole; None: V = (0, 0, 1)
    falloff: np.ndarray | None = None  # (S, P) the light's falloff; None: 1


def scene_samples(scene: Scene, offsets: np.ndarray,
                  index: np.ndarray | None = None, margin: float = 0.0) -> Samples:
    """The interior pixels of `scene` (those whose square widened by `margin`
    pixels lies inside the outline, or those of `index`, as an earlier call found
    them) and the geometry of their sub-samples at `offsets` per side
    (`PixelResponse.offsets`), on the host."""
    if isinstance(scene.camera, Pinhole):
        camera = scene.camera
        focal = pinhole.focal_length(scene.width, float(camera.fov))
        principal = pinhole.principal_point(
            scene.width, scene.height,
            None if camera.principal is None else np.asarray(camera.principal))
        centre = np.asarray(scene.sphere.centre, np.float64)
        if index is None:
            index = np.flatnonzero(pinhole.wholly_inside(
                scene.height, scene.width, focal, principal, centre, margin))
        point, normal, view = pinhole.sample_geometry(
            index, scene.width, offsets, focal, principal, centre)
    else:
        index, normal = orthographic_normals(scene, offsets, index, margin)
        # On the unit sphere about the origin, the point is its normal.
        point, view = normal, None
    falloff = None
    if isinstance(scene.light, Point):
        position = np.asarray(scene.light.position, np.float64)
        to_light = position - point
        distance = np.linalg.norm(to_light, axis=-1, keepdims=True)
        light = to_light / distance
        if scene.light.falloff == "inverse-square":
            centre = np.asarray(scene.sphere_centre(), np.float64)
            falloff = np.sum((position - centre) ** 2) / distance[..., 0] ** 2
    else:
        light = np.asarray(scene.light.vector, np.float64)
        light = light / np.linalg.norm(light)
    return Samples(index, normal, light, view, falloff)


def padded_size(count: int, least: int = _PAD) -> int:
    """Pixel counts padded to steps 19 % apart, so similar spheres share compiled code.
    """
    size = least
    while size < count:
        size = int(np.ceil(size * 2**0.25 / 256) * 256)
    return size


def lobe_for(normal: Array, light: Array, model: AbstractSpecular,
             view: Array | None = None, falloff: Array | None = None,
             table: Array | None = None) -> Lobe:
    """The per-pixel lobe for unit `normal`s `(S, P, 3)`, a unit light (`(3,)` or
    per sub-sample), unit views per sub-sample (None: the orthographic
    `(0, 0, 1)`), the light's falloff factor per sub-sample `(S, P)` (None: 1)
    and, for a rough diffuse term, its transmittance `table`
    (`Geometry.transmittance`)."""
    if view is None:
        view = jnp.array([0.0, 0.0, 1.0], dtype=normal.dtype)
    cos_light = dot(normal, light)
    diffuse = jnp.maximum(cos_light, 0)
    if is_microfacet(model):
        diffuse = model.diffuse_factor(normal, light, view, table)
        log_cosine, log_weight, shape = model.features(normal, light, view)
        if falloff is not None:
            diffuse = falloff * diffuse
            log_weight = log_weight + jnp.log(falloff)
        return Lobe(mean_samples(diffuse), log_cosine, log_weight, shape,
                    "microfacet", beckmann_flag(model))
    gap = model.gap(normal, light, view)
    positive = (cos_light > 0) & (gap < 1 - tiny(normal.dtype))
    log_cosine = jnp.where(positive, jnp.log1p(-jnp.where(positive, gap, 0)), NO_LOBE)
    if falloff is None:
        return Lobe(mean_samples(diffuse), log_cosine)
    return Lobe(mean_samples(falloff * diffuse), log_cosine, jnp.log(falloff))


def _both_lobes(normal, other_normal, light, other_light, view, other_view, falloff,
                other_falloff, table, model):
    return (lobe_for(normal, light, model, view, falloff, table),
            lobe_for(other_normal, other_light, model, other_view, other_falloff,
                     table))


_jitted_lobes = eqx.filter_jit(_both_lobes)


def _lobes(normal, other_normal, light, other_light, view, other_view, falloff,
           other_falloff, table, model):
    """Both samplings' lobes; through the kept programs where the command line
    keeps them (this runs once per scene in every process). XLA's default options
    either way, so that both give the same numbers. `model` is the program's
    (`program_model`): a rough diffuse term's roughness is in `table`."""
    arrays = (normal, other_normal, light, other_light, view, other_view, falloff,
              other_falloff, table)
    if kept_traces.enabled():
        # The structure of `_both_lobes`' result.
        microfacet = is_microfacet(model)
        lobe = Lobe(0, 0, 0 if microfacet or falloff is not None else None,
                    0 if microfacet else None,
                    "microfacet" if microfacet else "power", 0 if microfacet else None)
        # The model travels with the arrays: its static fields key the program
        # (through the tree's structure), its arrays (`Classic`'s flag) do not.
        return kept_traces.solve(_both_lobes, (lobe, lobe), (*arrays, model), (), {},
                               kind="lobes")
    return _jitted_lobes(*arrays, model)


def _start_rows(log_cosine: np.ndarray) -> np.ndarray:
    """Rows for the starting grid: the pixels nearest the highlight's peak (half of
    them) and an even spread of the rest, so a narrow highlight is always seen."""
    count = log_cosine.shape[1]
    if count <= _START_PIXELS:
        return np.arange(count)
    nearest = np.argsort(-np.max(log_cosine, axis=0), kind="stable")
    near = nearest[: _START_PIXELS // 2]
    rest = np.setdiff1d(np.arange(count), near)
    spread = rest[np.linspace(0, rest.size - 1, _START_PIXELS - near.size).astype(int)]
    return np.sort(np.concatenate([near, spread]))


_GEOMETRY = BoundedCache(32)


def geometry(scene: Scene, model: AbstractSpecular, response: PixelResponse, dtype,
             free_light: bool = False) -> Geometry:
    """The scene's `Geometry` for `model` and the pixel `response` (its samples,
    and those of `response.other()`), in `dtype`; cached per scene."""
    check_supported(scene)
    sampling = _sampling_key(response), _sampling_key(response.other())
    key = (value_key(scene), value_key(model), sampling, np.dtype(dtype), free_light)
    return _GEOMETRY.get(
        key, lambda: _build(scene, model, response, dtype, free_light))


def _sampling_key(response: PixelResponse) -> tuple:
    """What a response's samples depend on: its offsets and its footprint."""
    return tuple(response.offsets().tolist()), response.reach()


def clear_geometry() -> None:
    """Forget every scene's cached geometry."""
    _GEOMETRY.clear()


def check_supported(scene: Scene) -> None:
    """A one-line ValueError for a camera or light the fit does not model."""
    if not isinstance(scene.camera, (Orthographic, Pinhole)) or not isinstance(
            scene.light, (Directional, Point)):
        raise ValueError("fit supports the Orthographic and Pinhole cameras with a "
                         "Directional or Point light")


def _build(scene, model, response: PixelResponse, dtype, free_light) -> Geometry:
    other = response.other()
    # A pixel enters where both samplings' footprints lie inside the outline.
    samples = scene_samples(scene, response.offsets(),
                            margin=max(response.reach(), other.reach()))
    others = scene_samples(scene, other.offsets(), samples.index)
    index, normal, other = samples.index, samples.normal, others.normal
    count = index.size
    if count == 0:
        raise ValueError(f"no pixel lies wholly inside the sphere "
                         f"{_describe_sphere(scene)} within the "
                         f"{scene.width}x{scene.height} image")

    # The lobes in pixel order, padded so that the compiled code is shared.
    size = padded_size(count)
    table = (on_device(transmittance.host_table(model), dtype)
             if transmittance.rough_diffuse(model) else None)

    def per_sample(x):
        # A uniform stays one vector; per-sample vectors are padded as the normals.
        return on_device(x, dtype) if x.ndim == 1 else _padded(x, size, dtype)

    lobe, other_lobe = _lobes(
        _padded(normal, size, dtype), _padded(other, size, dtype),
        per_sample(samples.light), per_sample(others.light),
        None if samples.view is None else per_sample(samples.view),
        None if others.view is None else per_sample(others.view),
        _padded_factor(samples.falloff, size, dtype),
        _padded_factor(others.falloff, size, dtype), table, program_model(model))
    lobe, other_lobe = (jax.tree_util.tree_map(
        lambda x: np.asarray(x)[..., :count] if np.ndim(x) else np.asarray(x), v)
        for v in (lobe, other_lobe))
    # Rows: the lit pixels first, then the dark ones (no lobe in either sampling, so
    # spec is 0 there for every alpha), each padded; a free light lights any pixel.
    if free_light:
        lit = np.ones(count, bool)
    else:
        lit = np.any(lobe.log_cosine > NO_LOBE / 2, axis=0)
        lit |= np.any(other_lobe.log_cosine > NO_LOBE / 2, axis=0)
    lit_rows, dark_rows = np.flatnonzero(lit), np.flatnonzero(~lit)
    lit_size = padded_size(lit_rows.size)
    dark_size = padded_size(dark_rows.size, least=256) if dark_rows.size else 0
    select = np.full(lit_size + dark_size, -1)
    select[: lit_rows.size] = lit_rows
    select[lit_size: lit_size + dark_rows.size] = dark_rows
    valid = select >= 0
    source = np.where(valid, select, 0)

    def rows(x, fill, size=None):
        x = np.where(valid, np.asarray(x)[..., source], fill)[..., :size]
        return on_device(x, dtype)

    def lobe_rows(v):
        log_falloff = (None if v.log_falloff is None
                       else rows(v.log_falloff, 0, lit_size))
        shape = None if v.shape is None else rows(v.shape, 0, lit_size)
        beckmann = None if v.beckmann is None else on_device(v.beckmann)
        return Lobe(rows(v.cos_light, 0), rows(v.log_cosine, NO_LOBE, lit_size),
                    log_falloff, shape, v.kind, beckmann)

    start = _start_rows(lobe.log_cosine[:, lit_rows])
    # The reference colours come from dark rows, which spec does not touch, where
    # there are enough of them.
    if dark_rows.size >= 64:
        first, count = lit_size, dark_rows.size
    else:
        first, count = 0, lit_rows.size
    reference = first + np.unique(
        np.linspace(0, count - 1, min(count, _REFERENCE_PIXELS)).astype(int))
    flat = np.where(valid, index[source], 0)
    triples = _triples(flat, valid, scene.width)
    # Each group's rows ordered by image tile (in pixel order within one), so that a
    # tile's rows are contiguous for the robust error's sums; the start grid, the
    # reference colours and the noise keep their pixels.
    cluster = _clusters(flat, scene, index)
    order = np.lexsort((np.where(valid, cluster, CLUSTERS),
                        np.arange(valid.size) >= lit_size))
    moved = np.argsort(order)
    valid, source, flat, cluster = (x[order] for x in (valid, source, flat, cluster))
    start, reference = np.sort(moved[start]), np.sort(moved[reference])
    triples = moved[triples]
    return Geometry(
        take=on_device(flat, np.int32),
        valid=on_device(valid),
        normal=_arrange(normal, source, valid, dtype),
        other_normal=_arrange(other, source, valid, dtype),
        view=None if samples.view is None else _arrange(samples.view, source, valid,
                                                        dtype),
        other_view=None if others.view is None else _arrange(others.view, source,
                                                             valid, dtype),
        lobe=lobe_rows(lobe),
        other_lobe=lobe_rows(other_lobe),
        start=on_device(start, np.int32),
        reference=on_device(reference, np.int32),
        tiles=_tiles(cluster, valid, lit_size),
        triples=on_device(triples, np.int32),
        transmittance=table,
    )


def _clusters(flat: np.ndarray, scene: Scene, interior: np.ndarray) -> np.ndarray:
    """Each row's tile: squares of about a twelfth of the sphere's diameter over its
    bounding box (that of the `interior` pixels' for the pinhole), numbered below
    `CLUSTERS`."""
    left, top, diameter = _outline_box(interior, scene)
    side = max(diameter / _TILES_ACROSS, 1.0)
    rows, columns = np.divmod(flat, scene.width)
    tx = np.clip(((columns + 0.5 - left) // side).astype(int), 0,
                 _TILES_ACROSS)
    ty = np.clip(((rows + 0.5 - top) // side).astype(int), 0, _TILES_ACROSS)
    return ty * (_TILES_ACROSS + 1) + tx


def _outline_box(flat: np.ndarray, scene: Scene) -> tuple[float, float, float]:
    """`(left, top, side)` of a square about the outline, in pixels: the circle's
    for the orthographic camera; for the pinhole, about the pixels `flat` (the
    interior of the ellipse), one pixel wider all round."""
    if not isinstance(scene.camera, Pinhole):
        s = scene.sphere
        cx, cy, r = (float(v) for v in (s.cx, s.cy, s.radius))
        return cx - r, cy - r, 2 * r
    rows, columns = np.divmod(flat, scene.width)
    left, top = columns.min() - 1.0, rows.min() - 1.0
    side = max(columns.max() + 2.0 - left, rows.max() + 2.0 - top)
    return float(left), float(top), float(side)


def _describe_sphere(scene: Scene) -> str:
    s = scene.sphere
    if isinstance(scene.camera, Pinhole):
        centre = ", ".join(f"{float(v):g}" for v in np.asarray(s.centre))
        return f"at ({centre}) seen by the pinhole camera"
    return f"({float(s.cx):g}, {float(s.cy):g}, radius {float(s.radius):g})"


def _tiles(cluster: np.ndarray, valid: np.ndarray, lit_size: int) -> Tiles:
    """`Tiles` of rows ordered by tile id `cluster` within the lit rows (before
    `lit_size`) and within the dark ones, padding rows (not `valid`) last in each."""
    tile = np.where(valid, cluster, CLUSTERS)
    starts, ends = [], []
    for first, last in ((0, lit_size), (lit_size, tile.size)):
        group = tile[first:last]
        assert np.all(np.diff(group) >= 0), "rows not ordered by tile"
        ids = np.arange(CLUSTERS)
        starts.append(first + np.searchsorted(group, ids, side="left"))
        ends.append(first + np.searchsorted(group, ids, side="right"))
    return Tiles(on_device(np.stack(starts), np.int32),
                 on_device(np.stack(ends), np.int32))


def _triples(flat: np.ndarray, valid: np.ndarray, width: int) -> np.ndarray:
    """`(3, _NOISE_TRIPLES)` rows (left, centre, right) of pixels whose two
    horizontal neighbours are rows too, spread evenly over the sphere (repeated
    when there are fewer, so that the shape is the same for every scene)."""
    position = np.full(int(flat.max()) + 2, -1)
    position[flat[valid]] = np.flatnonzero(valid)
    centre = np.flatnonzero(valid & (flat % width > 0) & (flat % width < width - 1))
    left, right = position[flat[centre] - 1], position[flat[centre] + 1]
    keep = (left >= 0) & (right >= 0)
    found = np.stack([left[keep], centre[keep], right[keep]])
    if found.shape[1] == 0:
        return np.zeros((3, _NOISE_TRIPLES), np.int64)
    pick = np.linspace(0, found.shape[1] - 1, _NOISE_TRIPLES).astype(int)
    return found[:, pick]


def _padded(vectors: np.ndarray, size: int, dtype):
    """Sub-sample unit vectors `(S, N, 3)` in their order, then the benign
    (0, 0, 1) up to `size` rows (as `_arrange` pads, without its gather)."""
    padded = np.zeros((vectors.shape[0], size, 3), dtype)
    padded[:, : vectors.shape[1]] = vectors
    padded[:, vectors.shape[1]:, 2] = 1
    return on_device(padded)


def _padded_factor(factor: np.ndarray | None, size: int, dtype):
    """A per-sub-sample factor `(S, N)` in its order, then 1 up to `size` rows; None
    stays None."""
    if factor is None:
        return None
    padded = np.ones((factor.shape[0], size), dtype)
    padded[:, : factor.shape[1]] = factor
    return on_device(padded)


def _arrange(normals: np.ndarray, source: np.ndarray, valid: np.ndarray, dtype):
    """Sub-sample unit vectors `(S, N, 3)` (normals, views or lights) in the row
    order `source`; padding rows (not `valid`) get the benign (0, 0, 1)."""
    arranged = np.where(valid[:, None], normals[:, source], 0)
    arranged[..., 2] += ~valid
    return on_device(arranged, dtype)


# A fit's pixel codes (`gather`'s mask), bits of a uint8 per pixel.
EXCLUDED = 1  # the pixel stays out of the fit
CLIPPED = 2  # the pixel is at the file's top code (censored: it may be in or out)


class Pixels(eqx.Module):
    """The target values of the pixels that enter a fit: one column per pixel."""

    target: Float[Array, "3 P"]  # channels first: per-channel sums run along pixels
    weight: Float[Array, " P"]  # 1 for used pixels, 0 for padding and excluded
    level: Array  # the largest |value| of the usable pixels
    clipped: Bool[Array, " P"]  # at the top code (used or left out); False: padding


def gather(image: Array, codes: Array | None, geometry: Geometry) -> Pixels:
    """The interior pixels of `image`, leaving out non-finite ones and those whose
    code (`codes`, `(H, W)` uint8, or None) has `EXCLUDED` set. (Clipped pixels
    are the caller's: `fitshade._fit.censoring` decides on the host which of them
    stay out, and marks them all `CLIPPED`.)"""
    flat = image.reshape(-1, 3)
    target = flat[geometry.take].T
    # Per-channel tests are written out: XLA on CPU reduces a short major axis slowly.
    r, g, b = target
    usable = geometry.valid & jnp.isfinite(r) & jnp.isfinite(g) & jnp.isfinite(b)
    clipped = jnp.zeros_like(usable)
    if codes is not None:
        code = codes.reshape(-1)[geometry.take]
        usable &= (code & EXCLUDED) == 0
        clipped = geometry.valid & ((code & CLIPPED) != 0)
    magnitude = jnp.maximum(jnp.maximum(jnp.abs(r), jnp.abs(g)), jnp.abs(b))
    level = jnp.max(jnp.where(usable, magnitude, 0))
    target = jnp.where(usable, target, 0)
    return Pixels(target, usable.astype(flat.dtype), level, clipped)
