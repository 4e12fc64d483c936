"""Standard errors, the noise level and the `identifiable`, `converged` and
`adequate` flags at a solution. Their thresholds are defined here and nowhere else.

The solver's own success flag is not enough: optimistix reports success on an image
without a highlight, with `alpha` left where it started. Everything here comes from
one evaluation at the solution, one pass over the residual and one pass with another
pixel sampling (and, for a fit that only the robust error keeps from converging,
one pass with the geometry free).

**Noise.** The image's noise is measured on the residual, not on the image: second
differences of horizontally neighbouring residuals (3σ-clipped) cancel whatever
smooth misfit the model leaves, and the smooth shading and highlight with it, so
they see only what varies from pixel to pixel (sensor noise, film grain,
quantisation). `misfit` is the residual's rms over that noise, or over a thousandth
of the image's level where the noise is smaller (a noiseless render): near 1 when
the model explains the image.

**Uncertainty under misfit.** The classical standard error assumes white residuals.
A misfit (another reflectance model, a wrong sphere or light) is correlated over the
sphere, and then different parts of the sphere support different exponents. The
robust error is the cluster sandwich `H⁻¹ (Σ_g g_g g_gᵀ) H⁻¹` over square tiles of the
image (`g_g` the tile's share of the profiled gradient `Jᵀr`, `H` the profiled
Gauss-Newton matrix): equivalently the delete-one-tile jackknife of `log alpha`. With
white noise it agrees with the classical one; `alpha_stderr` is the larger of the two.

**Misfit of the geometry or of the lobe's shape.** The robust error is large under
two kinds of misfit that `converged` must tell apart. A wrong sphere or light makes
`alpha` hang on the geometry: not converged. A highlight of another shape (a
microfacet lobe fitted with Blinn) makes the tiles near the peak and on the tails
support different exponents, yet the best-fitting `alpha` is well determined. So a
fit that is precise by the classical error but not by the robust one asks which
misfit it is (`geometry_check`): one Gauss-Newton step with the sphere and the
light also free, and the part of the residual that step explains. The misfit is
the lobe's (or the diffuse term's), and precision is judged by the classical
error, when the step moves `alpha` by less than the precision asked and the
explained part accounts for at most half of the robust error (its own cluster
sandwich). The step alone misses a sphere moved sideways: that shifts the
highlight, which to first order leaves `alpha` where it is (the residual is odd
about the peak, `alpha`'s derivative even), but the tiles on either side then
support different exponents, which the sandwich of the explained part sees.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .._custom_types import Array
from .._vectors import tiny
from ..rendering import Material
from ..response import ASSUMED_MODE, FOUND_MODE, GIVEN_MODE
from ..verdict import Reason
from .evaluation import evaluate, features
from .geometry_check import geometry_explained
from .pixels import Tiles
from .problem import Problem, colour_map, light, nonlinear_count, split
from .projection import active_colours, reduced
from .resolution import Highlight, flanks_misfit, highlight, lower_bound, resolved_width
from .small_linalg import spd_solve
from .sums import blocked_sums, summed, tile_sums

# The largest change of log alpha with another pixel sampling. The estimate is one
# Gauss-Newton step, which falls short of the change on narrow highlights, hence a
# tolerance well below the precision asked of a converged fit.
SAMPLING_TOLERANCE = 0.025
# A found response (a blur read from the image, with its standard error): one
# standard error more blur must move log alpha by less than alpha's own relative
# standard error, or this, whichever is larger.
FOUND_SAMPLING_TOLERANCE = 0.01
STATIONARY = 1e-3  # the largest change of log alpha one more step may make
PRECISION = 0.05  # three standard errors of alpha within this fraction of it
IDENTIFIABLE_STDERR = 0.1  # alpha's standard error below this fraction of it
SHOULDER = 0.25  # the lobe must reach this on a used pixel
# The highlight's signal over all its pixels (`Highlight.norm`, a z-score of its
# brightness) over the residual's σ.
SIGNAL_OVER_NOISE = 5.0
SIGNAL_OVER_LEVEL = 1e-3  # the highlight's peak over the image's level
ADEQUATE_MISFIT = 1.5  # rms over the noise up to which the model explains the image
# The smallest noise the misfit is measured against, as a fraction of the image's
# level: the σ of an 8-bit file's rounding, and about what a sphere found from its
# outline (a few hundredths of a pixel off) lets a right model match.
RESOLUTION = 1e-3
# For a fit to be judged precise by the classical error (see the module's docstring),
# the largest share of alpha's robust error that the geometry may explain: a wrong
# sphere or light explains about all of it (a share near 1 or above); a long-tailed
# lobe over the right geometry leaves most of it unexplained, the geometry taking
# up only some of a diffuse term's misfit (a Fresnel-weighted diffuse makes the
# sphere look a little smaller). Halfway between the two.
GEOMETRY_SHARE = 0.5
# And the largest change of log alpha the step with the geometry free may make: no
# more than the precision a converged fit claims. A light 10° off that a broad
# lobe makes up for moves it by tens of percent.
GEOMETRY_STEP = PRECISION
_CLIP_ROUNDS = 4  # rounds of 3σ clipping of the squared second differences
_CLIPPED_GAUSSIAN = 0.97334  # E[x² | |x| < 3] for a unit Gaussian x


class Assessment(eqx.Module):
    """What the assessment says of a solution (the fields `FitResult` reports)."""

    material: Material
    stderr: Material
    light: Array
    rms: Array
    pixels: Array
    identifiable: Array
    reason: Reason  # converged where it is `Reason.converged`
    alpha_lower_bound: Array  # NaN unless the image does not resolve the highlight
    noise: Array
    misfit: Array
    adequate: Array


class _Fisher(eqx.Module):
    """The Gauss-Newton matrix in the full parameter space and what the classical
    standard errors come from."""

    jtj: Array  # (k, k)
    scale: Array  # (k,): 1/sqrt(diag(jtj)), for well-scaled solves
    inverse: Array  # (k, k): jtj's inverse
    sigma2: Array  # the residual variance per value
    free_se: Array  # (k,): the classical standard errors


def assess(problem: Problem, params, solver_result, at_solution=None,
           sampling_mode=0, robust=True, tiles: Tiles | None = None,
           geometry_check=False, blur=0.0, bound=True) -> Assessment:
    """The standard errors, noise, misfit and flags at the solution `params`.

    `at_solution` is the `Evaluation` at `params` without its features (a solver's
    `aux`), or None to evaluate it here. `sampling_mode`: how the pixel response
    is known (`PixelResponse.mode`): given, so `alpha` cannot hang on it; found
    with an uncertain blur, so `alpha` must hold across one standard error of it;
    or assumed. `robust`: also the cluster sandwich error (else the classical alone),
    over the image tiles `tiles` (`Geometry.tiles`). `geometry_check`: a fit that
    only the robust error keeps from converging asks whether its misfit is the
    geometry's (`geometry_check`; exact for the orthographic camera and a
    directional light, the geometry it moves). `blur`: the response's σ (px),
    which with the pixel sets the narrowest highlight the image resolves (see
    `resolution`); a narrower one makes alpha not identifiable. Where a highlight
    is seen but alpha is not identifiable, with `bound` its lower bound is found
    (else it is `inf` there, for the caller to find).
    """
    dtype = params.dtype
    free = problem.free
    pixels = jnp.sum(problem.pixels.weight)
    n = nonlinear_count(free)
    log_alpha, offset, z = split(problem, params)
    tie, fixed = colour_map(problem, dtype)  # (9, n_colour)
    given = None if z is None else tie @ z + fixed * problem.init_colours
    if at_solution is None:
        e = evaluate(problem, params[:n], given)
        f = e.features
    else:
        e, f = at_solution, features(problem, params[:n])
    colours = e.colours
    fisher = _fisher(e, tie, problem.colours.used, pixels)
    alpha = jnp.exp(log_alpha)
    residual = _residual_rows(problem, colours, f)
    if robust:
        theta_cov, free_cov = _robust_variance(problem, e, f, colours, residual, tiles,
                                               fisher, tie)
        robust_var = theta_cov[0, 0]
    else:
        robust_var, free_cov = jnp.zeros((), dtype), None
    alpha_se = alpha * jnp.sqrt(jnp.maximum(fisher.free_se[0] ** 2, robust_var))
    noise = _noise(problem, colours, f)
    lobe = highlight(problem, params[:n], colours, residual)
    # The highlight stands out of the noise (whatever its width).
    seen = _seen(problem, colours, fisher.sigma2, lobe)
    identifiable = _identifiable(lobe, seen, alpha, alpha_se)
    rms = jnp.sqrt(e.squares / jnp.maximum(3 * pixels, 1))
    noise_floor = jnp.maximum(noise, RESOLUTION * problem.pixels.level + tiny(dtype))
    misfit = rms / noise_floor
    # A highlight narrower than the response, or its core clipped where the lobe
    # does not explain the flanks that are left (their shape is then the lamp's):
    # the image tells alpha only a bound.
    width = resolved_width(blur, sampling_mode != ASSUMED_MODE)
    unresolved = seen & ((lobe.half_width < width)
                         | (lobe.core_clipped & flanks_misfit(lobe, noise_floor)))
    identifiable = identifiable & ~unresolved
    # Where a highlight is seen but alpha is not identifiable, the image still
    # bounds it from below.
    bounded = seen & ~identifiable
    widened = fisher.sigma2 * jnp.maximum(
        1.0, robust_var / jnp.maximum(fisher.free_se[0] ** 2, tiny(dtype)))
    if bound:
        alpha_bound = jax.lax.cond(
            bounded,
            lambda: lower_bound(problem, params[:n], e.squares, widened),
            lambda: jnp.full((), jnp.nan, dtype))
    else:
        alpha_bound = jnp.where(bounded, jnp.inf, jnp.nan).astype(dtype)
    known = sampling_mode == GIVEN_MODE
    tolerance = jnp.where(
        sampling_mode == FOUND_MODE,
        jnp.maximum(alpha_se / alpha, FOUND_SAMPLING_TOLERANCE), SAMPLING_TOLERANCE)
    stationary, resolved = _stationary_and_resolved(problem, e, f, params[:n], tie,
                                                    fisher, known, tolerance)
    solved = (solver_result == optx.RESULTS.successful) & jnp.all(
        jnp.isfinite(colours)) & jnp.isfinite(log_alpha)
    precision = _precision(problem)
    precise = 3 * alpha_se <= precision * alpha
    if robust and geometry_check:
        # Only a fit that the robust error alone keeps from converging asks whether
        # its misfit is the geometry's (the check costs a pass over the pixels).
        asks = (solved & stationary & identifiable & resolved & ~precise
                & (3 * fisher.free_se[0] <= precision))
        robust_se = jnp.sqrt(jnp.maximum(robust_var, 0))
        lobe_misfit = asks & _only_if(asks, lambda: _lobe_misfit(
            problem, e, f, params[:n], colours, robust_se, tiles))
        precise = precise | lobe_misfit
    reason = _reason(identifiable, solved, stationary, resolved, precise)
    colour_var = jnp.diag(tie @ fisher.inverse[n:, n:] @ tie.T) * fisher.sigma2
    if free_cov is not None:
        # The larger of the classical and the tile sandwich variance, as alpha's.
        colour_var = jnp.maximum(colour_var, jnp.diag(tie @ free_cov[n:, n:] @ tie.T))
    colour_se = jnp.sqrt(jnp.maximum(colour_var, 0))
    colour_se = jnp.where(jnp.any(tie != 0, axis=1), colour_se, jnp.nan)
    return Assessment(
        material=Material(alpha, colours[6:9], colours[3:6], colours[0:3]),
        stderr=Material(alpha_se, colour_se[6:9], colour_se[3:6], colour_se[0:3]),
        light=light(problem, offset), rms=rms, pixels=pixels,
        identifiable=identifiable, reason=reason, alpha_lower_bound=alpha_bound,
        noise=noise, misfit=misfit,
        adequate=misfit <= ADEQUATE_MISFIT)


def lower_bound_at(problem: Problem, theta: Array, alpha_stderr: Array) -> Array:
    """`assess`'s bound on alpha at the nonlinear solution `theta` of a separable
    fit whose alpha has the standard error `alpha_stderr` (the larger of the
    classical and the robust one): the loss's rise is judged against the residual
    variance widened by their ratio, which the classical error's share of the
    Gauss-Newton matrix gives back (`(se/alpha)² / (JᵀJ)⁻¹₀₀`), so that no pass
    for the robust error is needed."""
    e, fisher = _evaluated(problem, theta)
    relative = alpha_stderr / jnp.exp(theta[0])
    widened = jnp.maximum(relative**2 / jnp.maximum(fisher.inverse[0, 0],
                                                    tiny(theta.dtype)),
                          fisher.sigma2)
    return lower_bound(problem, theta, e.squares, widened)


def misfit_is_the_lobes_at(problem: Problem, theta: Array, alpha_stderr: Array,
                           tiles: Tiles) -> Array:
    """`assess`'s geometry check at the nonlinear solution `theta` of a separable
    fit that only its precision kept from converging (`Reason.imprecise`: every
    other check passed): whether it converges, precise by the classical error and
    its misfit not the geometry's. Its robust error is then the one it reports,
    `alpha_stderr` (the larger of the two), so no pass for it is needed."""
    e, fisher = _evaluated(problem, theta)
    robust_se = alpha_stderr / jnp.exp(theta[0])
    classical = 3 * fisher.free_se[0] <= _precision(problem)
    return classical & _lobe_misfit(problem, e, e.features, theta, e.colours,
                                    robust_se, tiles)


def _evaluated(problem: Problem, theta: Array):
    """The evaluation at a separable fit's nonlinear solution `theta` (colours
    projected) and its Gauss-Newton matrix (`_Fisher`)."""
    e = evaluate(problem, theta)
    tie, _ = colour_map(problem, theta.dtype)
    return e, _fisher(e, tie, problem.colours.used, jnp.sum(problem.pixels.weight))


def _precision(problem: Problem):
    """The relative precision a converged fit claims of the parameter reported: a
    microfacet roughness m = alpha^(-1/2) has half alpha's relative error."""
    return PRECISION * (2.0 if problem.lobe.kind == "microfacet" else 1.0)


