"""Many photographs of one sphere, each under its own known light, fitted together.

A material is one thing and a photograph under one light is one view of it: the
exponent `alpha`, the specular and the diffuse colour are shared by every image,
the ambient is each image's own. For a given `alpha` every colour is linear, so
the joint fit is variable projection over the images: each image contributes its
sums (`Σ1, Σd, Σs, Σd², Σds, Σs²` and `Σy, Σdy, Σsy` per channel), its ambient is
eliminated in closed form (the sums are centred per image), the shared colours
come from one 2×2 system per channel, and the solver sees `log alpha` alone.

With `free_light=True` each image's directional light is refined too: two
tangent-plane offsets per image (`L = normalise(L0 + u·e1 + v·e2)`), so the solver
sees `log alpha` and `2N` light parameters, and each image's lobe and diffuse
shading are computed from the shared normals inside the compiled program.
"""

import math
from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree
from jaxtyping import Bool, Float

from . import _checks, program_memory
from ._custom_types import Array, Scalar, Vector
from ._fit import censoring, pixels, resolution
from ._fit.assessment import SIGNAL_OVER_LEVEL, SIGNAL_OVER_NOISE
from ._vectors import mean_samples
from .models import AbstractSpecular, Blinn, Phong
from .rendering import Material
from .response import PixelResponse, resolve
from .scene import Directional, Scene
from .solvers import solver_named
from .verdict import REASONS

_LOG_GRID = np.log(np.geomspace(0.5, 8000.0, 41))  # starting exponents, 27 % apart
_START_ROWS = 256  # rows of each image the starting grid looks at
_JACKKNIFE_STEPS = 3  # Newton steps from the joint alpha, per image left out
_REFITTED = 4  # images left out whose refit is taken on the pixels, not expanded
# Thresholds as the single-image assessment's: a seen highlight, alpha identified
# within 10 %, three standard errors within 5 %, one more step moving it < 0.1 %.
_SEEN_LOBE = 0.25
_IDENTIFIED = 0.10
_PRECISE = 0.05 / 3
_STATIONARY = 1e-3
_ADEQUATE_MISFIT = 1.5
# χ²/dof of the per-image exponents about the joint one. Above 4 the images
# disagree by about twice what their own errors allow: for white noise that is
# improbable at any number of images (p < 5 % for 2, < 1e-4 for 10), so the images
# are not of one material under the lights given (or a light is wrong).
_CONSISTENT = 4.0

JOINT_REASONS = REASONS + ("inconsistent",)
"""`JointResult.reason`'s names: `fitshade.Reason`'s, and `inconsistent` (the
per-image exponents scatter about the joint one by more than their errors allow)."""


class JointResult(eqx.Module):
    """The outcome of `fit_joint` for `N` images.

    - `alpha`, `specular`, `diffuse`: the shared material (`specular` and
      `diffuse` are `ks` and `kd` times the light colour); `ambient` `(N, 3)`:
      each image's ambient radiance.
    - `alpha_stderr`: the larger of the classical standard error and the
      delete-one-image jackknife's (errors clustered over images);
      `specular_stderr`, `diffuse_stderr`: the jackknife's.
    - `alpha_lower_bound`: where a highlight is seen but `alpha` is not
      identifiable, the smallest `alpha` the images do not rule out (the joint
      loss, colours projected again and lights held, rises by 3 standard errors
      going down from `alpha`, as `FitResult.alpha_lower_bound`); NaN otherwise.
    - `consistency`: χ²/dof of the identifiable per-image fits' `log alpha`
      (each with its own relative error) about the joint one; NaN with fewer than
      two. `z`: each image's `(log alpha_i − log alpha) / (stderr_i / alpha_i)`,
      NaN where its own fit does not identify `alpha`.
    - `per_image`: each image's own `fitshade.fit` (`FitResult`, stacked); None
      with `own_fits=False`.
    - `image_rms`: the joint fit's rms on each image; `rms` over all of them.
    - `misfit`: the joint rms over the images' own noise (as `FitResult.misfit`);
      `adequate`: `misfit <= 1.5` and `consistency <= 4`.
    - `identifiable`, `converged`, `reason` (one of `JOINT_REASONS`): as a single
      fit's, with `inconsistent` asked before `imprecise`.
    - `light`: each image's unit light direction (refined with
      `free_light=True`, else the given one); `light_moved`: the angle in degrees
      between the refined and the given light (0 when held).
    - `pixels`: the pixels used, over all images (3 values each); `clipped`
      `(N,)`: each image's clipped pixels left out (censored: predicted at or
      above the clip level).
    - `steps`, `result`: the solver's step count and `optimistix.RESULTS`.
    """

    alpha: Scalar
    specular: Vector
    diffuse: Vector
    ambient: Float[Array, "N 3"]
    alpha_stderr: Scalar
    alpha_lower_bound: Scalar
    specular_stderr: Vector
    diffuse_stderr: Vector
    consistency: Scalar
    z: Float[Array, " N"]
    per_image: object  # a stacked `FitResult`
    image_rms: Float[Array, " N"]
    rms: Scalar
    misfit: Scalar
    identifiable: Bool[Array, ""]
    converged: Bool[Array, ""]
    adequate: Bool[Array, ""]
    light: Float[Array, "N 3"]
    light_moved: Float[Array, " N"]
    clipped: Array
    pixels: Array
    steps: Array
    result: optx.RESULTS
    reason: str = eqx.field(static=True)

    def material(self, index: int) -> Material:
        """The `Material` of image `index` (the shared colours, its ambient)."""
        clamp = lambda x: jnp.maximum(x, 0)  # noqa: E731
        return Material(self.alpha, clamp(self.specular), clamp(self.diffuse),
                        clamp(self.ambient[index]))


