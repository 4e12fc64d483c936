"""Variable projection: the colours in closed form, the solver on the rest.

The pixel model `ambient + diffuse*max(N·L, 0) + specular*spec_alpha` is linear in
the nine colours and nonlinear only in `log alpha` (and two light offsets when the
light is free). For each value of the nonlinear parameters `θ` the colours come from
a tiny non-negative least-squares solve on sums over the pixels, and the residual
`r(θ)` is what is left.

The solver never sees the per-pixel residual. A Gauss-Newton-type solver needs only
`‖r‖²`, `Jᵀr` and `JᵀJ`, and these come from sums over the pixels (`J` is Kaufman's
Jacobian `(I − P)·∂prediction/∂θ`, `P` the projection onto the colour bases). The
solver is handed the *compact residual* `r̃ = Q·[L⁻¹Jᵀr, √(‖r‖² − ‖L⁻¹Jᵀr‖²)]`
with Jacobian `J̃ = Q·[Lᵀ; 0]`, where `JᵀJ = LLᵀ` and `Q` is a fixed rotation (see
`_spread`): it has the same norm, gradient and Gauss-Newton matrix as `r`, so every
step is the one the solver would take on the full residual, but with a few numbers
of bookkeeping per step instead of three per pixel. Minimisers see `‖r̃‖²`, whose
gradient is `2Jᵀr`.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Vector
from ._pixels import Geometry, Lobe, Pixels, lobe_for
from ._small_linalg import cholesky, lower_solve
from ._vectors import mean_samples, normalise, tiny
from .models import AbstractSpecular


class Problem(eqx.Module):
    """Everything an evaluation needs besides the nonlinear parameters."""

    pixels: Pixels
    lobe: Lobe  # at the starting light
    other_lobe: Lobe  # the same for another pixel sampling (see `Geometry`)
    normal: Array  # (S, P, 3), for a free light
    other_normal: Array  # (S', P, 3)
    constant_sums: Array | None  # see `constant_sums`; None for a free light
    dark: "Dark | None"  # the rows without a lobe, summed once
    light0: Vector  # the light direction (the start, when it is free)
    tangents: Array  # (2, 3) directions in which a free light may move
    init_colours: Array  # (9,) colours held fixed come from here
    model: AbstractSpecular
    free: Any = eqx.field(static=True)  # a `fitshade.Free`
    separable: bool = eqx.field(static=True)


def make_problem(pixels: Pixels, geometry: Geometry, light0, init_colours, model,
                 free, separable) -> Problem:
    dtype = pixels.target.dtype
    light0 = normalise(jnp.asarray(light0, dtype))
    # Two unit tangents perpendicular to the starting light direction.
    helper = jnp.where(
        jnp.abs(light0[0]) < 0.9,
        jnp.array([1.0, 0, 0], dtype),
        jnp.array([0, 1.0, 0], dtype),
    )
    t1 = normalise(jnp.cross(light0, helper))
    tangents = jnp.stack([t1, jnp.cross(light0, t1)])
    colours = jnp.asarray(init_colours, dtype)
    g = geometry
    const, dark = None, None
    if not free.light:
        # Summed apart, lit and dark rows: on the CPU two reductions of half the
        # rows are faster than one over them all (XLA splits the larger one across
        # threads, which costs more than it saves at this size).
        lit = g.lit
        w, y, d = pixels.weight, pixels.target, g.lobe.cos_light
        const = constant_sums(w[:lit], y[:, :lit], d[:lit])
        if lit < w.size:
            dark = dark_part(pixels, g)
            const = const + dark.sums
    return Problem(pixels, g.lobe, g.other_lobe, g.normal, g.other_normal, const,
                   dark, light0, tangents, colours, model, free, separable)


class Dark(eqx.Module):
    """The rows without a lobe, where the model is `a + kd·d` whatever `alpha` is.

    Their squared residual is a quadratic in `(a, kd)` per channel, kept exactly as
    its value, gradient and Hessian at the least-squares point `best`, each summed
    from per-pixel residuals (expanding `Σ(a + kd·d − y)²` would cancel).
    """

    sums: Array  # their `constant_sums`
    hessian: Array  # (2, 2): Σw·[1, d]ᵀ[1, d]
    best: Array  # (2, 3): (a, kd) per channel
    least: Array  # the squared residual at `best`
    gradient: Array  # (2, 3): Σw·[1, d]·r_c at `best`
    shift: Array  # (2,): Σw·[1, d]·(d' − d), d' from the other pixel sampling

    def squares(self, ambient: Array, diffuse: Array) -> Array:
        delta = jnp.stack([ambient, diffuse]) - self.best  # (2, 3)
        quadratic = jnp.sum(delta * (self.hessian @ delta))
        return self.least + 2 * jnp.sum(delta * self.gradient) + quadratic


def dark_part(pixels: Pixels, geometry: Geometry) -> Dark:
    lit = geometry.lit
    w, y = pixels.weight[lit:], pixels.target[:, lit:]
    d = geometry.lobe.cos_light[lit:]
    sums = constant_sums(w, y, d)
    hessian = jnp.array([[sums[0], sums[1]], [sums[1], sums[2]]])
    right = jnp.stack([sums[3:6], sums[6:9]])
    dtype = y.dtype
    best = jnp.linalg.solve(hessian + tiny(dtype) * jnp.eye(2, dtype=dtype), right)
    residual = [(best[0, c] + best[1, c] * d - y[c]) * w for c in range(3)]
    squared = residual[0] ** 2 + residual[1] ** 2 + residual[2] ** 2
    shift = (geometry.other_lobe.cos_light[lit:] - d) * w
    totals = pixel_sums([squared, *residual, *(d * r for r in residual), shift,
                         d * shift])
    gradient = jnp.stack([totals[1:4], totals[4:7]])
    return Dark(sums, hessian, best, totals[0], gradient, totals[7:9])


def nonlinear_count(free) -> int:
    return 1 + 2 * int(free.light)


def split(problem: Problem, params: Array):
    """`(log_alpha, light offset, free colours or None)` from the solver's vector."""
    offset = params[1:3] if problem.free.light else jnp.zeros(2, params.dtype)
    start = nonlinear_count(problem.free)
    colours = None if problem.separable else params[start:]
    return params[0], offset, colours