def _fisher(e, tie, used, pixels) -> _Fisher:
    """The Gauss-Newton matrix `JᵀJ` in the full parameter space (log alpha, the
    light offsets, the free colours), whatever the solver saw: its colour block is
    the bases' Gram matrix, and only the ≤ 3 nonlinear directions need
    derivatives; its inverse and the classical standard errors. Colour columns
    not in `used` get a unit diagonal and count for nothing."""
    dtype = e.gram.dtype
    n = e.d_r.size
    kron = jnp.kron(e.gram, jnp.eye(3, dtype=dtype))
    jtj = jnp.block([[e.d_d, e.x_d @ tie], [tie.T @ e.x_d.T, tie.T @ kron @ tie]])
    eye = jnp.eye(jtj.shape[0], dtype=dtype)
    keep = jnp.concatenate([jnp.ones(n, bool), used])
    jtj = jnp.where(keep[:, None] & keep[None, :], jtj, eye)
    k = n + jnp.sum(used)
    sigma2 = e.squares / jnp.maximum(3 * pixels - k, 1)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(jtj), tiny(dtype)))
    inverse = jnp.linalg.solve(jtj * scale[:, None] * scale + 1e-7 * eye, eye)
    inverse = inverse * scale[:, None] * scale
    free_se = jnp.sqrt(jnp.maximum(jnp.diag(inverse) * sigma2, 0))
    return _Fisher(jtj, scale, inverse, sigma2, free_se)


