"""The light a rough dielectric lets in: `T_m(cos θ)`, the share of light from a
direction at `cos θ` to the normal that crosses a microfacet surface of roughness
`m` (refracted through the facets, less what they reflect and what the surface
masks on the way in).

A rough plastic's diffuse term (Mitsuba 3's `roughplastic`) is the substrate's
Lambertian light weighted by it on the way in and on the way out,
`T_m(N·L) T_m(N·V) N·L`. As `m → 0` it is the smooth surface's `1 − F(cos θ)`;
a rougher surface lets in less at grazing (its facets mask the refracted light),
which shows at the silhouette.

`T_m` is tabulated at `TABLE_SIZE` cosines from 0 to 1 and interpolated linearly
between them (the resolution Mitsuba 3 tabulates it at). Each entry is a
quadrature over the half vector `h`, the facet normal:

    T_m(μ) = ∫ (1 − F(ω_i·h)) G1(ω_i) G1(ω_t) D(h) (ω_i·h) / μ dω_h,

`ω_t` the direction refracted at `h`, with `D(h) cos θ_h dω_h` sampled uniformly
through its own CDF in `θ_h` (the points crowd where the lobe is, however
narrow): Gauss-Legendre in that CDF and in the azimuth.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

TABLE_SIZE = 64  # cosines 0, 1/63, ..., 1
_SMALLEST_COSINE = 1e-6  # the first entry's cosine (T at 0 is a limit)
_CDF_POINTS = 256  # GGX's long tail needs them (6e-4 of T; 96 leave 2e-3)
_AZIMUTH_POINTS = 128  # over [0, π]; the integrand is even in the azimuth


def cosines() -> np.ndarray:
    """The table's cosines `(TABLE_SIZE,)`."""
    mu = np.linspace(0.0, 1.0, TABLE_SIZE)
    return np.maximum(mu, _SMALLEST_COSINE)


def table(model, roughness):
    """`T_m` at `cosines()` `(TABLE_SIZE,)` for a microfacet `model` (its lobe,
    Fresnel and index) at `roughness` `m` (traced or not: the quadrature is JAX's,
    and differentiable in `m`)."""
    dtype = jnp.result_type(float)
    roughness = jnp.asarray(roughness, dtype)
    mu = jnp.asarray(cosines(), dtype)[:, None, None]  # (cosine, cdf, azimuth)
    xi, xi_weight = _legendre(_CDF_POINTS, 0.0, 1.0)
    phi, phi_weight = _legendre(_AZIMUTH_POINTS, 0.0, np.pi)
    xi = jnp.asarray(xi, dtype)[None, :, None]
    phi = jnp.asarray(phi, dtype)[None, None, :]
    tan2_h = _half_tan2(model.name, roughness, xi)
    cos_h = 1 / jnp.sqrt(1 + tan2_h)
    sin_h = jnp.sqrt(tan2_h) * cos_h
    sin_i = jnp.sqrt(1 - mu * mu)
    i_h = sin_i * sin_h * jnp.cos(phi) + mu * cos_h  # ω_i·h
    # The refracted direction ω_t = −ω_i/n + (ω_i·h/n − cos θ_t) h, its z part.
    n = model.ior
    cos_t = jnp.sqrt(jnp.maximum(1 - (1 - i_h * i_h) / (n * n), 0))
    t_z = -mu / n + (i_h / n - cos_t) * cos_h
    inside = (i_h > 0) & (t_z < 0)
    alpha = roughness ** -2
    masking = model.masking(alpha, _tan2(mu)) * model.masking(alpha, _tan2(-t_z))
    integrand = jnp.where(inside, (1 - model.reflectance(i_h)) * masking * i_h
                          / (mu * cos_h), 0.0)
    # The azimuth over [0, π] is half of the circle: the mean over the whole is
    # the integral over [0, π] divided by π.
    weights = jnp.asarray(xi_weight[:, None] * phi_weight[None, :] / np.pi, dtype)
    return jnp.sum(integrand * weights, axis=(1, 2))


def host_table(model) -> np.ndarray:
    """`table` at `model.diffuse_roughness`, on the host (cached; the smooth
    surface's `1 − F` where that is None)."""
    if model.diffuse_roughness is None:
        with jax.ensure_compile_time_eval():  # a constant, also where a trace asks
            return 1 - np.asarray(model.reflectance(jnp.asarray(cosines())))
    return _table_at(type(model), model.fresnel, float(model.ior),
                     float(np.float32(model.diffuse_roughness)))


@functools.lru_cache(maxsize=64)
def _table_at(kind: type, fresnel: str, ior: float, roughness: float) -> np.ndarray:
    model = kind(fresnel=fresnel, ior=ior, diffuse="lambert")
    with jax.ensure_compile_time_eval():  # a constant, also where a trace asks
        values = np.asarray(_table_program(model, roughness))
    values.flags.writeable = False
    return values


@functools.partial(jax.jit, static_argnums=0)
def _table_program(model, roughness):
    return table(model, roughness)


def _half_tan2(name: str, roughness, xi):
    """`tan²θ_h` where the CDF of `D(h) cos θ_h` is `xi`."""
    m2 = roughness * roughness
    if name == "ggx":
        return m2 * xi / (1 - xi)
    return -m2 * jnp.log1p(-xi)


def _tan2(cosine):
    c = jnp.clip(cosine, _SMALLEST_COSINE, 1.0)
    return (1 - c * c) / (c * c)


def _legendre(count: int, low: float, high: float):
    x, w = np.polynomial.legendre.leggauss(count)
    half = (high - low) / 2
    return low + half * (x + 1), half * w


