"""Whether the image resolves the fitted highlight, and what it says of alpha when
it does not.

A highlight narrower than the pixel response (the pixel itself, or the lens's
blur) reaches the image as the response's own shape: a narrower lobe with a
higher peak looks the same once averaged, so the image no longer tells `alpha`,
and what decides the fitted value is whatever the model leaves out (the lamp's
size, the blur's true shape, clipping). `alpha` is then not identifiable, and the
honest statement is a bound: the smallest `alpha` the image does not rule out.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from .._custom_types import Array
from .._vectors import mean_samples
from .evaluation import evaluate
from .pixels import lobe_of
from .problem import Problem, lobe_at, split
from .sums import blocked_pass

# The half-width (at half maximum, px) of a highlight the response resolves: the
# blur's (a Gaussian's half-width is 1.1774 σ), and where the sampling is assumed
# a pixel's too. (A known sampling without blur, a render's, is modelled exactly:
# there a highlight of a fraction of a pixel still tells alpha.)
LEAST_HALF_WIDTH = 1.0
_GAUSSIAN_HALF_WIDTH = math.sqrt(2 * math.log(2.0))
# The share of the highlight's core (where it is above half its peak) that may be
# clipped: above it the image shows only the highlight's flanks, where a real
# lamp's size and the lens's flare, not the lobe, set the shape. (A core clipped
# over 60 % still tells alpha of a lobe fitted to its flanks.)
CLIPPED_CORE = 0.9
# Where the core is clipped, the flanks left (the unclipped pixels where the lobe
# is above `FLANK` of its peak) must show the lobe's shape: their residual's rms
# over the highlight's there may be at most `FLANK_MISFIT` (a lobe of another
# model over another diffuse, a render's, leaves ~2 %; a lamp's disk and the
# lens's flare, a photo's, 40-100 %), or at most the noise.
FLANK = 0.1
FLANK_MISFIT = 0.15
# The bound's scan: log alpha below the solution in steps of a quarter octave, over
# a factor of 2^6.
_SCAN_STEPS = 24
_SCAN_STEP = math.log(2.0) / 4
BOUND_SIGMAS = 3.0  # the bound rules out what is this many standard errors away


class Highlight(eqx.Module):
    """What the assessment asks of the fitted lobe on the pixels the image
    measures (`highlight`)."""

    peak: Array  # the pixel-averaged lobe's largest value there
    # `√Σ spec²` there: times the specular colour, the highlight's signal over all
    # its pixels (a lobe spread over many pixels stands out of the noise with a
    # peak that one pixel's noise hides; for a highlight of one pixel it is the
    # peak)
    norm: Array
    # The peak as a share of the lobe's own: for Phong and Blinn that is 1; a
    # microfacet lobe's (its scale set by Fresnel and the distribution's
    # normalisation) is taken as its largest value on the sphere's interior.
    reach: Array
    half_width: Array  # at half maximum, px (see `highlight`)
    core_clipped: Array  # more than `CLIPPED_CORE` of the core is clipped
    flank_misfit: Array  # Σ r² of the weighted residual over the unclipped flanks
    flank_signal: Array  # Σ (ks_c·spec·w)² of the highlight there
    flank_count: Array  # how many pixels the flanks are


def highlight(problem: Problem, theta: Array, colours: Array, residual) -> Highlight:
    """The fitted lobe at `theta` on the measured pixels: those used, and the
    clipped ones left out (a clipped pixel still shows the highlight reaching it),
    from two passes over the lit rows (the second measures against the peak).

    - The half-width at half maximum in pixels is `√(A/π)` for `A` the image area
      where the point-sampled lobe exceeds half its peak (1): the count of
      sub-samples there over the samples per pixel, which holds for any sampling
      whose samples cover the image evenly (a `K×K` grid, or one spread by a
      blur).
    - The core is where the pixel-averaged lobe is above half its peak; the share
      of it at the file's top code decides `core_clipped`.
    - The flanks are the unclipped pixels where the lobe is above `FLANK` of its
      peak; `residual` (per channel, as `assessment._residual_rows` gives it) is
      summed there for `flanks_misfit`.
    """
    _, offset, _ = split(problem, theta)
    lobe = lobe_at(problem, offset)
    alpha = jnp.exp(theta[0])
    # The pixel-averaged lobe, unmasked (the fit's own lobe is 0 on rows left out).
    spec = mean_samples(lobe_of(alpha, lobe))
    rows = spec.size
    data = problem.pixels
    clipped = data.clipped[:rows]
    measured = (data.weight[:rows] > 0) | clipped
    # Where the lobe's shape factor is 1/2: exp(alpha·log_cosine) = 1/2 (Phong,
    # Blinn, Beckmann), or GGX's (1 − alpha·log_cosine)⁻² = 1/2.
    half = jnp.log(2.0)
    if problem.lobe.kind == "microfacet":
        half = jnp.where(problem.lobe.beckmann, half, jnp.sqrt(2.0) - 1)
    above_half = lobe.log_cosine > -half / alpha  # (S, L), padding NO_LOBE
    samples = above_half[0].astype(jnp.int32)
    for s in range(1, above_half.shape[0]):
        samples = samples + above_half[s]
    on = jnp.where(measured, spec, 0)
    microfacet = problem.lobe.kind != "power"
    (norm2, samples), maxima = blocked_pass([on**2, samples],
                                            [on, spec] if microfacet else [on])
    peak = maxima[0]
    reach = (peak / jnp.maximum(maxima[1], jnp.finfo(spec.dtype).tiny)
             if microfacet else peak)
    core = measured & (spec >= 0.5 * peak)
    flanks = measured & ~clipped & (spec >= FLANK * peak)
    weight = data.weight[:rows]
    misfit = sum(jnp.where(flanks, r[:rows] ** 2, 0) for r in residual)
    signal = sum(jnp.where(flanks, (colours[6 + c] * spec * weight) ** 2, 0)
                 for c in range(3))
    (misfit, signal, core_count, core_clipped, flank_count), _ = blocked_pass([
        misfit, signal, core.astype(jnp.int32), (core & clipped).astype(jnp.int32),
        flanks.astype(jnp.int32)])
    area = samples / lobe.log_cosine.shape[0]
    share = core_clipped / jnp.maximum(core_count, 1)
    return Highlight(peak, jnp.sqrt(norm2), reach, jnp.sqrt(area / jnp.pi),
                     share > CLIPPED_CORE, misfit, signal,
                     jnp.maximum(flank_count, 1))


def flanks_misfit(h: Highlight, noise: Array) -> Array:
    """Whether the lobe fails to explain the highlight's unclipped flanks: their
    weighted residual over `FLANK_MISFIT` of the highlight's own value there, and
    over 1.5 × the `noise`."""
    return ((h.flank_misfit > FLANK_MISFIT**2 * h.flank_signal)
            & (h.flank_misfit > 3 * (1.5 * noise) ** 2 * h.flank_count))


def resolved_width(blur: Array, sampling_known: Array) -> Array:
    """The least half-width (px) the response resolves, for a blur of σ `blur` px
    and a pixel sampling known (given, or found from the outline) or assumed."""
    pixel = jnp.where(sampling_known, 0.0, LEAST_HALF_WIDTH)
    return jnp.maximum(pixel, _GAUSSIAN_HALF_WIDTH * blur)


def lower_bound(problem: Problem, theta: Array, squares: Array, variance: Array
                ) -> Array:
    """The smallest `alpha` whose fit is within `BOUND_SIGMAS` standard errors of
    the solution `theta` (sum of squares `squares`): the loss, its colours
    projected again and the light held, rises by `BOUND_SIGMAS²·variance` going
    down from the solution, interpolated in log alpha between the scan's points.
    `variance` is the residual's per value, widened as far as a misfit correlated
    over the sphere widens alpha's error. The scan's end where it never rises."""

    def rise(log_alpha):
        return evaluate(problem, theta.at[0].set(log_alpha)).squares - squares

    return bound_of_scan(theta[0], scan_rises(rise, theta[0]), variance)


def scan_rises(rise, log_alpha: Array) -> Array:
    """`rise(log a)` (the loss's rise there) at the scan's points below
    `log_alpha`, one after another."""
    ks = jnp.arange(1, _SCAN_STEPS + 1, dtype=log_alpha.dtype)
    return jax.lax.map(rise, log_alpha - ks * _SCAN_STEP)


def bound_of_scan(log_alpha: Array, rises: Array, variance: Array) -> Array:
    """`lower_bound` from the rises of the loss that `scan_rises` gives below
    `log_alpha`: where they first pass `BOUND_SIGMAS²·variance`, interpolated."""
    limit = BOUND_SIGMAS**2 * variance
    over = rises > limit
    first = jnp.argmax(over)  # the first point ruled out
    ruled_out = jnp.any(over)
    before = jnp.where(first > 0, rises[jnp.maximum(first - 1, 0)], 0.0)
    after = rises[first]
    # The crossing between the last point allowed (`first` steps down is ruled out).
    share = jnp.clip((limit - before) / jnp.maximum(after - before, 1e-30), 0, 1)
    steps = jnp.where(ruled_out, first + share, _SCAN_STEPS)
    return jnp.exp(log_alpha - steps * _SCAN_STEP)
