"""The colours in closed form: the non-negative projection onto the bases, and
Kaufman's reduction of the Jacobian with the colour directions projected out."""

import jax.numpy as jnp

from .._custom_types import Array
from .._vectors import tiny
from .problem import Problem, colour_map
from .small_linalg import spd_solve


def project(problem: Problem, gram: Array, cross: Array, nonnegative=True) -> Array:
    """The best non-negative nine colours for fixed bases, from the bases' Gram
    matrix `(3, 3)` and their products with the target `(3 bases, 3 channels)`.

    A ≤ 9×9 solve on the normal equations, then colours that come out negative are
    held at zero and the rest re-solved. The nine colours are ordered `(ambient rgb,
    diffuse rgb, specular rgb)`.
    """
    m = problem.colours
    if m.per_channel:
        return project_per_channel(problem, gram, cross, m.free_bases,
                                   m.fixed_bases, nonnegative)
    return project_tied(problem, gram, cross, nonnegative)


def project_tied(problem: Problem, gram: Array, cross: Array, nonnegative: bool
                  ) -> Array:
    """`project` for any colour map, grey colours included: one 9×9 solve (the
    columns not in use held at zero)."""
    dtype = gram.dtype
    tie, fixed = colour_map(problem, dtype)
    used = problem.colours.used
    normal_matrix = jnp.kron(gram, jnp.eye(3, dtype=dtype))  # (9, 9)
    fixed_colours = fixed * problem.init_colours
    if tie.shape[1] == 0:
        return fixed_colours
    rhs = cross.reshape(9) - normal_matrix @ fixed_colours
    k = tie.shape[1]
    eye = jnp.eye(k, dtype=dtype)
    a = jnp.where(used[:, None] & used[None, :], tie.T @ normal_matrix @ tie, eye)
    b = jnp.where(used, tie.T @ rhs, 0)
    # Unit diagonal, so that a dark basis does not upset the solve.
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(a), tiny(dtype)))
    a = a * scale[:, None] * scale[None, :]
    b = b * scale
    z = jnp.linalg.solve(a + 1e-6 * eye, b)
    if nonnegative:
        # One active-set round: colours that came out negative are held at zero and
        # the rest re-solved. (Each solve adds to the compile time, so one round.)
        keep = (z > 0) & used
        a_active = jnp.where(keep[:, None] & keep[None, :], a, eye)
        z = jnp.linalg.solve(a_active + 1e-6 * eye, jnp.where(keep, b, 0))
    z = jnp.where(used, jnp.maximum(z, 0) * scale, 0)
    return tie @ z + fixed_colours


def project_per_channel(problem, gram, cross, free_bases, fixed_bases, nonnegative):
    """`project` with no grey colour: one system per channel, unrolled (cheaper than
    a LAPACK call on the 9×9 one, most of all inside the solver's loop)."""
    dtype = gram.dtype
    held = jnp.asarray(fixed_bases[:, None], dtype)
    fixed = held * problem.init_colours.reshape(3, 3)  # (basis, channel)
    eye = jnp.eye(3, dtype=dtype)
    free = free_bases[:, None]
    a = jnp.where(free & free.T, gram, eye)
    b = jnp.where(free, cross - gram @ fixed, 0)  # (basis, channel)
    # Unit diagonal, so that a dark basis does not upset the solve.
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(a), tiny(dtype)))
    a = a * scale[:, None] * scale[None, :]
    b = b * scale[:, None]
    z = spd_solve(a + 1e-6 * eye, b)
    if nonnegative:
        # One active-set round, as in `project`; now a system per channel.
        keep = (z > 0) & free  # (basis, channel)
        a_active = jnp.where(keep[:, None] & keep[None, :], a[:, :, None],
                             eye[:, :, None])
        z = spd_solve(a_active + 1e-6 * eye[:, :, None], jnp.where(keep, b, 0))
    z = jnp.where(free, jnp.maximum(z, 0) * scale[:, None], 0)
    return (z + fixed).reshape(9)


def active_colours(problem: Problem, colours: Array):
    """`(tie, active)`: the free-colour map `(9, k)` and which free colours are off
    their bound (a colour held at zero, or a column not in use, takes no part in
    the projection)."""
    tie, _ = colour_map(problem, colours.dtype)
    return tie, jnp.max(tie * colours[:, None], axis=0) > 0


def reduced(problem: Problem, e):
    """`(Jᵀr, JᵀJ)` for Kaufman's Jacobian `J = (I − P)·D` of the projected residual:
    the colour directions are projected out of `D` with one small solve. `e` is an
    `evaluation.Evaluation` (not imported: that module builds on this one)."""
    if problem.colours.per_channel:
        return reduced_per_channel(e, problem.colours.free_bases)
    return reduced_tied(problem, e)


def reduced_tied(problem: Problem, e):
    """`reduced` for any colour map, grey colours included: one 9×9 solve."""
    tie, active = active_colours(problem, e.colours)
    if tie.shape[1] == 0:
        return e.d_r, e.d_d
    dtype = e.colours.dtype
    k = tie.shape[1]
    both = active[:, None] & active[None, :]
    x_x = jnp.where(both, tie.T @ jnp.kron(e.gram, jnp.eye(3, dtype=dtype)) @ tie,
                    jnp.eye(k, dtype=dtype))
    right = jnp.where(active[:, None],
                      jnp.concatenate([e.x_d @ tie, (e.x_r @ tie)[None]]).T, 0)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(x_x), tiny(dtype)))
    solved = scale[:, None] * jnp.linalg.solve(
        x_x * scale[:, None] * scale + 1e-7 * jnp.eye(k, dtype=dtype),
        right * scale[:, None],
    )
    n = e.d_r.size
    x_d = right[:, :n]
    gradient = e.d_r - x_d.T @ solved[:, n]
    matrix = e.d_d - x_d.T @ solved[:, :n]
    return gradient, (matrix + matrix.T) / 2


def reduced_per_channel(e, free_bases: Array):
    """`reduced` with no grey colour: one unrolled system per channel."""
    n = e.d_r.size
    dtype = e.colours.dtype
    active = (e.colours.reshape(3, 3) > 0) & free_bases[:, None]  # (basis, channel)
    x_d = e.x_d.reshape(n, 3, 3).transpose(1, 0, 2)  # (basis, n, channel)
    right = jnp.concatenate([x_d, e.x_r.reshape(3, 1, 3)], axis=1)
    right = jnp.where(active[:, None], right, 0)
    eye = jnp.eye(3, dtype=dtype)[:, :, None]
    x_x = jnp.where(active[:, None] & active[None, :], e.gram[:, :, None], eye)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diagonal(x_x).T, tiny(dtype)))  # (basis, ch)
    scaled = x_x * scale[:, None] * scale[None, :] + 1e-7 * eye
    solved = scale[:, None] * spd_solve(scaled, right * scale[:, None])
    x_d = right[:, :n]
    gradient = e.d_r - jnp.einsum("bnc,bc->n", x_d, solved[:, n])
    matrix = e.d_d - jnp.einsum("bnc,bmc->nm", x_d, solved[:, :n])
    return gradient, (matrix + matrix.T) / 2