class _Data(eqx.Module):
    """The images' used pixels in one row layout (every sphere row, every image)."""

    log_cosine: Float[Array, "N S P"]
    log_falloff: Float[Array, "N S P"] | None
    diffuse: Float[Array, "N P"]  # f·max(N·L, 0), centred per image
    target: Float[Array, "N 3 P"]  # centred per image
    weight: Float[Array, "N P"]
    offsets: Float[Array, "N 4"]  # the centring: mean diffuse, mean target rgb
    start: Array  # (N, R) int: each image's rows for the starting grid


class _Lights(eqx.Module):
    """What a refined light needs: the shared sub-sample normals and views, each
    image's given light and two unit vectors across it."""

    normal: Float[Array, "S P 3"]
    view: Float[Array, "S P 3"] | None  # None: the orthographic (0, 0, 1)
    valid: Bool[Array, " P"]
    given: Float[Array, "N 3"]
    across: Float[Array, "N 2 3"]

    def directions(self, offsets):
        """Each image's unit light for tangent-plane `offsets` `(N, 2)`."""
        moved = self.given + jnp.einsum("nk,nkc->nc", offsets, self.across)
        return moved / jnp.linalg.norm(moved, axis=-1, keepdims=True)


def _lit(data: _Data, lights: _Lights, offsets, model) -> _Data:
    """`data` with every image's lobe and diffuse shading under the lights moved
    by `offsets` (the diffuse uncentred, its offset 0)."""
    directions = lights.directions(offsets)

    def one(light):
        lobe = pixels.lobe_for(lights.normal, light, model, lights.view)
        log_cosine = jnp.where(lights.valid[None], lobe.log_cosine, pixels.NO_LOBE)
        return log_cosine, lobe.cos_light

    log_cosine, diffuse = jax.vmap(one)(directions)
    diffuse = jnp.where(data.weight > 0, diffuse, 0)
    return eqx.tree_at(lambda d: (d.log_cosine, d.diffuse, d.offsets), data,
                       (log_cosine, diffuse, data.offsets.at[:, 0].set(0)))


class _Solution(NamedTuple):
    colours: Array  # (3, 2): kd, ks per channel
    ambient: Array  # (N, 3), in the centred units
    residual: Array  # (N, 3, P), weighted


def _spec(theta, log_cosine, log_falloff):
    """The specular basis of one image's rows at `log alpha = theta`."""
    lobes = pixels.lobe_samples(jnp.exp(theta), log_cosine, log_falloff)
    return mean_samples(lobes)


def _solve_colours(theta, data: _Data, image_weight) -> _Solution:
    """The shared colours for `theta` from the images' sums weighted by
    `image_weight` `(N,)` (0 leaves an image out), each image's ambient in closed
    form, and the weighted residual."""
    falloff = data.log_falloff
    spec = jax.vmap(_spec, (None, 0, 0 if falloff is not None else None))(
        theta, data.log_cosine, falloff)
    w, d, y = data.weight, data.diffuse, data.target
    count = jnp.maximum(jnp.sum(w, axis=1), 1)  # (N,)
    # Centre d, s and y on each image's means: that eliminates its ambient.
    d_mean = jnp.sum(w * d, axis=1) / count
    s_mean = jnp.sum(w * spec, axis=1) / count
    y_mean = jnp.sum(w[:, None] * y, axis=2) / count[:, None]
    dc = (d - d_mean[:, None]) * w
    sc = (spec - s_mean[:, None]) * w
    yc = (y - y_mean[..., None]) * w[:, None]
    gram_per_image = jnp.stack([
        jnp.stack([jnp.sum(dc * dc, 1), jnp.sum(dc * sc, 1)], -1),
        jnp.stack([jnp.sum(dc * sc, 1), jnp.sum(sc * sc, 1)], -1)], -2)  # (N, 2, 2)
    cross_per_image = jnp.stack([jnp.einsum("np,ncp->nc", dc, yc),
                                 jnp.einsum("np,ncp->nc", sc, yc)], -1)  # (N, 3, 2)
    gram = jnp.einsum("n,nij->ij", image_weight, gram_per_image)
    cross = jnp.einsum("n,ncj->cj", image_weight, cross_per_image)
    # A tiny ridge keeps the system solvable where no image shows a highlight.
    gram = gram + jnp.eye(2, dtype=gram.dtype) * 1e-12 * jnp.trace(gram)
    colours = jnp.linalg.solve(gram, cross.T).T  # (3, 2)
    kd, ks = colours[:, 0], colours[:, 1]
    residual = (yc - kd[None, :, None] * dc[:, None] - ks[None, :, None] * sc[:, None])
    ambient = y_mean - kd * d_mean[:, None] - ks * s_mean[:, None]
    return _Solution(colours, ambient, residual)


