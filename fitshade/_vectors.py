"""Small vector helpers whose values and gradients stay finite everywhere."""

import jax.numpy as jnp

from ._custom_types import Array


def tiny(dtype) -> float:
    """A threshold below which a non-negative quantity counts as zero.

    `sqrt(finfo.tiny)` keeps `x**(alpha - 1)` finite for any `alpha > 0` just above it.
    """
    return float(jnp.finfo(dtype).tiny) ** 0.5


def dot(a: Array, b: Array) -> Array:
    """`a·b` over the last axis (of size 3), broadcasting.

    Written out: XLA on CPU reduces a short minor axis several times slower.
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def normalise(v: Array) -> Array:
    """`v / |v|`, and the zero vector for `v = 0` (with a zero, not NaN, gradient)."""
    squared = dot(v, v)[..., None]
    return v / jnp.sqrt(jnp.maximum(squared, tiny(v.dtype)))


def lobe_from_gap(gap: Array, exponent: Array) -> Array:
    """`max(1 − gap, 0) ** exponent`, finite in value and gradient for `exponent > 0`.

    Working from `gap = 1 − cosine` keeps precision near the peak (`log1p`). The
    naive forms fail at the boundary: `max(x, 0) ** a` has a NaN derivative at 0 for
    `a < 1`, and `exp(a * log(x))` is NaN at 0. Where the cosine is below `tiny` the
    result is 0 with zero gradients (the double `where` keeps NaN out of the unused
    branch).
    """
    positive = gap < 1 - tiny(gap.dtype)
    safe_gap = jnp.where(positive, gap, 0)
    return jnp.where(positive, jnp.exp(exponent * jnp.log1p(-safe_gap)), 0)


def mean_samples(x: Array) -> Array:
    """The mean over the leading (sub-sample) axis, written as a sum of slices: XLA on
    CPU reduces a short major axis some thirty times slower."""
    total = x[0]
    for i in range(1, x.shape[0]):
        total = total + x[i]
    return total / x.shape[0]