def light(problem: Problem, offset: Array) -> Vector:
    if not problem.free.light:
        return problem.light0
    return normalise(problem.light0 + offset @ problem.tangents)


def lobe_at(problem: Problem, offset: Array, other: bool = False) -> Lobe:
    """The lobe at a light offset, for the fit's pixel sampling or the other one;
    for a fixed light, the precomputed one."""
    if not problem.free.light:
        return problem.other_lobe if other else problem.lobe
    normal = problem.other_normal if other else problem.normal
    return lobe_for(normal, light(problem, offset), problem.model)


def colour_map(free, dtype):
    tie, fixed = free.colour_map()
    return jnp.asarray(tie, dtype), jnp.asarray(fixed, dtype)


def project(problem: Problem, gram: Array, cross: Array, nonnegative=True) -> Array:
    """The best non-negative nine colours for fixed bases, from the bases' Gram
    matrix `(3, 3)` and their products with the target `(3 bases, 3 channels)`.

    A ≤ 9×9 solve on the normal equations, then colours that come out negative are
    held at zero and the rest re-solved. The nine colours are ordered `(ambient rgb,
    diffuse rgb, specular rgb)`.
    """
    dtype = gram.dtype
    tie, fixed = colour_map(problem.free, dtype)
    normal_matrix = jnp.kron(gram, jnp.eye(3, dtype=dtype))  # (9, 9)
    fixed_colours = fixed * problem.init_colours
    if tie.shape[1] == 0:
        return fixed_colours
    rhs = cross.reshape(9) - normal_matrix @ fixed_colours
    a = tie.T @ normal_matrix @ tie
    b = tie.T @ rhs
    k = tie.shape[1]
    # Unit diagonal, so that a dark basis does not upset the solve.
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(a), tiny(dtype)))
    a = a * scale[:, None] * scale[None, :]
    b = b * scale
    eye = jnp.eye(k, dtype=dtype)
    z = jnp.linalg.solve(a + 1e-6 * eye, b)
    if nonnegative:
        # One active-set round: colours that came out negative are held at zero and
        # the rest re-solved. (Each solve adds to the compile time, so one round.)
        keep = z > 0
        a_active = jnp.where(keep[:, None] & keep[None, :], a, eye)
        z = jnp.linalg.solve(a_active + 1e-6 * eye, jnp.where(keep, b, 0))
    z = jnp.maximum(z, 0) * scale
    return tie @ z + fixed_colours


def pixel_sums(rows: list[Array]) -> Array:
    """Sums over the pixels of each row, one reduction per row: XLA fuses each row's
    products into its reduction. (Stacking the rows first costs a copy of them all;
    skinny matrix products over the pixels are slower still on the CPU.)"""
    return jnp.stack([jnp.sum(row) for row in rows])


def constant_sums(w: Array, y: Array, d: Array) -> Array:
    """The sums of the normal equations that do not involve `spec`: `Σw`, `Σwd`,
    `Σwd²`, `Σw·y_c` (3) and `Σwd·y_c` (3), for weights `w`, targets `y` (3, P) and
    diffuse basis `d`."""
    wd = w * d
    return pixel_sums([w, wd, wd * d, *(w * y[c] for c in range(3)),
                       *(wd * y[c] for c in range(3))])