def _residual(theta, data: _Data, image_weight):
    solution = _solve_colours(theta[0], data, image_weight)
    return solution.residual * jnp.sqrt(image_weight)[:, None, None]


def _gauss_newton(theta, data: _Data, image_weight):
    """`(JᵀJ, Jᵀr, rᵀr)` of the projected residual in `log alpha` (its exact
    variable-projection Jacobian, by forward differentiation)."""
    residual, tangent = jax.jvp(lambda t: _residual(t, data, image_weight),
                                (theta,), (jnp.ones_like(theta),))
    return (jnp.sum(tangent * tangent), jnp.sum(tangent * residual),
            jnp.sum(residual * residual))


def _start(data: _Data, image_weight) -> Array:
    """The vertex of the parabola through the best of the grid's losses, on each
    image's `start` rows (the grid is most of the fit's passes otherwise)."""
    grid = jnp.asarray(_LOG_GRID, data.target.dtype)
    rows = data.start
    few = _Data(
        jnp.take_along_axis(data.log_cosine, rows[:, None], axis=2),
        None if data.log_falloff is None
        else jnp.take_along_axis(data.log_falloff, rows[:, None], axis=2),
        jnp.take_along_axis(data.diffuse, rows, axis=1),
        jnp.take_along_axis(data.target, rows[:, None], axis=2),
        jnp.take_along_axis(data.weight, rows, axis=1), data.offsets, rows)
    losses = jax.vmap(lambda t: jnp.sum(_residual(t[None], few, image_weight) ** 2)
                      )(grid)
    best = jnp.clip(jnp.argmin(losses), 1, grid.size - 2)
    left, middle, right = losses[best - 1], losses[best], losses[best + 1]
    step = grid[1] - grid[0]
    curvature = left - 2 * middle + right
    shift = jnp.where(curvature > 0, 0.5 * (left - right) / curvature, 0.0)
    return (grid[best] + step * jnp.clip(shift, -1, 1))[None]


def _image_sums(theta, data: _Data):
    """Each image's centred sums at `log alpha = theta`: the 2×2 Gram matrix of
    its diffuse and specular bases `(N, 2, 2)` and their products with the target
    `(N, 3, 2)` (the joint fit's colours solve the image-weighted sums of these)."""
    falloff = data.log_falloff
    spec = jax.vmap(_spec, (None, 0, 0 if falloff is not None else None))(
        theta, data.log_cosine, falloff)
    w, d, y = data.weight, data.diffuse, data.target
    count = jnp.maximum(jnp.sum(w, axis=1), 1)
    dc = (d - (jnp.sum(w * d, axis=1) / count)[:, None]) * w
    sc = (spec - (jnp.sum(w * spec, axis=1) / count)[:, None]) * w
    yc = (y - (jnp.sum(w[:, None] * y, axis=2) / count[:, None])[..., None]
          ) * w[:, None]
    gram = jnp.stack([
        jnp.stack([jnp.sum(dc * dc, 1), jnp.sum(dc * sc, 1)], -1),
        jnp.stack([jnp.sum(dc * sc, 1), jnp.sum(sc * sc, 1)], -1)], -2)
    cross = jnp.stack([jnp.einsum("np,ncp->nc", dc, yc),
                       jnp.einsum("np,ncp->nc", sc, yc)], -1)
    return gram, cross


