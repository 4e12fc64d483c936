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


def clamped_power(x: Array, exponent: Array) -> Array:
    """`max(x, 0) ** exponent` with finite values and gradients for every `exponent > 0`.

    The naive forms fail at the boundary: `max(x, 0) ** a` has a NaN derivative in `x`
    at 0 for `a < 1`, and `exp(a * log(x))` is NaN at 0. Below `tiny` the result is 0
    and both gradients are 0 (the double `where` keeps NaN out of the unused branch).
    """
    positive = x > tiny(x.dtype)
    safe_x = jnp.where(positive, x, 1)
    return jnp.where(positive, jnp.exp(exponent * jnp.log(safe_x)), 0)
