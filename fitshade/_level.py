"""Fits at any scale of radiance that float32 holds.

The engine's thresholds (the noise floor, the colours' bounds, the solver's
tolerances) are set for images whose brightest pixels are near 1. An image far
from that (an OpenEXR in absolute units, or one scaled by 1e-20) is fitted at a
standard level instead: multiplied by a power of two that brings its peak near 1,
which float32 does exactly, and the fitted colours, their errors, the rms and
the noise are divided by it again. The compiled fit does this itself
(`in_program`, no extra pass or dispatch); the command line's detection uses
`factors` on NumPy images before JAX starts.
"""

import functools
import inspect

import numpy as np

# Peaks inside this range are fitted as they are (bit for bit as before).
LOWEST_PEAK = 2.0**-10
HIGHEST_PEAK = 2.0**20


def factors(images, batched: bool, peaks=None) -> np.ndarray | None:
    """Per image of a host array, the power of two that brings its peak (largest
    finite value) to about 1, or `None` where every image is inside the standard
    range. `peaks`: `_checks.image_peaks` of the images, where known."""
    from . import _checks

    images = np.asarray(images)
    stack = images if batched else images[None]
    if peaks is None:
        peaks = _checks.image_peaks(images, batched)
    peaks = np.array(peaks, np.float64)
    for index in np.flatnonzero(~np.isfinite(peaks)):
        finite = stack[index][np.isfinite(stack[index])]
        peaks[index] = finite.max() if finite.size else 1.0
    if np.all(_inside(peaks)):
        return None
    return _factor(peaks, np).astype(np.float32)


def _inside(peaks):
    """Whether each peak is fitted as it is: no positive value, or one in range."""
    return ~(peaks > 0) | ((peaks >= LOWEST_PEAK) & (peaks <= HIGHEST_PEAK))


def _factor(peaks, xp):
    """The power of two that brings each peak near 1 (1 inside the range), with
    `xp` NumPy on the host or `jax.numpy` in a compiled fit."""
    power = -xp.round(xp.log2(xp.where(peaks > 0, peaks, 1)))
    return xp.exp2(xp.where(_inside(peaks), 0.0, power))


def in_program(image):
    """`(image at the standard level, its factor)` inside a compiled fit: the power
    of two that brings the peak (largest finite value) near 1, exactly 1 where it
    lies in [LOWEST_PEAK, HIGHEST_PEAK] (or no value is finite and positive)."""
    import jax
    import jax.numpy as jnp

    # A finite largest value is the largest finite one (a NaN or +inf would be
    # it); only an image with such values needs them masked, a pass that writes
    # out a copy of it.
    top = jnp.max(image)
    peak = jax.lax.cond(
        jnp.isfinite(top), lambda: top,
        lambda: jnp.max(jnp.where(jnp.isfinite(image), image, -jnp.inf)))
    factor = _factor(peak, jnp).astype(image.dtype)
    return image * factor, factor


def restored(result, factor):
    """`result` (a `FitResult` of an image fitted at `factor` times its level)
    in the image's own units again: its colours, their errors, rms and noise."""
    import equinox as eqx

    back = 1 / factor
    result = eqx.tree_at(lambda r: (r.rms, r.noise), result,
                         (result.rms * back, result.noise * back))
    return eqx.tree_at(lambda r: (r.material, r.stderr), result,
                       (_colours_times(result.material, back),
                        _colours_times(result.stderr, back)))


def _colours_times(material, factor):
    """`material` with its specular, diffuse and ambient colours times `factor`."""
    import equinox as eqx

    return eqx.tree_at(
        lambda m: (m.specular, m.diffuse, m.ambient), material,
        (material.specular * factor, material.diffuse * factor,
         material.ambient * factor))


def checked(batched: bool):
    """Decorate `fit` (or, `batched`, `fit_batch`): its arguments checked at the
    call (`_checks.fit_arguments`; the pixel response is checked as it is made,
    `fitshade.response.PixelResponse`), one pass over a host image. (The level is
    set inside the compiled fit, `in_program`.)"""

    def decorate(function):
        defaults = {name: parameter.default for name, parameter
                    in inspect.signature(function).parameters.items()}

        @functools.wraps(function)
        def wrapper(*args, **options):
            from . import _checks

            if not args:
                return function(**options)  # the function names what is missing
            images = _checks.image_array(args[0], "images" if batched else "image")
            given = {**defaults, **options}
            if images.ndim == 3 + batched:
                _checks.fit_arguments(images, given["exclude"], given["max_steps"],
                                      batched=batched,
                                      peaks=_checks.image_peaks(images, batched))
            return function(images, *args[1:], **options)

        return wrapper

    return decorate