def _jackknife(theta, data: _Data):
    """`log alpha` and the colours refitted without each image in turn.

    Without image `i` the projected loss is `Σyy − Σ_c b_cᵀ A⁻¹ b_c` over the
    other images' summed sums `A`, `b`; those are expanded to second order in
    `log alpha` about the joint `theta` (three passes over the pixels in all), and
    a few Newton steps on that expansion refit each image left out. The
    `_REFITTED` images whose absence moves alpha most are then refitted by
    Gauss-Newton steps on the pixels, so the jackknife costs a few joint steps
    whatever the number of images.
    """
    count = data.weight.shape[0]
    theta = jnp.reshape(theta, ())
    sums = lambda t: _image_sums(t, data)  # noqa: E731
    first = lambda t: jax.jvp(sums, (t,), (jnp.ones_like(t),))  # noqa: E731
    (gram, cross), (gram1, cross1) = first(theta)
    _, (gram2, cross2) = jax.jvp(lambda t: first(t)[1], (theta,),
                                 (jnp.ones_like(theta),))

    def without(i):
        keep = jnp.ones(count, data.target.dtype).at[i].set(0)

        def summed(delta):
            def at(x, x1, x2):
                return jnp.tensordot(keep, x + delta * x1 + 0.5 * delta**2 * x2, 1)
            a = at(gram, gram1, gram2)
            a = a + jnp.eye(2, dtype=a.dtype) * 1e-12 * jnp.trace(a)
            return a, at(cross, cross1, cross2)

        def loss(delta):
            a, b = summed(delta)
            return -jnp.sum(b * jnp.linalg.solve(a, b.T).T)

        def step(_, delta):
            slope = jax.grad(loss)(delta)
            curvature = jax.grad(jax.grad(loss))(delta)
            return delta - jnp.where(curvature > 0, slope / curvature, 0)

        delta = jax.lax.fori_loop(0, _JACKKNIFE_STEPS, step, jnp.zeros_like(theta))
        a, b = summed(delta)
        return theta + delta, jnp.linalg.solve(a, b.T).T

    thetas, colours = jax.vmap(without)(jnp.arange(count))
    # The images that move alpha most (an odd one) move it beyond where the
    # expansion holds: those few are refitted on the pixels themselves.
    far = jax.lax.top_k(jnp.abs(thetas - theta), min(_REFITTED, count))[1]

    def refit(i):
        image_weight = jnp.ones(count, data.target.dtype).at[i].set(0)

        def gauss_newton(_, t):
            jtj, jtr, _ = _gauss_newton(t, data, image_weight)
            return t - jnp.where(jtj > 0, jtr / jtj, 0)

        t = jax.lax.fori_loop(0, _JACKKNIFE_STEPS, gauss_newton, thetas[i][None])
        return t[0], _solve_colours(t[0], data, image_weight).colours

    far_thetas, far_colours = jax.vmap(refit)(far)
    return thetas.at[far].set(far_thetas), colours.at[far].set(far_colours)


def _jackknife_stderr(values):
    """The delete-one jackknife's standard error along the leading axis."""
    n = values.shape[0]
    spread = values - jnp.mean(values, axis=0)
    return jnp.sqrt((n - 1) / n * jnp.sum(spread**2, axis=0))


def _refine_lights(data: _Data, lights: _Lights, model, theta0, solver,
                   max_steps: int):
    """`log alpha` and every image's light fitted together from `theta0` and the
    given lights; returns the solution, the lit data and `log alpha`'s variance
    factor `[(JᵀJ)⁻¹]₀₀` (the lights' uncertainty included)."""
    count = data.weight.shape[0]
    everyone = jnp.ones(count, data.target.dtype)

    def residual(params, _=None):
        theta, offsets = params
        return _residual(theta, _lit(data, lights, offsets, model), everyone)

    start = (theta0, jnp.zeros((count, 2), data.target.dtype))
    solution = optx.least_squares(residual, solver, start, max_steps=max_steps,
                                  throw=False)
    flat, unflatten = ravel_pytree(solution.value)

    def normal_column(e):
        # (JᵀJ)e by one forward and one reverse pass: no Jacobian is stored.
        f = lambda x: residual(unflatten(x))  # noqa: E731
        tangent = jax.jvp(f, (flat,), (e,))[1]
        return jax.vjp(f, flat)[1](tangent)[0]

    normal = jax.lax.map(normal_column, jnp.eye(flat.size, dtype=flat.dtype))
    normal = normal + jnp.eye(flat.size, dtype=flat.dtype) * 1e-9 * jnp.trace(normal)
    inverse = jnp.linalg.inv(normal)
    lit = _lit(data, lights, solution.value[1], model)
    return solution, lit, inverse[0, 0]


@eqx.filter_jit
def _joint(data: _Data, solver, max_steps: int, lights: _Lights | None = None,
           model=None):
    dtype = data.target.dtype
    count = data.weight.shape[0]
    everyone = jnp.ones(count, dtype)
    theta0 = _start(data, everyone)
    if lights is None:
        solution = optx.least_squares(
            lambda t, _: _residual(t, data, everyone), solver, theta0,
            max_steps=max_steps, throw=False)
        theta = solution.value
        offsets = jnp.zeros((count, 2), dtype)
    else:
        solution, data, factor = _refine_lights(data, lights, model, theta0, solver,
                                                max_steps)
        theta, offsets = solution.value
    jtj, jtr, squares = _gauss_newton(theta, data, everyone)
    if lights is not None:
        jtj = 1 / factor  # the lights' uncertainty widens alpha's
    fitted = _solve_colours(theta[0], data, everyone)
    used = jnp.sum(data.weight)
    freedoms = 3 * count + 6 + 1  # the ambients, kd and ks, alpha
    variance = squares / jnp.maximum(3 * used - freedoms, 1)
    classical = jnp.sqrt(variance / jtj)
    jack_theta, jack_colours = _jackknife(theta, data)
    robust = jnp.where(count > 2, _jackknife_stderr(jack_theta), 0.0)
    image_squares = jnp.sum(fitted.residual**2, axis=(1, 2))
    image_count = jnp.maximum(jnp.sum(data.weight, axis=1), 1)
    spec = jax.vmap(_spec, (None, 0, 0 if data.log_falloff is not None else None))(
        theta[0], data.log_cosine, data.log_falloff)
    on_used = jnp.where(data.weight > 0, spec, 0)
    seen = jnp.max(on_used)
    norm = jnp.sqrt(jnp.sum(on_used**2))  # the lobe's signal over every used pixel
    # The loss going down in alpha from the solution, the colours projected again
    # and the lights held: where alpha is not identifiable, it bounds alpha.
    rises = resolution.scan_rises(
        lambda log_alpha: jnp.sum(_residual(theta.at[0].set(log_alpha), data,
                                            everyone) ** 2) - squares, theta[0])
    return dict(
        theta=theta[0], colours=fitted.colours,
        ambient=fitted.ambient + data.offsets[:, 1:]
        - fitted.colours[:, 0] * data.offsets[:, :1],
        classical=classical, robust=robust,
        colour_stderr=_jackknife_stderr(jack_colours),
        step=jnp.where(jtj > 0, jtr / jtj, jnp.inf),
        image_rms=jnp.sqrt(image_squares / (3 * image_count)),
        rms=jnp.sqrt(squares / jnp.maximum(3 * used, 1)),
        sigma=jnp.sqrt(variance), seen=seen, norm=norm, offsets=offsets,
        pixels=used,
        rises=rises,
        steps=solution.stats["num_steps"], result=solution.result)