class Features(eqx.Module):
    """The per-pixel bases that depend on the nonlinear parameters `θ` (`n` of them)
    and their derivatives."""

    spec: Array  # (L,) the specular basis on the lit rows
    d_spec: Array  # (n, L) ∂spec/∂θ
    diffuse: Array  # (L,) max(N·L, 0)
    d_diffuse: Array | None  # (n, L) ∂diffuse/∂θ; None for a fixed light


def features(problem: Problem, theta: Array, other: bool = False) -> Features:
    if not problem.free.light:
        lobe = problem.other_lobe if other else problem.lobe
        alpha = jnp.exp(theta[0])
        lobes = jnp.exp(alpha * lobe.log_cosine)
        spec = mean_samples(lobes)
        d_spec = alpha * mean_samples(lobe.log_cosine * lobes)
        return Features(spec, d_spec[None], lobe.cos_light[: spec.size], None)

    def at(t):
        lobe = lobe_at(problem, t[1:3], other)
        spec = mean_samples(jnp.exp(jnp.exp(t[0]) * lobe.log_cosine))
        return spec, lobe.cos_light

    (spec, diffuse), linear = jax.linearize(at, theta)
    d_spec, d_diffuse = jax.vmap(linear)(jnp.eye(theta.size, dtype=theta.dtype))
    return Features(spec, d_spec, diffuse, d_diffuse)


def derivative(f: Features, colours: Array) -> Array:
    """`D`: the derivative of the prediction along each of `θ`, `(n, 3, L)`."""
    ks, kd = colours[6:9], colours[3:6]
    d = ks[None, :, None] * f.d_spec[:, None, :]
    if f.d_diffuse is not None:
        d = d + kd[None, :, None] * f.d_diffuse[:, None, :]
    return d


class Evaluation(eqx.Module):
    """The fit's state at one value of the `n` nonlinear parameters, from two passes
    over the pixels: one for the colours, one for the residual and its derivatives
    (`D`, the derivative of the prediction along each parameter). `X` is the design
    matrix of the nine colours."""

    colours: Array  # (9,)
    features: Features
    squares: Array  # ‖r‖², r = prediction − target over the pixels used
    gram: Array  # (3, 3) the bases' Gram matrix
    d_r: Array  # (n,) Dᵀr
    d_d: Array  # (n, n) DᵀD
    x_d: Array  # (n, 9) XᵀD
    x_r: Array  # (9,) Xᵀr


def evaluate(problem: Problem, theta: Array, colours: Array | None = None
             ) -> Evaluation:
    """Colours by projection (unless given), then residual sums at nonlinear
    parameters `theta`."""
    data = problem.pixels
    n = theta.size
    f = features(problem, theta)
    s, d = f.spec, f.diffuse
    lit = s.size
    w, y = data.weight[:lit], data.target[:, :lit]
    if problem.constant_sums is None:
        const = constant_sums(w, y, d)
    else:
        const = problem.constant_sums
    ws = w * s
    fixed_light = f.d_diffuse is None
    rows = [ws, ws * d, ws * s, *(s * y[c] for c in range(3))]  # y is 0 where w is
    if fixed_light:
        # Only spec moves, so D = ks ⊗ ∂spec, and every product with D is a sum of
        # ∂spec against a basis or the target: all in the same pass.
        ds = f.d_spec[0]
        wds = w * ds
        rows += [wds, wds * d, wds * s, wds * ds]
    sums = pixel_sums(rows)
    gram = jnp.array([
        [const[0], const[1], sums[0]],
        [const[1], const[2], sums[1]],
        [sums[0], sums[1], sums[2]],
    ])
    cross = jnp.stack([const[3:6], const[6:9], sums[3:6]])  # (basis, channel)
    if colours is None:
        colours = project(problem, gram, cross)
    a, kd, ks = colours[0:3], colours[3:6], colours[6:9]
    residual = channel_residuals(colours, d, s, y, w)
    if fixed_light:
        # Dᵀr = Σ ∂spec·Σ_c ks_c·r_c, summed beside ‖r‖² (not expanded into sums of
        # the first pass, which would cancel near the solution).
        # The colours multiply the per-channel sums, not the rows: a per-image
        # scalar times a row makes XLA write the scalar out as a whole row.
        squared = residual[0] ** 2 + residual[1] ** 2 + residual[2] ** 2
        totals = pixel_sums([squared, *(ds * r for r in residual)])
        squares, d_r = totals[0], ks @ totals[1:]
        if problem.dark is not None:
            squares = squares + problem.dark.squares(a, kd)
        d_r = d_r[None]
        d_x = sums[6:9]  # ∂spec against the bases 1, d, spec
        d_d = (ks @ ks * sums[9]).reshape(1, 1)
        x_d = (d_x[:, None] * ks[None]).reshape(1, 9)
    else:
        residual = jnp.stack(residual)
        squares = jnp.sum(residual**2)
        big_d = derivative(f, colours) * w  # (n, 3, L)
        flat = big_d.reshape(n, -1)
        d_r = jnp.sum(flat * residual.reshape(1, -1), -1)
        d_d = jnp.sum(flat[:, None] * flat[None], -1)
        b = jnp.stack([jnp.ones_like(s), d, s])
        x_d = jnp.sum(b[None, :, None] * big_d[:, None], -1).reshape(n, 9)
    x_r = (gram @ colours.reshape(3, 3) - cross).reshape(9)
    return Evaluation(colours, f, squares, gram, d_r, d_d, x_d, x_r)


