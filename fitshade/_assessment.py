"""Standard errors and the `identifiable` and `converged` flags at a solution.

The solver's own success flag is not enough: optimistix reports success on an image
without a highlight, with `alpha` left where it started. Everything here comes from
one evaluation at the solution and one pass with another pixel sampling.
"""

import jax.numpy as jnp
import optimistix as optx

from ._projection import (
    Problem,
    active_colours,
    colour_map,
    evaluate,
    features,
    light,
    nonlinear_count,
    pixel_sums,
    split,
)
from ._vectors import tiny
from .rendering import Material

# The largest change of log alpha with another pixel sampling. The estimate is one
# Gauss-Newton step, which falls short of the change on narrow highlights: at 4 %
# a few noisy 64×64 fits at alpha ~130 passed off by 5-7 %; at 2.5 % none do.
SAMPLING_TOLERANCE = 0.025


def assess(problem: Problem, params, solver_result, at_solution=None):
    """`(material, stderr, light, rms, pixels, identifiable, converged)`.

    `at_solution` is the `Evaluation` at `params` without its features (a solver's
    `aux`), or None to evaluate it here.

    The Gauss-Newton matrix `JᵀJ` is assembled in the full parameter space (log alpha,
    the light offsets, the free colours), whatever the solver saw: its colour block is
    the bases' Gram matrix, and only the ≤ 3 nonlinear directions need derivatives.
    """
    dtype = params.dtype
    free = problem.free
    pixels = jnp.sum(problem.pixels.weight)
    n = nonlinear_count(free)
    log_alpha, offset, z = split(problem, params)
    tie, fixed = colour_map(free, dtype)  # (9, n_colour)
    given = None if z is None else tie @ z + fixed * problem.init_colours
    if at_solution is None:
        e = evaluate(problem, params[:n], given)
        f = e.features
    else:
        e, f = at_solution, features(problem, params[:n])
    colours = e.colours
    kron = jnp.kron(e.gram, jnp.eye(3, dtype=dtype))
    jtj = jnp.block([[e.d_d, e.x_d @ tie], [tie.T @ e.x_d.T, tie.T @ kron @ tie]])

    w = problem.pixels.weight[: f.spec.size]  # the lit rows

    def transpose_jacobian(base, dark_x_r):
        """`Jᵀ r` in the free parameters, where on the lit rows channel `c` of `r` is
        `kd_c·base[0] + ks_c·base[1]` (weighted rows), and `Xᵀr` on the dark rows.

        Every sum is of a basis or derivative against one of the two base rows; the
        colours combine the sums. (A colour times a row would make XLA write it
        out as a whole row, and per channel every sum would be done three times.)
        """
        kd, ks = colours[3:6], colours[6:9]
        against = [*f.d_spec]  # rows x, for Σ x·r_c
        if f.d_diffuse is not None:
            against += [*f.d_diffuse]
        against += [jnp.ones_like(f.spec), f.diffuse, f.spec]
        sums = pixel_sums([x * b for x in against for b in base]).reshape(-1, 2)
        per_channel = kd * sums[:, :1] + ks * sums[:, 1:]  # (rows x, 3)
        d_r = per_channel[:n] @ ks
        if f.d_diffuse is not None:
            d_r = d_r + per_channel[n: 2 * n] @ kd
        basis = per_channel[-3:].reshape(9)  # bases 1, d, spec; channels in each
        return jnp.concatenate([d_r, tie.T @ (basis + dark_x_r)])

    k = jtj.shape[0]
    count = 3 * pixels
    sigma2 = e.squares / jnp.maximum(count - k, 1)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(jtj), tiny(dtype)))
    eye = jnp.eye(k, dtype=dtype)
    inverse = jnp.linalg.solve(jtj * scale[:, None] * scale + 1e-7 * eye, eye)
    inverse = inverse * scale[:, None] * scale
    free_se = jnp.sqrt(jnp.maximum(jnp.diag(inverse) * sigma2, 0))
    alpha = jnp.exp(log_alpha)
    alpha_se = alpha * free_se[0]
    colour_cov = tie @ inverse[n:, n:] @ tie.T * sigma2
    colour_se = jnp.sqrt(jnp.maximum(jnp.diag(colour_cov), 0))
    colour_se = jnp.where(jnp.any(tie != 0, axis=1), colour_se, jnp.nan)

    # Identifiable: the highlight's shoulder is seen, its signal stands above the
    # noise and the image's own level, and alpha's standard error is small.
    spec_peak = jnp.max(jnp.where(w > 0, f.spec, 0))
    signal = jnp.max(colours[6:9]) * spec_peak
    level = problem.pixels.level
    identifiable = (
        (spec_peak >= 0.25)
        & (signal > 5 * jnp.sqrt(sigma2))
        & (signal > 1e-3 * level)
        & (alpha_se < 0.1 * alpha)
    )
    # Two Gauss-Newton steps, from one solve. Colours held at their bound (zero)
    # stay there, so they are left out of both.
    # - Stationary: a step on the residual would move log alpha by < 1e-3.
    # - Claiming convergence claims alpha, so it must not hang on the pixel sampling:
    #   a step towards another sampling of each pixel (2×2 for pixel centres, else
    #   half as many samples per side) moves it by < 2.5 %. A highlight only a few
    #   pixels wide fails this, as its alpha depends on how the image averaged its
    #   pixels (see `supersample`).
    other = features(problem, params[:n], other=True)
    # Per channel the shift is kd_c·shift_d + ks_c·shift_s.
    shift = ((other.diffuse - f.diffuse) * w, (other.spec - f.spec) * w)
    dark_shift = jnp.zeros(9, dtype)
    if problem.dark is not None:  # only the diffuse basis changes on the dark rows
        dark_shift = jnp.concatenate([problem.dark.shift[:, None] * colours[3:6],
                                      jnp.zeros((1, 3), dtype)]).reshape(9)
    _, active = active_colours(problem, colours)
    keep = jnp.concatenate([jnp.ones(n, bool), active])
    bounded = jnp.where(keep[:, None] & keep[None, :], jtj * scale[:, None] * scale,
                        eye)
    gradient = jnp.concatenate([e.d_r, tie.T @ e.x_r])
    gradients = jnp.stack([gradient, transpose_jacobian(shift, dark_shift)], 1)
    steps = scale[:, None] * jnp.linalg.solve(
        bounded + 1e-7 * eye, jnp.where(keep[:, None], gradients * scale[:, None], 0)
    )
    stationary = jnp.abs(steps[0, 0]) < 1e-3
    resolved = jnp.abs(steps[0, 1]) < SAMPLING_TOLERANCE
    precise = 3 * alpha_se <= 0.05 * alpha
    finite = jnp.all(jnp.isfinite(colours)) & jnp.isfinite(log_alpha)
    converged = (solver_result == optx.RESULTS.successful) & finite & stationary
    converged = converged & identifiable & precise & resolved
    material = Material(alpha, colours[6:9], colours[3:6], colours[0:3])
    stderr = Material(alpha_se, colour_se[6:9], colour_se[3:6], colour_se[0:3])
    rms = jnp.sqrt(e.squares / jnp.maximum(count, 1))
    return (material, stderr, light(problem, offset), rms, pixels, identifiable,
            converged)