def _identifiable(lobe: Highlight, seen, alpha, alpha_se):
    """The highlight's shoulder is seen (`Highlight.reach`), it stands out of the
    noise (`seen`, from `_seen`), and alpha's standard error is small."""
    return (lobe.reach >= SHOULDER) & seen & (alpha_se < IDENTIFIABLE_STDERR * alpha)


def _seen(problem: Problem, colours, sigma2, lobe: Highlight):
    """The highlight stands above the noise over its pixels (`Highlight.norm`) and
    its peak above the image's level (whatever its width)."""
    specular = jnp.max(colours[6:9])
    return ((specular * lobe.norm > SIGNAL_OVER_NOISE * jnp.sqrt(sigma2))
            & (specular * lobe.peak > SIGNAL_OVER_LEVEL * problem.pixels.level))


def _stationary_and_resolved(problem: Problem, e, f, theta, tie, fisher: _Fisher,
                             sampling_known, tolerance):
    """Two Gauss-Newton steps, from one solve; colours held at their bound (zero)
    stay there, so they are left out of both.

    - Stationary: a step on the residual would move log alpha by < 1e-3.
    - Resolved: claiming convergence claims alpha, so it must not hang on the pixel
      sampling: a step towards another sampling of each pixel
      (`PixelResponse.other`: 2×2 for pixel centres, else half as many samples
      per side; for a blur found from the image, one standard error more blur)
      moves it by less than `tolerance` (2.5 %; for a found blur, alpha's own
      relative standard error or 1 %). A highlight only a few pixels wide fails
      this, as its alpha depends on how the image averaged its pixels (see
      `supersample`). A given response (`sampling_known`) passes.
    """
    dtype = theta.dtype
    n = theta.size
    colours = e.colours
    w = problem.pixels.weight[: f.spec.size]  # the lit rows
    other = features(problem, theta, other=True)
    # Per channel the shift is kd_c·shift_d + ks_c·shift_s.
    shift = ((other.diffuse - f.diffuse) * w, (other.spec - f.spec) * w)
    dark_shift = jnp.zeros(9, dtype)
    if problem.dark is not None:  # only the diffuse basis changes on the dark rows
        dark_shift = jnp.concatenate([problem.dark.shift[:, None] * colours[3:6],
                                      jnp.zeros((1, 3), dtype)]).reshape(9)
    _, active = active_colours(problem, colours)
    keep = jnp.concatenate([jnp.ones(n, bool), active])
    eye = jnp.eye(keep.size, dtype=dtype)
    scale = fisher.scale
    bounded = jnp.where(keep[:, None] & keep[None, :],
                        fisher.jtj * scale[:, None] * scale, eye)
    gradient = jnp.concatenate([e.d_r, tie.T @ e.x_r])
    shifted = _transpose_jacobian(problem, f, colours, tie, shift, dark_shift)
    gradients = jnp.stack([gradient, shifted], 1)
    steps = scale[:, None] * jnp.linalg.solve(
        bounded + 1e-7 * eye, jnp.where(keep[:, None], gradients * scale[:, None], 0)
    )
    stationary = jnp.abs(steps[0, 0]) < STATIONARY
    resolved = sampling_known | (jnp.abs(steps[0, 1]) < tolerance)
    return stationary, resolved


