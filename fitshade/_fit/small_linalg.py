"""Small symmetric positive-definite systems, unrolled into scalar arithmetic.

The ≤ 3 nonlinear parameters' Gauss-Newton matrix, and the colours' normal
equations when they fall apart into one ≤ 3×3 system per channel (no grey colour):
a handful of fused operations, which `vmap` runs across a batch at once, instead of
a LAPACK call each. (The tied 9×9 colour systems keep `jnp.linalg.solve`: an
unrolled elimination there adds seconds of compile time.)
"""

import jax.numpy as jnp

from .._custom_types import Array


def cholesky(a: Array) -> Array:
    """The lower Cholesky factor of a small symmetric positive-definite matrix,
    unrolled (meant for the ≤ 3 nonlinear parameters)."""
    k = a.shape[0]
    lower = [[None] * k for _ in range(k)]
    for j in range(k):
        diagonal = a[j, j] - sum(lower[j][m] ** 2 for m in range(j))
        lower[j][j] = jnp.sqrt(jnp.maximum(diagonal, 0))
        for i in range(j + 1, k):
            off = a[i, j] - sum(lower[i][m] * lower[j][m] for m in range(j))
            lower[i][j] = off / lower[j][j]
    zero = jnp.zeros(a.shape[2:], a.dtype)  # batch axes, if any
    return jnp.stack([jnp.stack([zero if x is None else x for x in row])
                      for row in lower])


def lower_solve(lower: Array, b: Array) -> Array:
    """`L⁻¹ b` for a small lower-triangular `L`, by forward substitution."""
    k = lower.shape[0]
    x = []
    for i in range(k):
        x.append((b[i] - sum(lower[i, m] * x[m] for m in range(i))) / lower[i, i])
    return jnp.stack(x)


def upper_solve(lower: Array, b: Array) -> Array:
    """`L⁻ᵀ b` for a small lower-triangular `L`, by back substitution."""
    k = lower.shape[0]
    x = [None] * k
    for i in reversed(range(k)):
        x[i] = (b[i] - sum(lower[m, i] * x[m] for m in range(i + 1, k))) / lower[i, i]
    return jnp.stack(x)


def spd_solve(a: Array, b: Array) -> Array:
    """`a⁻¹ b` for small symmetric positive-definite `a`, unrolled. Trailing axes
    broadcast: `a` `(k, k, ...)` and `b` `(k, ...)` solve a batch of systems at once
    (elementwise over those axes)."""
    lower = cholesky(a)
    return upper_solve(lower, lower_solve(lower, b))
