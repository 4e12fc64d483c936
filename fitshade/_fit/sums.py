"""Sums over the pixels, the one place where their rounding is decided."""


import math

import jax
import jax.numpy as jnp

from .._custom_types import Array


def blocked_sums(rows: list[Array], blocks: int = 128) -> Array:
    """The sums of rows of the same length (a multiple of `blocks`) in one pass,
    each summed in `blocks` pieces and the pieces then added: a single variadic
    reduction adds along the whole row one term after another, and its rounding
    grows with the row (the loss would jitter from step to step far more than with
    one reduction per row)."""
    zero = jnp.zeros((), rows[0].dtype)
    pieces = jax.lax.reduce(
        tuple(row.reshape(blocks, -1) for row in rows), (zero,) * len(rows),
        lambda x, y: tuple(a + b for a, b in zip(x, y)), (1,))
    return jnp.stack([jnp.sum(piece) for piece in pieces])


def blocked_pass(sums: list[Array], maxima: list[Array] = (), blocks: int = 128
                 ) -> tuple[list[Array], list[Array]]:
    """The sums of some rows and the largest values of others (all of one length,
    a multiple of `blocks`; any dtype) from one pass over them, which XLA fuses
    with whatever computes the rows, in `blocks` pieces as `blocked_sums`."""
    rows = [*sums, *maxima]
    count = len(sums)
    init = [jnp.zeros((), row.dtype) for row in sums] + [
        jnp.array(-jnp.inf if jnp.issubdtype(row.dtype, jnp.floating)
                  else jnp.iinfo(row.dtype).min, row.dtype) for row in maxima]

    def combine(x, y):
        return tuple(a + b if i < count else jnp.maximum(a, b)
                     for i, (a, b) in enumerate(zip(x, y)))

    pieces = jax.lax.reduce(tuple(row.reshape(blocks, -1) for row in rows),
                            tuple(init), combine, (1,))
    return ([jnp.sum(piece) for piece in pieces[:count]],
            [jnp.max(piece) for piece in pieces[count:]])


def pixel_sums(rows: list[Array]) -> Array:
    """Sums over the pixels of each row, one reduction per row: XLA fuses each row's
    products into its reduction. (Stacking the rows first costs a copy of them all.
    A matrix-vector product against rows that stay fixed is faster, but it
    accumulates its rounding along the row: see `problem._centred_sums`.)"""
    return jnp.stack([jnp.sum(row) for row in rows])


def constant_sums(w: Array, y: Array, d: Array) -> Array:
    """The sums of the normal equations that do not involve `spec`: `Σw`, `Σwd`,
    `Σwd²`, `Σw·y_c` (3) and `Σwd·y_c` (3), for weights `w`, targets `y` (3, P) and
    diffuse basis `d`."""
    wd = w * d
    return pixel_sums([w, wd, wd * d, *(w * y[c] for c in range(3)),
                       *(wd * y[c] for c in range(3))])


def tile_sums(rows: list[Array], starts: Array, ends: Array) -> Array:
    """The sums of each row over the image tiles `(len(rows), C)`, where tile `t`
    is the rows `starts[g, t]:ends[g, t]` of each group `g` (`pixels.Tiles`), from
    the rows' running sums at those bounds. (A `segment_sum` is a scatter, which
    XLA on the CPU runs as a loop over the rows.) The running sum is read in three
    levels: over blocks of `_TILE_BLOCK²` rows, within such a block over the
    blocks of `_TILE_BLOCK` rows before the bound, and within the block the
    bound falls in (a running sum over every row, or over many small blocks,
    costs XLA on the CPU several times more). Its rounding is float32's of the
    largest partial sum, a few tiles' sums at most over a residual that sums to
    zero, and far below a tile's own."""
    size = rows[0].size
    block = math.gcd(size, _TILE_BLOCK)
    bounds = jnp.stack([starts, ends])  # (2, groups, C)
    if block < 8:
        running = jnp.cumsum(jnp.stack(rows), axis=1)
        # Read where it is needed only (a padded copy would be written out in full).
        at = jnp.where(bounds > 0, running[:, jnp.maximum(bounds - 1, 0)], 0)
        return jnp.sum(at[:, 1] - at[:, 0], axis=1)
    # One pass for every row's block sums: the rows are not written out.
    small, within = _block_prefix(
        [row.reshape(-1, block) for row in rows], bounds)
    count = small[0].size
    group = math.gcd(count, _TILE_BLOCK)
    big, inside = _block_prefix([s.reshape(-1, group) for s in small],
                                jnp.minimum(bounds // block, count - 1))
    big = jnp.stack(big)  # (rows, large blocks)
    before = jnp.cumsum(big, 1) - big  # the rows before each large block
    which = jnp.minimum(bounds // (block * group), big.shape[1] - 1)
    at = before[:, which] + inside + within
    return jnp.sum(at[:, 1] - at[:, 0], axis=1)


def _block_prefix(blocks: list[Array], bounds: Array) -> tuple[list, Array]:
    """For rows cut into blocks `(B, size)`: each row's block sums `(B,)`, and
    `(rows, *bounds.shape)` the sum of the elements of the block that each bound
    (an element index) falls in, before it (the last block holds the end)."""
    count, size = blocks[0].shape
    sums = summed(blocks, 1)
    which = jnp.minimum(bounds // size, count - 1)
    into = bounds - which * size  # elements of that block before the bound, ≤ size
    head = jnp.arange(size) < into[..., None]
    inside = jnp.stack(summed([jnp.where(head, b[which], 0) for b in blocks], -1))
    return sums, inside


def summed(rows: list[Array], axis: int) -> list[Array]:
    """The sums of arrays of one shape (any dtypes) along `axis`, in one variadic
    reduction: XLA on the CPU fuses their products into it, where a plain sum of
    each (a library call) would have each written out first."""
    if len(rows) == 1:
        return [jnp.sum(rows[0], axis)]
    return list(jax.lax.reduce(
        tuple(rows), tuple(jnp.zeros((), row.dtype) for row in rows),
        lambda x, y: tuple(a + b for a, b in zip(x, y)), (axis % rows[0].ndim,)))


_TILE_BLOCK = 16