def _transpose_jacobian(problem: Problem, f, colours, tie, base, dark_x_r):
    """`Jᵀ r` in the free parameters, where on the lit rows channel `c` of `r` is
    `kd_c·base[0] + ks_c·base[1]` (weighted rows), and `Xᵀr` on the dark rows.

    Every sum is of a basis or derivative against one of the two base rows; the
    colours combine the sums. (A colour times a row would make XLA write it out as
    a whole row, and per channel every sum would be done three times.)
    """
    n = nonlinear_count(problem.free)
    kd, ks = colours[3:6], colours[6:9]
    against = [*f.d_spec]  # rows x, for Σ x·r_c
    if f.d_diffuse is not None:
        against += [*f.d_diffuse]
    against += [jnp.ones_like(f.spec), f.diffuse, f.spec]
    # One pass for all of them (the lit rows are padded to a multiple of 256).
    sums = blocked_sums([x * b for x in against for b in base]).reshape(-1, 2)
    per_channel = kd * sums[:, :1] + ks * sums[:, 1:]  # (rows x, 3)
    d_r = per_channel[:n] @ ks
    if f.d_diffuse is not None:
        d_r = d_r + per_channel[n: 2 * n] @ kd
    basis = per_channel[-3:].reshape(9)  # bases 1, d, spec; channels in each
    return jnp.concatenate([d_r, tie.T @ (basis + dark_x_r)])