def _stack_exclude(exclude, count, shape) -> np.ndarray:
    if exclude is None:
        return np.zeros((count, *shape), bool)
    exclude = np.asarray(exclude)
    if exclude.dtype != bool:
        raise TypeError("exclude must be a boolean mask")
    if exclude.shape == shape:
        exclude = np.broadcast_to(exclude, (count, *shape))
    if exclude.shape != (count, *shape):
        raise ValueError(f"exclude must have shape {shape} or {(count, *shape)}, "
                         f"got {exclude.shape}")
    return exclude


def _data(images, scenes, model, response, exclude, dtype) -> _Data:
    """Every image's pixels in the one row layout that lights every sphere row
    (`free_light=True`), their lobes under their own lights; the `exclude`d ones
    `(N, H, W)` left out."""
    geometries = [pixels.geometry(scene, model, response, dtype, free_light=True)
                  for scene in scenes]
    take = np.asarray(geometries[0].take)
    valid = np.asarray(geometries[0].valid)
    for g in geometries[1:]:
        if not np.array_equal(np.asarray(g.take), take):
            raise ValueError("fit_joint needs one camera and sphere for every "
                             "scene; the scenes' pixels differ")
    flat = images.reshape(len(images), -1, 3)[:, take]  # (N, P, 3)
    finite = np.all(np.isfinite(flat), axis=2)
    weight = valid[None] & finite & ~exclude.reshape(len(images), -1)[:, take]
    target = np.where(weight[..., None], flat, 0).transpose(0, 2, 1)
    diffuse = np.stack([np.asarray(g.lobe.cos_light) for g in geometries])
    log_cosine = np.stack([np.asarray(g.lobe.log_cosine) for g in geometries])
    falloffs = [g.lobe.log_falloff for g in geometries]
    log_falloff = (None if falloffs[0] is None
                   else jnp.asarray(np.stack([np.asarray(f) for f in falloffs])))
    count = np.maximum(weight.sum(axis=1), 1)
    d_mean = (weight * diffuse).sum(axis=1) / count
    y_mean = (weight[:, None] * target).sum(axis=2) / count[:, None]
    target = np.where(weight[:, None], target - y_mean[..., None], 0)
    diffuse = np.where(weight, diffuse - d_mean[:, None], 0)
    offsets = np.concatenate([d_mean[:, None], y_mean], axis=1)
    start = np.stack([_start_rows(c, w) for c, w in zip(log_cosine, weight)])
    data = _Data(jnp.asarray(log_cosine, dtype), log_falloff,
                 jnp.asarray(diffuse, dtype), jnp.asarray(target, dtype),
                 jnp.asarray(weight, dtype), jnp.asarray(offsets, dtype),
                 jnp.asarray(start, np.int32))
    return data, geometries[0]