def channel_residuals(colours: Array, d: Array, s: Array, y: Array, w: Array
                      ) -> list[Array]:
    """The weighted residual of each channel, `(a + kd·d + ks·s − y)·w`, as three
    rows: written as one `(3, L)` array, XLA computes all three channels in the
    fusion of each channel's consumer, three times the work."""
    return [(colours[c] + colours[3 + c] * d + colours[6 + c] * s - y[c]) * w
            for c in range(3)]


def active_colours(problem: Problem, colours: Array):
    """`(tie, active)`: the free-colour map `(9, k)` and which free colours are off
    their bound (a colour held at zero takes no part in the projection)."""
    tie, _ = colour_map(problem.free, colours.dtype)
    return tie, jnp.max(tie * colours[:, None], axis=0) > 0


def reduced(problem: Problem, e: Evaluation):
    """`(Jᵀr, JᵀJ)` for Kaufman's Jacobian `J = (I − P)·D` of the projected residual:
    the colour directions are projected out of `D` with one small solve."""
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
    return value, jacobian


@jax.custom_jvp
def compact_residual(theta: Array, problem: Problem) -> Array:
    """The compact residual `r̃(θ)` (see the module's docstring); its derivative is
    taken with respect to `theta` only."""
    return _compact_and_jacobian(theta, problem)[0]


@compact_residual.defjvp
def _compact_residual_jvp(primals, tangents):
    theta, problem = primals
    theta_dot, _ = tangents
    value, jacobian = _compact_and_jacobian(theta, problem)
    return value, jacobian @ theta_dot


def compact_loss(theta: Array, problem: Problem) -> Array:
    return jnp.sum(compact_residual(theta, problem) ** 2)


def joint_residual(params: Array, problem: Problem) -> Array:
    """The full per-pixel residual with the colours among the solver's parameters."""
    log_alpha, offset, z = split(problem, params)
    tie, fixed = colour_map(problem.free, params.dtype)
    colours = tie @ z + fixed * problem.init_colours
    lobe = lobe_at(problem, offset)
    data = problem.pixels
    rows = data.weight.size
    spec = mean_samples(jnp.exp(jnp.exp(log_alpha) * lobe.log_cosine))
    b = jnp.stack([jnp.ones(rows, spec.dtype), lobe.cos_light,
                   jnp.pad(spec, (0, rows - spec.size))])  # no lobe past the lit rows
    return (colours.reshape(3, 3).T @ b - data.target) * data.weight


def joint_loss(params: Array, problem: Problem) -> Array:
    return jnp.sum(joint_residual(params, problem) ** 2)


def grid_losses(problem: Problem, rows: Array, log_alphas: Array) -> Array:
    """The projected loss at each exponent of a grid, over the pixels `rows`, from
    sums alone: one matrix product gives every grid point's normal equations."""
    data = problem.pixels
    w, y = data.weight[rows], data.target[:, rows]
    lobe = problem.lobe
    d = lobe.cos_light[rows]
    log_cosine = lobe.log_cosine[:, rows]
    alphas = jnp.exp(log_alphas)[None, :, None]
    spec = mean_samples(jnp.exp(alphas * log_cosine[:, None]))  # (G, P)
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


def _vertex(log_grid: Array, losses: Array) -> Array:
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
    """The solver's starting vector; `alpha` from a coarse grid unless given."""
    dtype = problem.pixels.target.dtype
    base = jnp.zeros(nonlinear_count(problem.free), dtype)
    if init_alpha is None:
        log_grid = jnp.log(jnp.asarray(grid, dtype))
        log_alpha = _vertex(log_grid, grid_losses(problem, rows, log_grid))
    else:
        log_alpha = jnp.log(jnp.asarray(init_alpha, dtype))
    params = base.at[0].set(log_alpha)
    if not problem.separable:
        colours = evaluate(problem, params).colours
        tie, _ = colour_map(problem.free, dtype)
        z = jnp.linalg.pinv(tie) @ colours
        params = jnp.concatenate([params, z])
    return params