def _reason(identifiable, solved, stationary, resolved, precise) -> Reason:
    """The first check that fails, in `Reason`'s order, or `converged`."""
    reason = Reason.where(precise, Reason.converged, Reason.imprecise)
    reason = Reason.where(resolved, reason, Reason.sampling_dependent)
    reason = Reason.where(stationary, reason, Reason.not_stationary)
    reason = Reason.where(solved, reason, Reason.solver_failed)
    return Reason.where(identifiable, reason, Reason.not_identifiable)


def _only_if(asks, compute):
    """`compute()` (a boolean) where `asks`, else False. (`fit_batch` leaves the
    check out of its vmapped program, where both branches would run, and fits
    the images that ask one by one.)"""
    return jax.lax.cond(asks, compute, lambda: jnp.zeros_like(asks))


def _lobe_misfit(problem: Problem, e, f, theta, colours, robust_se, tiles):
    """Whether the misfit behind the robust error `robust_se` of `log alpha` is
    not the geometry's: the step with the sphere and light free moves `log alpha`
    by less than `GEOMETRY_STEP`, and the residual it explains gives `log alpha` a
    cluster sandwich error of at most `GEOMETRY_SHARE` of `robust_se`."""
    step, explained = geometry_explained(problem, theta, colours)
    return ((jnp.abs(step[0]) < GEOMETRY_STEP)
            & (_geometry_stderr(problem, e, f, colours, explained, tiles)
               <= GEOMETRY_SHARE * robust_se))


