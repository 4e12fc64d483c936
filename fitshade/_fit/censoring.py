"""Clipped pixels as censored data: "at least this bright".

A clipped channel (an integer file's top code) says only that the radiance there
is at least the clip level, so its residual is one-sided, `max(clip − prediction,
0)`. The fit keeps that residual with an active set on the host, reusing the
compiled fit (its `exclude` mask is a traced input): fit with the clipped pixels
left out; predict them from the fitted material; those predicted below the clip
level enter as ordinary pixels at their (clip) value, where the one-sided residual
is the ordinary one, and those predicted at or above it stay out, where it is 0;
refit from the previous solution, until the set stops changing.

The clip rule is applied to the image as given, before any change of level: a
channel at exactly 1.0 (the top code) on more than one pixel, where 1.0 is the
image's largest finite value.
"""

import functools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

# NumPy alone at import: the command line finds clipped pixels before JAX starts.

CLIP_LEVEL = 1.0  # an integer file's top code, decoded
MAX_REFITS = 4  # refits after the first fit, at most


def top_code(images: np.ndarray) -> np.ndarray | None:
    """`(..., H, W)` bool: pixels with a channel at the top code, for each image
    `(H, W, 3)` of `images` (one image or a stack) whose largest finite value is
    the top code and holds on more than one pixel; None where no image has any."""
    images = np.asarray(images)
    stack = images.reshape(-1, *images.shape[-3:])
    peaks = stack.reshape(len(stack), -1).max(axis=1)
    for i in np.flatnonzero(~np.isfinite(peaks)):
        finite = stack[i][np.isfinite(stack[i])]
        peaks[i] = finite.max() if finite.size else 0
    candidates = np.flatnonzero(peaks == CLIP_LEVEL)
    if candidates.size == 0:
        return None
    mask = np.zeros(stack.shape[:-1], bool)
    for i in candidates:
        image = stack[i]
        # Channel by channel: NumPy reduces a last axis of length 3 slowly.
        at_top = image[..., 0] == CLIP_LEVEL
        at_top |= image[..., 1] == CLIP_LEVEL
        at_top |= image[..., 2] == CLIP_LEVEL
        if np.count_nonzero(at_top) > 1:
            mask[i] = at_top
    if not mask.any():
        return None
    return mask.reshape(images.shape[:-1])


class Clipped(NamedTuple):
    """One image's clipped pixels among those a fit may use."""

    index: np.ndarray  # (n,) flat pixel indices
    at_top: np.ndarray  # (n, 3) bool: the channels at the clip level


def clipped_pixels(image: np.ndarray, clipped: np.ndarray, exclude: np.ndarray | None,
                   interior: np.ndarray) -> Clipped:
    """The pixels of `clipped` (`(H, W)`) among the flat indices `interior` that
    `exclude` does not leave out, and which of their channels are at the top."""
    index = interior[clipped.reshape(-1)[interior]]
    if exclude is not None:
        index = index[~np.asarray(exclude, bool).reshape(-1)[index]]
    return Clipped(index, np.asarray(image).reshape(-1, 3)[index] == CLIP_LEVEL)


def predicted(scene, model, response, material, light: np.ndarray | None,
              index: np.ndarray) -> np.ndarray:
    """`(n, 3)`: the radiance `material` gives the pixels `index` as the fit models
    them, the mean over the sub-samples of the pixel response `response`
    (`fitshade.PixelResponse`) of `ambient + f·(diffuse·max(N·L, 0) +
    specular·lobe)` (the fit's own lobe, `pixels.lobe_for`; `f` the light's
    falloff). `light`: a fitted directional light's unit vector, or None for the
    scene's own light."""
    from .pixels import padded_size, scene_samples

    samples = scene_samples(scene, response.offsets(), index)
    count = index.size
    # Padded as the fit pads its pixels, so that a few compiled shapes serve all.
    size = padded_size(count, least=64)

    def padded(x):
        if x is None or x.ndim == 1:
            return x
        out = np.zeros((x.shape[0], size, 3), np.float32)
        out[:, :count] = x
        out[:, count:, 2] = 1
        return out

    falloff = None
    if samples.falloff is not None:
        falloff = np.ones((samples.falloff.shape[0], size), np.float32)
        falloff[:, :count] = samples.falloff

    towards = samples.light if light is None else np.asarray(light, np.float64)
    towards = towards / np.linalg.norm(towards, axis=-1, keepdims=True)
    colours = np.stack([np.asarray(getattr(material, name), np.float32)
                        for name in ("ambient", "diffuse", "specular")])
    # A rough diffuse term's roughness travels as its table, as in the fit: one
    # program for every refit's roughness.
    from .. import transmittance
    from .program_model import program_model

    table = (transmittance.host_table(model) if transmittance.rough_diffuse(model)
             else None)
    radiance = _radiance()(padded(samples.normal), padded(towards),
                         padded(samples.view), falloff, np.float32(material.alpha),
                         colours, table, program_model(model))
    return np.asarray(radiance, np.float64)[:count]


