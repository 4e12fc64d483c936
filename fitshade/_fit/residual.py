"""What the solver is handed: the compact residual (with its custom JVP), or the
full per-pixel residual of the joint fit."""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array
from .._vectors import mean_samples, tiny
from .evaluation import evaluate
from .pixels import lobe_of
from .problem import Problem, colour_map, lobe_at, split
from .projection import reduced
from .small_linalg import cholesky, lower_solve


def _spread(n: int) -> np.ndarray:
    """An orthogonal (Householder) matrix taking the last axis of `n + 1` to the
    diagonal `(1, …, 1)/√(n + 1)`.

    The solvers' stopping tests compare residual vectors element by element,
    relative to each element's size. In `[L⁻¹Jᵀr, rest]` the first elements go to
    zero at a solution and then only carry rounding noise, so they would never look
    settled; rotated, every element carries a share of `‖r‖` and changes by
    `O(change of ‖r‖)`, like the elements of the full residual. Norm, `Jᵀr` and
    `JᵀJ` are unchanged.
    """
    target = np.full(n + 1, 1 / np.sqrt(n + 1))
    v = np.eye(n + 1)[n] - target
    return np.eye(n + 1) - 2 * np.outer(v, v) / (v @ v)


def _compact_and_jacobian(theta: Array, problem: Problem):
    """`(r̃, J̃, evaluation)` at `theta`."""
    e = evaluate(problem, theta)
    gradient, matrix = reduced(problem, e)
    n = theta.size
    dtype = theta.dtype
    jitter = 1e-7 * jnp.max(jnp.diag(matrix)) + tiny(dtype)
    lower = cholesky(matrix + jitter * jnp.eye(n, dtype=dtype))
    u = lower_solve(lower, gradient)
    rest = jnp.sqrt(jnp.maximum(e.squares - u @ u, 0))
    spread = jnp.asarray(_spread(n), dtype)
    value = spread @ jnp.concatenate([u, rest[None]])
    jacobian = spread @ jnp.concatenate([lower.T, jnp.zeros((1, n), dtype)])
    return value, jacobian, e


@jax.custom_jvp
def compact_residual_and_sums(theta: Array, problem: Problem):
    """`(r̃(θ), the evaluation's sums)`: the compact residual (see the module's
    docstring), its derivative taken with respect to `theta` only, and the sums (an
    `Evaluation` without its per-pixel features), which the Gauss-Newton solvers
    carry as `aux` so that the assessment at the solution need not evaluate it
    again."""
    value, _, e = _compact_and_jacobian(theta, problem)
    return value, eqx.tree_at(lambda e: e.features, e, None)


@compact_residual_and_sums.defjvp
def _compact_residual_and_sums_jvp(primals, tangents):
    theta, problem = primals
    theta_dot, _ = tangents
    value, jacobian, e = _compact_and_jacobian(theta, problem)
    sums = eqx.tree_at(lambda e: e.features, e, None)
    return (value, sums), (jacobian @ theta_dot,
                           jax.tree_util.tree_map(jnp.zeros_like, sums))


def compact_residual(theta: Array, problem: Problem) -> Array:
    """The compact residual `r̃(θ)` alone."""
    return compact_residual_and_sums(theta, problem)[0]


def compact_loss(theta: Array, problem: Problem) -> Array:
    return jnp.sum(compact_residual(theta, problem) ** 2)


def joint_residual(params: Array, problem: Problem) -> Array:
    """The full per-pixel residual with the colours among the solver's parameters."""
    log_alpha, offset, z = split(problem, params)
    tie, fixed = colour_map(problem, params.dtype)
    colours = tie @ z + fixed * problem.init_colours
    lobe = lobe_at(problem, offset)
    data = problem.pixels
    rows = data.weight.size
    spec = mean_samples(lobe_of(jnp.exp(log_alpha), lobe))
    b = jnp.stack([jnp.ones(rows, spec.dtype), lobe.cos_light,
                   jnp.pad(spec, (0, rows - spec.size))])  # no lobe past the lit rows
    return (colours.reshape(3, 3).T @ b - data.target) * data.weight


def joint_loss(params: Array, problem: Problem) -> Array:
    return jnp.sum(joint_residual(params, problem) ** 2)