def _geometry_stderr(problem: Problem, e, f, colours, explained, tiles):
    """The cluster sandwich standard error of `log alpha` from the `explained` part
    of the residual (per channel, as `_residual_rows` gives the whole)."""
    variance = _robust_variance(problem, e, f, colours, explained, tiles)[0][0, 0]
    return jnp.sqrt(jnp.maximum(variance, 0))


def _residual_rows(problem: Problem, colours, f) -> list:
    """The weighted residual `(a + kd·d + ks·s − y)·w` of every row, per channel
    (the rows past the lit ones have no lobe)."""
    data = problem.pixels
    rows = data.weight.size
    spec = jnp.pad(f.spec, (0, rows - f.spec.size))
    d = problem.lobe.cos_light if f.diffuse.size < rows else f.diffuse
    return [(colours[c] + colours[3 + c] * d + colours[6 + c] * spec
             - data.target[c]) * data.weight for c in range(3)]


def _robust_variance(problem: Problem, e, f, colours, residual, tiles: Tiles,
                     fisher: _Fisher | None = None, tie=None):
    """The cluster sandwich covariance of the nonlinear parameters `(n, n)`, and
    with `fisher` and the colour map `tie` also that of the full parameter vector
    `(n + k, n + k)` (log alpha, the light offsets, the free colours), else None.

    Per row, `u = Σ_c r_c·(D_c − X β_c)`: the residual against Kaufman's Jacobian,
    the derivative `D` with its projection on the colour bases `X` (per channel,
    on the bases in use) taken out. Summed per tile, centred, outer products summed.
    The small systems are unrolled (`spd_solve`), as LAPACK calls cost more.

    The full one needs the tiles' colour gradients `b = Σ r_c·X_c` too (nine more
    running sums); with them the tiles' full gradient is `(u + β·b, Tᵀb)`, and
    the sandwich is `(JᵀJ)⁻¹ (Σ_g s_g s_gᵀ) (JᵀJ)⁻¹` with the full Gauss-Newton
    matrix whose inverse the classical errors use.
    """
    dtype = colours.dtype
    data = problem.pixels
    rows = data.weight.size
    n = e.d_r.size
    pad = rows - f.spec.size
    spec = jnp.pad(f.spec, (0, pad))
    d_spec = jnp.pad(f.d_spec, ((0, 0), (0, pad)))
    d = problem.lobe.cos_light if pad else f.diffuse
    free_bases = problem.colours.free_bases
    active = (colours.reshape(3, 3) > 0) & free_bases[:, None]  # (basis, channel)
    right = e.x_d.reshape(n, 3, 3).transpose(1, 0, 2)  # (basis, n, channel)
    eye = jnp.eye(3, dtype=dtype)[:, :, None]
    gram = jnp.where(active[:, None] & active[None, :], e.gram[:, :, None], eye)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diagonal(gram).T, tiny(dtype)))  # (b, c)
    scaled = gram * scale[:, None] * scale[None, :] + 1e-7 * eye
    beta = scale[:, None] * spd_solve(
        scaled, jnp.where(active[:, None], right, 0) * scale[:, None])
    beta = beta.transpose(2, 0, 1)  # (channel, basis, n)
    u = []
    for k in range(n):
        total = 0
        for c in range(3):
            jac = colours[6 + c] * d_spec[k]
            if f.d_diffuse is not None:
                jac = jac + colours[3 + c] * f.d_diffuse[k]
            jac = jac - beta[c, 0, k] - beta[c, 1, k] * d - beta[c, 2, k] * spec
            total = total + residual[c] * jac
        u.append(total)
    # The colour gradients' rows, in the nine colours' order (basis, channel).
    colour_rows = [] if fisher is None else [
        residual[c] if x is None else residual[c] * x
        for x in (None, d, spec) for c in range(3)]
    sums = tile_sums([*u, data.weight, *colour_rows], tiles.starts, tiles.ends)
    g, used = sums[:n].T, sums[n] > 0  # (tiles, n), (tiles,)
    count = jnp.sum(used)
    correction = count / jnp.maximum(count - 1, 1)

    def centred(x):
        mean = jnp.sum(jnp.where(used[:, None], x, 0), 0) / jnp.maximum(count, 1)
        return jnp.where(used[:, None], x - mean, 0)

    gc = centred(g)
    meat = gc.T @ gc * correction
    _, matrix = reduced(problem, e)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(matrix), tiny(dtype)))
    eye = jnp.eye(n, dtype=dtype)
    inverse = spd_solve(matrix * scale[:, None] * scale + 1e-7 * eye, eye)
    inverse = inverse * scale[:, None] * scale
    theta_cov = inverse @ meat @ inverse
    if fisher is None:
        return theta_cov, None
    b = sums[n + 1:].T  # (tiles, 9)
    # β·b: beta is (channel, basis, n), b's columns (basis, channel).
    raw = g + jnp.einsum("cbk,tbc->tk", beta, b.reshape(-1, 3, 3))
    keep = jnp.concatenate([jnp.ones(n, bool), problem.colours.used])
    s = centred(jnp.where(keep, jnp.concatenate([raw, b @ tie], 1), 0))
    full = fisher.inverse @ (s.T @ s * correction) @ fisher.inverse
    return theta_cov, full