@functools.cache
def _radiance():
    """The compiled per-pixel radiance of `predicted` (made at its first use)."""
    import jax

    from .._vectors import mean_samples
    from .pixels import lobe_for, lobe_of

    def radiance(normal, light, view, falloff, alpha, colours, table, model):
        lobe = lobe_for(normal, light.astype(normal.dtype), model, view, falloff,
                        table)
        spec = mean_samples(lobe_of(alpha, lobe))
        ambient, diffuse, specular = colours
        return (ambient + diffuse * lobe.cos_light[:, None]
                + specular * spec[:, None])

    return jax.jit(radiance)


def left_out(clipped: Clipped, prediction: np.ndarray) -> np.ndarray:
    """`(n,)` bool: the clipped pixels that stay out of the fit, those with a
    channel at the top predicted at or above the clip level (their one-sided
    residual is 0). A NaN prediction keeps a pixel out."""
    return np.any(clipped.at_top & ~(prediction < CLIP_LEVEL), axis=1)


def mask_with(exclude: np.ndarray | None, shape, index: np.ndarray) -> np.ndarray:
    """`(H, W)` bool: `exclude` (None: nothing) with the flat pixels `index` set."""
    mask = (np.zeros(shape, bool) if exclude is None
            else np.array(exclude, bool, copy=True))
    mask.reshape(-1)[index] = True
    return mask


def censored_fit(fit_with: Callable, predict: Callable, clipped: Clipped,
                 exclude: np.ndarray | None, shape):
    """The active-set loop for one image.

    **Arguments:**

    - `fit_with(mask, previous)`: a fit with the pixels of `mask` (`(H, W)` bool)
      left out, started from the `previous` fit's solution (None: the caller's
      start).
    - `predict(result, index)`: `(n, 3)` radiance `result`'s material gives the
      flat pixels `index`.
    - `clipped`: the image's clipped pixels (`clipped_pixels`); `exclude`: the
      caller's mask (or None); `shape`: `(H, W)`.

    **Returns:** the last fit.
    """
    out = np.ones(clipped.index.size, bool)
    result = fit_with(mask_with(exclude, shape, clipped.index), None)
    for _ in range(MAX_REFITS):
        if not _usable(result.material.alpha):
            break
        now = left_out(clipped, predict(result, clipped.index))
        if np.array_equal(now, out):
            break
        out = now
        result = fit_with(mask_with(exclude, shape, clipped.index[out]), result)
    return result


def _usable(alpha) -> bool:
    """Whether a fit's `alpha` can predict the clipped pixels and start a refit."""
    value = float(np.asarray(alpha))
    return np.isfinite(value) and value > 0


def censored_stack(fit_with: Callable, predict: Callable,
                   clipped: list[Clipped | None], excludes: np.ndarray | None,
                   shape):
    """`censored_fit` for a stack of `B` images, each with its own active set, the
    stack refitted as one while any image's set changes.

    **Arguments:**

    - `fit_with(masks, previous)`: the stack's fits (leaves with a leading axis
      `B`, on the host) with the pixels of `masks` (`(B, H, W)`) left out, each
      started from `previous`'s solution for its image (None: the caller's start).
    - `predict(result, i, index)`: `(n, 3)` radiance image `i`'s fitted material
      gives the flat pixels `index`.
    - `clipped`: per image, its clipped pixels or None; `excludes`: the caller's
      masks `(B, H, W)` or None; `shape`: `(H, W)`.

    **Returns:** per image, its last fit (that of the round its set last changed).
    """
    import jax

    masks = np.zeros((len(clipped), *shape), bool)
    outs = []
    for i, pixels in enumerate(clipped):
        given = None if excludes is None else excludes[i]
        index = np.zeros(0, int) if pixels is None else pixels.index
        masks[i] = mask_with(given, shape, index)
        outs.append(np.ones(index.size, bool))
    result = fit_with(masks, None)
    for _ in range(MAX_REFITS):
        changed = np.zeros(len(clipped), bool)
        alpha = np.asarray(result.material.alpha)
        for i, pixels in enumerate(clipped):
            if pixels is None or pixels.index.size == 0 or not _usable(alpha[i]):
                continue
            now = left_out(pixels, predict(result, i, pixels.index))
            if not np.array_equal(now, outs[i]):
                outs[i], changed[i] = now, True
                given = None if excludes is None else excludes[i]
                masks[i] = mask_with(given, shape, pixels.index[now])
        if not changed.any():
            break
        refitted = fit_with(masks, result)
        result = jax.tree_util.tree_map(
            lambda old, new: np.where(
                changed.reshape(-1, *[1] * (np.ndim(new) - 1)), new, old),
            result, refitted)
    return result