def _start_rows(log_cosine: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """One image's rows for the starting grid, `_START_ROWS` of them (all where
    there are fewer): the used rows nearest its highlight's peak (half of them),
    then an even spread of the rest, so a narrow highlight is always seen."""
    count = log_cosine.shape[1]
    if count <= _START_ROWS:
        return np.arange(count)
    score = np.where(weight > 0, np.max(log_cosine, axis=0), -np.inf)
    nearest = np.argsort(-score, kind="stable")
    near = nearest[: _START_ROWS // 2]
    rest = np.sort(nearest[_START_ROWS // 2:])
    spread = rest[np.linspace(0, rest.size - 1, _START_ROWS - near.size).astype(int)]
    return np.sort(np.concatenate([near, spread]))


def _free_lights(scenes, geometry, dtype) -> _Lights:
    """The refinable lights of `scenes` (directional only) over `geometry`'s rows."""
    if not all(isinstance(s.light, Directional) for s in scenes):
        raise ValueError("free_light refines directional lights only")
    given = np.stack([np.asarray(s.light.direction(None), np.float64)
                      for s in scenes])
    given /= np.linalg.norm(given, axis=1, keepdims=True)
    helper = np.where(np.abs(given[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    first = np.cross(given, helper)
    first /= np.linalg.norm(first, axis=1, keepdims=True)
    second = np.cross(given, first)
    return _Lights(jnp.asarray(geometry.normal, dtype),
                   None if geometry.view is None else jnp.asarray(geometry.view, dtype),
                   jnp.asarray(geometry.valid), jnp.asarray(given, dtype),
                   jnp.asarray(np.stack([first, second], axis=1), dtype))


def fit_joint(images, scenes: Sequence[Scene], model: AbstractSpecular, *,
              response=None, exclude=None, solver=None,
              max_steps: int = 256, free_light: bool = False,
              own_fits: bool = True) -> JointResult:
    """Fit one material to `N` linear images of one sphere, each under its own light.

    **Arguments:**

    - `images`: `(N, height, width, 3)` linear radiance (or a sequence of images).
    - `scenes`: one `Scene` per image: the same camera and sphere, each with its
      own light (held fixed).
    - `model`: `Phong()` or `Blinn()`.
    - `response`: the pixel response (`PixelResponse`, `"auto"` (found on the
      first image) or None: pixel centres, assumed).
    - `exclude`: a `(height, width)` or `(N, height, width)` boolean mask of pixels
      to leave out. Clipped pixels (`fitshade.fit`'s rule) are censored as
      `fitshade.fit` censors them: left out, then those the joint material
      predicts below the clip level refitted at their value (a few refits of the
      same compiled program).
    - `solver`: an optimistix least-squares solver for `log alpha` (and the
      lights' angles); default Levenberg-Marquardt (`--solver lm`'s).
    - `max_steps`: the solver's step limit.
    - `free_light`: refine each image's (directional) light within the joint fit,
      two angles per image; `JointResult.light` holds the refined directions,
      `light_moved` how far each moved, and each image's own fit uses its refined
      light. `alpha_stderr`'s classical part includes the lights' uncertainty;
      the jackknife refits `alpha` with the refined lights held.
    - `own_fits`: fit each image alone too (default). False skips those fits
      (the joint fit alone, several times faster for small images): `per_image`
      is None, `consistency`, `z` and `misfit` NaN, and `adequate` False (not
      assessed).

    `alpha`, the specular and the diffuse colour are shared; each image has its own
    ambient. Each image is also fitted alone (`fitshade.fit`, `layout="sphere"`, so
    all share one compiled program) for `consistency`. The joint fit is one
    compiled program per image shape, pixel count and `N`.

    **Returns:**

    A `JointResult`. `converged` asks that the solver succeeded, that `alpha` is
    identifiable (a used pixel where the lobe reaches 0.25; its signal over the
    used pixels of every image, `ks·√Σ lobe²`, above 5σ of the residual and its
    peak above a thousandth of the images' level, as a single fit's; a relative
    error under 10 %), stationary, consistent
    (`consistency <= 4`) and precise (three standard errors within 5 %). The
    pixel sampling is not varied here: each image's own fit asks that.
    """
    from .fitting import fit  # the single-image fit, for each image's own verdict

    if model.name not in ("phong", "blinn"):
        raise ValueError(f"fit_joint fits Phong or Blinn, not {model.name}")
    images = np.stack([_checks.image_array(np.asarray(i)) for i in images])
    scenes = list(scenes)
    if len(scenes) != len(images):
        raise ValueError(f"fit_joint needs one scene per image: {len(images)} "
                         f"images, {len(scenes)} scenes")
    if len(images) == 0:
        raise ValueError("fit_joint needs at least one image")
    for image, scene in zip(images, scenes):
        scene.check_image(image)
    response = resolve(None, response, images[0], scenes[0], batched=False)
    if not isinstance(response, PixelResponse):
        raise TypeError("response must be a PixelResponse, 'auto' or None")
    exclude = _stack_exclude(exclude, len(images), images.shape[1:3])
    dtype = images.dtype if images.dtype == np.float64 else np.float32
    # Levenberg-Marquardt: on the one or few parameters of the joint fit, as safe
    # as the trust region of `default_solver()` and several times cheaper a step.
    solver = solver_named("lm") if solver is None else solver
    given = np.stack([_direction(s) for s in scenes])

    def solve(mask):
        data, geometry = _data(images.astype(dtype), scenes, model, response, mask,
                               dtype)
        lights = _free_lights(scenes, geometry, dtype) if free_light else None
        program_memory.release_if_crowded()
        out = _joint(data, solver, int(max_steps), lights,
                     model if free_light else None)
        out = jax.tree_util.tree_map(np.asarray, out)
        if free_light:
            moved = given + np.einsum("nk,nkc->nc", out["offsets"].astype(np.float64),
                                      np.asarray(lights.across, np.float64))
            out["light"] = moved / np.linalg.norm(moved, axis=1, keepdims=True)
        else:
            out["light"] = given
        return out, geometry

    # Clipped pixels are censored as `fitshade.fit` censors them: left out, then
    # those the joint material predicts below the clip level put back, until the
    # set stops changing.
    clipped = censoring.top_code(images)
    if clipped is None:
        out, _ = solve(exclude)
        left_out = np.zeros(len(images), int)
    else:
        out, geometry = solve(exclude | clipped)
        interior = np.asarray(geometry.take)[np.asarray(geometry.valid)]
        found = [censoring.clipped_pixels(image, c, e, interior)
                 for image, c, e in zip(images, clipped, exclude)]
        kept_out = [np.ones(f.index.size, bool) for f in found]
        for _ in range(censoring.MAX_REFITS):
            if not np.isfinite(out["theta"]):
                break
            now = [censoring.left_out(f, censoring.predicted(
                       scene, model, response, _material(out, k),
                       out["light"][k] if free_light else None, f.index))
                   if f.index.size else np.ones(0, bool)
                   for k, (f, scene) in enumerate(zip(found, scenes))]
            if all(np.array_equal(a, b) for a, b in zip(now, kept_out)):
                break
            kept_out = now
            mask = np.stack([censoring.mask_with(e, e.shape, f.index[o])
                             for e, f, o in zip(exclude, found, kept_out)])
            out, _ = solve(mask)
        left_out = np.array([int(o.sum()) for o in kept_out])
    out["clipped"] = left_out
    refined = out["light"]
    if free_light:
        scenes = [eqx.tree_at(lambda s: s.light, scene, Directional(light))
                  for scene, light in zip(scenes, refined)]
    cosines = np.clip(np.sum(refined * given, axis=1), -1, 1)
    out["light_moved"] = np.degrees(np.arccos(cosines)) if free_light else 0 * cosines
    per_image = None
    if own_fits:
        own = [fit(image, scene, model, response=response, layout="sphere",
                   exclude=None if not mask.any() else mask, max_steps=max_steps)
               for image, scene, mask in zip(images, scenes, exclude)]
        per_image = jax.tree_util.tree_map(lambda *x: np.stack(x), *own)
    level = float(np.max(np.abs(np.where(np.isfinite(images), images, 0))))
    return _assessed(out, per_image, level)


def _material(out: dict, index: int) -> Material:
    """Image `index`'s material from the compiled fit's values (as
    `JointResult.material`)."""
    clamp = lambda x: np.maximum(np.asarray(x, np.float32), 0)  # noqa: E731
    return Material(np.float32(np.exp(out["theta"])), clamp(out["colours"][:, 1]),
                    clamp(out["colours"][:, 0]), clamp(out["ambient"][index]))


def _direction(scene: Scene) -> np.ndarray:
    """The unit direction to a scene's light (at the sphere's centre for a point
    light)."""
    light = scene.light
    where = None if isinstance(light, Directional) else scene.sphere_centre()
    d = np.asarray(light.direction(where), np.float64).reshape(-1)[:3]
    return d / np.linalg.norm(d)


def _assessed(out: dict, per_image, level: float) -> JointResult:
    """The joint fit's flags, from the compiled fit's values and the per-image fits."""
    alpha = float(np.exp(out["theta"]))
    log_stderr = float(max(out["classical"], out["robust"]))
    ks, kd = out["colours"][:, 1], out["colours"][:, 0]
    if per_image is None:  # no own fits: nothing to compare, no noise measured
        z = np.full(len(out["image_rms"]), np.nan)
        consistency = misfit = math.nan
    else:
        own_alpha = np.asarray(per_image.material.alpha, float)
        own_relative = np.asarray(per_image.stderr.alpha, float) / own_alpha
        used = np.asarray(per_image.identifiable, bool) & np.isfinite(own_relative)
        z = np.where(used, (np.log(own_alpha) - math.log(alpha)) / own_relative,
                     np.nan)
        consistency = (float(np.nansum(z**2) / (used.sum() - 1)) if used.sum() >= 2
                       else math.nan)
        # The noise each image's own fit measured (with its floor, as its
        # misfit's).
        floor = np.asarray(per_image.rms, float) / np.asarray(per_image.misfit, float)
        misfit = float(np.sqrt(np.mean((out["image_rms"] / floor) ** 2)))
    consistent = not consistency > _CONSISTENT  # NaN: nothing to compare
    # Seen as a single fit sees it (`assessment._seen`): the highlight's signal
    # over all its pixels above the noise, its peak above the images' level.
    specular = float(np.max(ks))
    seen = (out["seen"] >= _SEEN_LOBE
            and specular * float(out["norm"]) > SIGNAL_OVER_NOISE * float(out["sigma"])
            and specular * float(out["seen"]) > SIGNAL_OVER_LEVEL * level)
    finite = np.isfinite(alpha) and np.isfinite(log_stderr)
    identifiable = bool(seen and finite and log_stderr < _IDENTIFIED)
    solved = bool(out["result"] == optx.RESULTS.successful) and finite
    stationary = abs(float(out["step"])) < _STATIONARY
    precise = log_stderr <= _PRECISE
    # Where a highlight is seen but alpha is not identifiable, the smallest alpha
    # the images do not rule out (as a single fit's), with the variance widened as
    # far as the images' disagreement widens alpha's error.
    alpha_bound = math.nan
    if seen and not identifiable and np.isfinite(out["theta"]):
        widened = float(out["sigma"]) ** 2 * max(
            1.0, (float(out["robust"]) / max(float(out["classical"]), 1e-30)) ** 2)
        alpha_bound = float(resolution.bound_of_scan(
            jnp.asarray(out["theta"]), jnp.asarray(out["rises"]), widened))
    reason = ("not_identifiable" if not identifiable else
              "solver_failed" if not solved else
              "not_stationary" if not stationary else
              "inconsistent" if not consistent else
              "imprecise" if not precise else "converged")
    return JointResult(
        alpha=jnp.asarray(alpha), specular=jnp.asarray(ks), diffuse=jnp.asarray(kd),
        ambient=jnp.asarray(out["ambient"]),
        alpha_stderr=jnp.asarray(alpha * log_stderr),
        alpha_lower_bound=jnp.asarray(alpha_bound),
        specular_stderr=jnp.asarray(out["colour_stderr"][:, 1]),
        diffuse_stderr=jnp.asarray(out["colour_stderr"][:, 0]),
        consistency=jnp.asarray(consistency), z=jnp.asarray(z), per_image=per_image,
        image_rms=jnp.asarray(out["image_rms"]), rms=jnp.asarray(out["rms"]),
        misfit=jnp.asarray(misfit), identifiable=jnp.asarray(identifiable),
        converged=jnp.asarray(reason == "converged"),
        adequate=jnp.asarray(misfit <= _ADEQUATE_MISFIT and consistent),
        light=jnp.asarray(out["light"]), light_moved=jnp.asarray(out["light_moved"]),
        pixels=jnp.asarray(int(round(float(out["pixels"])))),
        clipped=jnp.asarray(out["clipped"]),
        steps=jnp.asarray(out["steps"]), result=out["result"], reason=reason)


class JointSelection(NamedTuple):
    """The outcome of `select_joint`.

    - `best`: the chosen model's `JointResult`; `model`: its name.
    - `scores`: each model's BIC (by name); `results`: each model's `JointResult`.
    - `margin`: how much worse the best other model scores (≥ 0).
    - `distinguishable`: the joint `alpha` is identifiable and `margin` at least
      `evidence`; `reason`: one line saying why.
    """

    best: JointResult
    model: str
    scores: dict
    results: dict
    margin: float
    distinguishable: bool
    reason: str


def select_joint(images, scenes: Sequence[Scene],
                 models: Sequence[AbstractSpecular] | None = None, *,
                 evidence: float = 10.0, **options) -> JointSelection:
    """Choose the specular model on the joint fit of `images`, as
    `fitshade.select` does for one image.

    Every model in `models` (default `Phong()` and `Blinn()`) is fitted by
    `fit_joint(images, scenes, model, **options)` and scored by BIC over the
    `n = 3·pixels` values used: `n log(RSS/n) + k log n`, `k` counting `alpha`,
    the shared colours, each image's ambient (and its light's two angles with
    `free_light`) and the variance; the lowest wins. Every model has the same
    `k`, so the choice is the lower residual, and the margin reads on the
    `2 log` Bayes-factor scale (> 10: very strong).
    """
    models = tuple(models) if models is not None else (Phong(), Blinn())
    if not models:
        raise ValueError("select_joint needs at least one model")
    results, scores = {}, {}
    for model in models:
        result = fit_joint(images, scenes, model, **options)
        count = int(np.asarray(result.ambient).shape[0])
        n = 3 * int(result.pixels)
        k = 1 + 6 + 3 * count + 1 + (2 * count if options.get("free_light") else 0)
        rss = float(result.rms) ** 2 * n
        score = n * math.log(max(rss, 1e-300) / max(n, 1)) + k * math.log(max(n, 2))
        results[model.name] = result
        scores[model.name] = score if math.isfinite(score) else math.inf
    name = min(scores, key=scores.get)
    best = results[name]
    others = [v for key, v in scores.items() if key != name]
    margin = min(others) - scores[name] if others else math.inf
    if not others:
        distinguishable, reason = True, f"only {name} was offered"
    elif not bool(best.identifiable):
        distinguishable, reason = False, (
            "the images do not determine alpha: "
            f"{' and '.join(scores)} cannot be told apart")
    elif margin < evidence:
        distinguishable, reason = False, (
            f"{name} over the others by BIC {margin:.1f} < {evidence:g}: the images "
            "cannot tell the models apart")
    else:
        distinguishable, reason = True, (
            f"{name} over the others by BIC {margin:.1f} >= {evidence:g}")
    return JointSelection(best, name, scores, results, float(margin),
                          distinguishable, reason)
