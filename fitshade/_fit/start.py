"""The solver's starting point: a grid of exponents and the parabola through its
best point."""


import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array
from .._vectors import mean_samples
from .evaluation import evaluate
from .pixels import lobe_samples
from .problem import Problem, colour_map, nonlinear_count
from .projection import project


def grid_losses(problem: Problem, rows: Array, log_alphas: Array) -> Array:
    """The projected loss at each exponent of a grid, over the pixels `rows`, from
    sums alone: one matrix product gives every grid point's normal equations."""
    data = problem.pixels
    w, y = data.weight[rows], data.target[:, rows]
    lobe = problem.lobe
    d = lobe.cos_light[rows]
    log_cosine = lobe.log_cosine[:, rows]
    log_falloff = None if lobe.log_falloff is None else lobe.log_falloff[:, None, rows]
    alphas = jnp.exp(log_alphas)[None, :, None]
    shape = None if lobe.shape is None else lobe.shape[:, :, None, rows]
    # spec: (G, P)
    spec = mean_samples(lobe_samples(alphas, log_cosine[:, None], log_falloff, shape,
                                     lobe.kind, lobe.beckmann))
    rows_ = jnp.concatenate([jnp.stack([jnp.ones_like(d), d]), y]) * w  # (5, P)
    plain = rows_ @ jnp.stack([jnp.ones_like(d), d]).T  # (5, 2)
    with_spec = rows_ @ spec.T  # (5, G)
    spec_spec = (spec * spec) @ w  # (G,)
    yy = (y * y) @ w  # (3,)

    def loss(ws, ss):
        gram = jnp.array(
            [[plain[0, 0], plain[0, 1], ws[0]],
             [plain[1, 0], plain[1, 1], ws[1]],
             [ws[0], ws[1], ss]]
        )
        cross = jnp.concatenate([plain[2:].T, ws[None, 2:]])  # (3 bases, 3 channels)
        # A start needs no non-negativity: one plain solve per grid point.
        q = project(problem, gram, cross, nonnegative=False).reshape(3, 3)
        return jnp.sum(yy - 2 * jnp.sum(q * cross, 0) + jnp.sum(q * (gram @ q), 0))

    return jax.vmap(loss)(with_spec.T, spec_spec)


def vertex(log_grid: Array, losses: Array) -> Array:
    """The minimum of the parabola through the grid's best point and its two
    neighbours, kept within one grid step of that point."""
    i = jnp.clip(jnp.argmin(losses), 1, losses.size - 2)
    below, best, above = losses[i - 1], losses[i], losses[i + 1]
    h = log_grid[1] - log_grid[0]
    curvature = below - 2 * best + above
    offset = 0.5 * h * (below - above) / jnp.where(curvature > 0, curvature, 1)
    offset = jnp.where(curvature > 0, jnp.clip(offset, -h, h), 0)
    return log_grid[i] + offset


def start(problem: Problem, rows: Array, init_alpha, grid: np.ndarray) -> Array:
    """The solver's starting vector; unless given (`init_alpha` NaN: none), `alpha`
    from a grid of exponents (the vertex of the parabola through its best point
    and their neighbours)."""
    dtype = problem.pixels.target.dtype
    base = jnp.zeros(nonlinear_count(problem.free), dtype)

    def from_grid():
        log_grid = jnp.log(jnp.asarray(grid, dtype))
        return vertex(log_grid, grid_losses(problem, rows, log_grid))

    init_alpha = jnp.asarray(init_alpha, dtype)
    log_alpha = jax.lax.cond(jnp.isnan(init_alpha), from_grid,
                             lambda: jnp.log(init_alpha))
    params = base.at[0].set(log_alpha)
    if not problem.separable:
        colours = evaluate(problem, params).colours
        tie, _ = colour_map(problem, dtype)
        z = jnp.linalg.pinv(tie) @ colours
        params = jnp.concatenate([params, z])
    return params