def _noise(problem: Problem, colours, f) -> jnp.ndarray:
    """The residual's pixel-to-pixel σ: the 3σ-clipped mean square of its horizontal
    second differences `r[j−1] − 2r[j] + r[j+1]` (variance 6σ² for white noise).

    The ambient colour cancels, so per channel the second difference is
    `kd_c·Δ²d + ks_c·Δ²s − Δ²y_c`, from the bases and the target at the triples'
    rows alone: no residual of the rows to difference (whose near-equal values
    would cancel to float32's rounding of the image's level)."""
    data = problem.pixels
    rows = problem.triples  # (3, T): left, centre, right
    lit = f.spec.size
    d = (problem.lobe.cos_light if f.diffuse.size < data.weight.size
         else f.diffuse)
    spec = jnp.where(rows < lit, f.spec[jnp.minimum(rows, lit - 1)], 0)
    bases = [d[rows], spec, *(data.target[c][rows] for c in range(3))]
    # As a reduction over the triples, `x[0] − 2·x[1] + x[2]` in that order, and
    # how many of each triple's pixels are used: its results are written out, so
    # each row is gathered once (XLA would fuse a plain expression into each of
    # its uses, gathering every row again for each).
    step = jnp.array([1.0, -2.0, 1.0], d.dtype)[:, None]
    *second, used = summed([x * step for x in bases]
                           + [(data.weight[rows] > 0).astype(jnp.int32)], 0)
    second = jnp.stack(second)  # (5, T)
    valid = used == 3
    squares = jnp.concatenate([
        jnp.where(valid, (colours[3 + c] * second[0] + colours[6 + c] * second[1]
                          - second[2 + c]) ** 2, jnp.inf) for c in range(3)])
    finite = jnp.isfinite(squares)
    squares = jnp.where(finite, squares, 0)
    # Sigma clipping at 3σ, a few rounds, instead of a trimmed mean: a sort of a
    # few thousand values costs XLA on the CPU more than the rest of the fit.
    mean = _kept_mean(squares, finite)
    for _ in range(_CLIP_ROUNDS):
        mean = _kept_mean(squares, finite & (squares <= 9 * mean)) / _CLIPPED_GAUSSIAN
    return jnp.sqrt(mean / 6)


def _kept_mean(squares, kept):
    """The mean of `squares` where `kept`, from one pass (sum and count together)."""
    zero = jnp.zeros((), squares.dtype)
    total, count = jax.lax.reduce(
        (jnp.where(kept, squares, 0), kept.astype(squares.dtype)), (zero, zero),
        lambda x, y: (x[0] + y[0], x[1] + y[1]), (0,))
    return total / jnp.maximum(count, 1)