def transmitted(cosine, values):
    """`T(cosine)` from a `table`'s `values` (`(TABLE_SIZE,)`, traced or not),
    linear between its cosines; `cosine` is clipped to [0, 1]."""
    c = jnp.clip(cosine, 0.0, 1.0)
    grid = jnp.linspace(0.0, 1.0, TABLE_SIZE, dtype=c.dtype)
    return jnp.interp(c, grid, jnp.asarray(values, c.dtype))


def rough_diffuse(model) -> bool:
    """Whether `model`'s diffuse term is the rough surface's transmittance (a
    microfacet model's `needs_transmittance`; False for the others, which this
    module cannot name without an import circle)."""
    return getattr(model, "needs_transmittance", lambda: False)()


def with_roughness(model, roughness):
    """`model` with its diffuse transmittance at `roughness` (None: the smooth
    surface's)."""
    return dataclasses.replace(
        model, diffuse_roughness=None if roughness is None else float(roughness))


# The refits of a rough diffuse term stop when the roughness moves by less than
# this (relative), far below the 2 % a fit of a rough surface is asked for. (On a
# rough plastic of m = 0.4 the smooth surface's fit is 40 % off; the secant steps
# settle in four to five fits.)
CONSISTENT = 1e-3
MAX_ROUNDS = 8
# A refit whose held roughness moved by less than this (relative) starts from the
# last fit's material.
WARM_MOVE = 0.1
# Where a search that ended inadequate or not converged starts again: in the middle
# of the range of rough surfaces, below the roughness where a broad lobe takes over
# the diffuse term's silhouette (about 0.6 on a rough plastic of m = 0.4).
RESTART_ROUGHNESS = 0.25


def needs_consistency(model) -> bool:
    """Whether fits of `model` hold its diffuse term at their own roughness
    (`consistent_fit`): a rough diffuse term with no roughness of its own."""
    return rough_diffuse(model) and model.diffuse_roughness is None


def consistent_fit(run, model, init, smooth_roughness=None):
    """`(result, model)`: `run(model, init)` (a fit), where `model`'s diffuse term
    is the rough surface's transmittance at the fitted roughness itself: the
    roughness `t` of the term held fixed and the roughness `f(t)` its fit finds
    agree to `CONSISTENT`. The first fit holds the smooth surface's (the limit
    t → 0), unless `smooth_roughness` is what such a fit found already (a fit of
    a stack); the next holds the roughness found, and the ones after follow the
    secant of `f(t) − t` through the last two (plain iteration, `t ← f(t)`,
    oscillates about the answer where the diffuse term is strong). A fit whose
    held roughness moved by more than `WARM_MOVE` from the last fit's starts from
    `init` (the last fit's material can hold it in that fit's basin); one that
    moved less starts from the last fit's material, its solution all but (the
    colours held fixed are `init`'s in it).

    `f` can have a second branch: held far too rough, the diffuse term leaves
    light at the silhouette that a broad lobe explains better than the true one,
    and that lobe's own roughness is rough again; under noise it can explain the
    image to within its noise, converged or not. Held smooth, the diffuse term
    leaves more light at the limb than the rough one, so the first fit's
    roughness lies above the answer: a search that ends rougher than that first
    fit has climbed to the second branch. Such a search, and one that ends
    inadequate or not converged, is run once more from `RESTART_ROUGHNESS`, and
    the fit that explains the image better is kept.
    `model` comes back with the roughness its diffuse term was last held at."""
    if not needs_consistency(model):
        return run(model, init), model
    smooth = model
    held, found = [], []  # the roughness held (0: smooth) and that found, per fit
    if smooth_roughness is not None and np.isfinite(smooth_roughness):
        held, found = [0.0], [min(float(smooth_roughness), 1.0)]
        model = with_roughness(model, found[0])
    result, model = _search(run, model, init, held, found)
    climbed = len(found) > 1 and found[-1] > found[0] * (1 + CONSISTENT)
    if bool(result.adequate) and bool(result.converged) and not climbed:
        return result, model
    other, other_model = _search(run, with_roughness(smooth, RESTART_ROUGHNESS),
                                 init, [], [])
    if float(other.misfit) < float(result.misfit) or not np.isfinite(
            float(result.misfit)):
        return other, other_model
    return result, model


def _search(run, model, init, held, found):
    """`consistent_fit`'s search from `model`'s roughness, after the fits
    `held`/`found` (lists, extended)."""
    result = None
    for _ in range(MAX_ROUNDS):
        t = float(model.diffuse_roughness or 0.0)
        warm = (result is not None and held[-1] > 0
                and abs(t / held[-1] - 1) < WARM_MOVE)
        result = run(model, result.material if warm else init)
        roughness = float(result.material.roughness)
        if not np.isfinite(roughness):
            break
        held.append(t)
        found.append(min(roughness, 1.0))
        if held[-1] > 0 and abs(found[-1] / held[-1] - 1) < CONSISTENT:
            break
        model = with_roughness(model, _next_roughness(held, found))
    return result, model


def _next_roughness(held, found) -> float:
    """The roughness to hold next: the secant root of `f(t) − t` through the last
    two fits, kept within the roughness range they span widened by half, and in
    (0, 1]; the last found where there is one fit or the secant is flat."""
    if len(held) < 2:
        return found[-1]
    t0, t1 = held[-2], held[-1]
    g0, g1 = found[-2] - t0, found[-1] - t1
    if g1 == g0:
        return found[-1]
    t = t1 - g1 * (t1 - t0) / (g1 - g0)
    low, high = min(t0, t1, *found[-2:]), max(t0, t1, *found[-2:])
    low, high = low - 0.5 * (high - low), high + 0.5 * (high - low)
    return float(np.clip(t, max(low, 1e-3), min(high, 1.0)))
