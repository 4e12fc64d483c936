"""Fits at any scale of radiance that float32 holds.

The engine's thresholds (the noise floor, the colours' bounds, the solver's
tolerances) are set for images whose brightest pixels are near 1. An image far
from that (an OpenEXR in absolute units, or one scaled by 1e-20) is fitted at a
standard level instead: multiplied by a power of two that brings its peak near 1,
which float32 does exactly, and the fitted colours, their errors, the rms and
the noise are divided by it again. (JAX is imported only where a JAX array is
met: the command line's readers use `factors` on NumPy images before JAX starts.)
"""

import functools
import inspect

import numpy as np

# Peaks inside this range are fitted as they are (bit for bit as before).
LOWEST_PEAK = 2.0**-10
HIGHEST_PEAK = 2.0**20


def factors(images, batched: bool, peaks=None) -> np.ndarray | None:
    """Per image, the power of two that brings its peak (largest finite value)
    to about 1, or `None` where every image is inside the standard range.
    `peaks`: `_checks.image_peaks` of host images, where known."""
    from . import _checks

    stack = images if batched else images[None]
    if isinstance(stack, np.ndarray):
        if peaks is None:
            peaks = _checks.image_peaks(images, batched)
        peaks = np.array(peaks, np.float64)
        for index in np.flatnonzero(~np.isfinite(peaks)):
            finite = stack[index][np.isfinite(stack[index])]
            peaks[index] = finite.max() if finite.size else 1.0
    else:
        peaks = np.asarray(_peaks()(stack), np.float64)
    inside = (peaks <= 0) | ((peaks >= LOWEST_PEAK) & (peaks <= HIGHEST_PEAK))
    if np.all(inside):
        return None
    powers = np.where(inside, 0.0, -np.round(np.log2(np.where(peaks > 0, peaks, 1))))
    return np.exp2(powers).astype(np.float32)


@functools.cache
def _peaks():
    """The largest finite value of each image of a stack on the device (1 for
    one without any), compiled."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def peaks(stack):
        finite = jnp.where(jnp.isfinite(stack), stack, -jnp.inf)
        largest = jnp.max(finite.reshape(stack.shape[0], -1), axis=1)
        return jnp.where(jnp.isfinite(largest), largest, 1.0)

    return peaks


def scaled(images, init, factor: np.ndarray, batched: bool):
    """`images` and the colours of `init` (None: none) at the standard level."""
    import jax.numpy as jnp

    per_image = factor.reshape((-1, 1, 1, 1) if batched else ())
    images = images * (per_image if isinstance(images, np.ndarray)
                       else jnp.asarray(per_image))
    if init is not None:
        if batched and len(set(factor.tolist())) > 1:
            raise ValueError("init's colours are one set for the whole stack, whose "
                             "images differ in level by powers of two beyond "
                             f"[{LOWEST_PEAK:g}, {HIGHEST_PEAK:g}]: fit them apart")
        init = _colours_times(init, float(factor.reshape(-1)[0]))
    return images, init


def restored(result, factor: np.ndarray, batched: bool):
    """`result` (a `FitResult`) in the image's own units again."""
    import equinox as eqx
    import jax.numpy as jnp

    back = jnp.asarray(1 / factor if batched else 1 / factor.reshape(()))
    vector = back[:, None] if batched else back
    result = eqx.tree_at(lambda r: (r.rms, r.noise), result,
                         (result.rms * back, result.noise * back))
    return eqx.tree_at(lambda r: (r.material, r.stderr), result,
                       (_colours_times(result.material, vector),
                        _colours_times(result.stderr, vector)))


def _colours_times(material, factor):
    """`material` with its specular, diffuse and ambient colours times `factor`."""
    import equinox as eqx

    return eqx.tree_at(
        lambda m: (m.specular, m.diffuse, m.ambient), material,
        (material.specular * factor, material.diffuse * factor,
         material.ambient * factor))


def levelled(batched: bool):
    """Decorate `fit` (or, `batched`, `fit_batch`): its arguments checked at the
    call (`_checks.fit_arguments`) and the image fitted at the standard level.
    One pass over a host image serves both."""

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
            factor = None
            if images.ndim == 3 + batched:
                peaks = _checks.image_peaks(images, batched)
                _checks.fit_arguments(images, given["exclude"], given["max_steps"],
                                      given["supersample"], batched=batched,
                                      peaks=peaks)
                factor = factors(images, batched, peaks)
            if factor is not None:
                images, options["init"] = scaled(images, given["init"], factor,
                                                 batched)
            result = function(images, *args[1:], **options)
            return result if factor is None else restored(result, factor, batched)

        return wrapper

    return decorate
