"""Recovering shininess and colours from an image with optimistix.

The pixel model `ambient + diffuse*max(N·L, 0) + specular*spec_alpha` is linear in the
nine colour parameters and nonlinear only in `alpha` (and the light direction, when it
is free). By default the fit is *separable* (variable projection): the solver sees only
the nonlinear parameters, and for each of their values the colours come from a tiny
closed-form non-negative least-squares solve over sums accumulated in one pass over the
pixels. The surface geometry is computed once per scene and cached.
"""

import dataclasses
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ._custom_types import Array, Scalar, Vector
from ._vectors import dot, normalise, tiny
from .models import AbstractSpecular
from .rendering import Material
from .scene import Directional, Orthographic, Scene

ColourFreedom = Literal["rgb", "grey", "fixed", "zero"]
_BLOCKS = ("ambient", "diffuse", "specular")  # the order of the linear bases 1, d, s
_ALPHA_GRID = np.geomspace(0.5, 8000.0, 11)  # starting exponents, 2.6x apart
_PAD = 2048  # the smallest padded pixel count
_SAMPLING_TOLERANCE = 0.04  # largest change of log alpha with another pixel sampling


class Free(eqx.Module):
    """Which parameters the fit frees besides `alpha` (always free).

    Colours are `"rgb"` (three values), `"grey"` (one value for all channels),
    `"fixed"` (held at `init`'s value) or `"zero"`. `light=True` also fits the light
    direction (a directional light only), starting from the scene's.
    """

    specular: ColourFreedom = eqx.field(static=True, default="rgb")
    diffuse: ColourFreedom = eqx.field(static=True, default="rgb")
    ambient: ColourFreedom = eqx.field(static=True, default="rgb")
    light: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        for block in _BLOCKS:
            if getattr(self, block) not in ("rgb", "grey", "fixed", "zero"):
                raise ValueError(f"Free.{block} must be rgb, grey, fixed or zero")

    def colour_map(self) -> tuple[np.ndarray, np.ndarray]:
        """`(T, fixed)`: the nine colours are `T @ z + fixed * init`, `z` free.

        The nine colours are ordered `(ambient rgb, diffuse rgb, specular rgb)`.
        """
        columns, fixed = [], np.zeros(9)
        for b, block in enumerate(_BLOCKS):
            kind = getattr(self, block)
            rows = slice(3 * b, 3 * b + 3)
            if kind == "rgb":
                for c in range(3):
                    column = np.zeros(9)
                    column[3 * b + c] = 1
                    columns.append(column)
            elif kind == "grey":
                column = np.zeros(9)
                column[rows] = 1
                columns.append(column)
            elif kind == "fixed":
                fixed[rows] = 1
        tie = np.stack(columns, axis=1) if columns else np.zeros((9, 0))
        return tie, fixed

    def count(self) -> int:
        return self.colour_map()[0].shape[1] + 1 + 2 * int(self.light)


class FitResult(eqx.Module):
    """The outcome of a fit (every field gains a leading axis for `fit_batch`).

    - `material`: fitted `alpha` and colours in radiance units (`specular` and
      `diffuse` are `ks` and `kd` times the light colour; `ambient` is the ambient
      radiance).
    - `stderr`: one standard error per field of `material` (NaN where not free),
      from the Jacobian at the solution and the residual variance.
    - `light`: the unit light direction (fitted when `Free.light`).
    - `rms`: root-mean-square residual over the pixels used.
    - `pixels`: how many pixels entered the fit.
    - `steps`, `result`: the solver's step count and its `optimistix.RESULTS`.
    - `identifiable`: whether the image determines `alpha` (a visible highlight with
      signal above the noise and a small standard error).
    - `converged`: the solver succeeded; the solution is a stationary point (a last
      Gauss-Newton step would move `alpha` by < 0.1 %); `alpha` is identifiable and
      precise (three standard errors within 5 %); and it does not hang on the pixel
      sampling (another sampling of each pixel would move it by < 4 %: a
      highlight a few pixels wide fails this, see `supersample`). The solver's own
      success flag is not enough: optimistix reports success on an image without a
      highlight, with `alpha` left where it started.
    """

    material: Material
    stderr: Material
    light: Vector
    rms: Scalar
    pixels: Array
    steps: Array
    result: optx.RESULTS
    identifiable: Array
    converged: Array


class _Data(eqx.Module):
    """The pixels that enter a fit, gathered once: one row per pixel."""

    normal: Array  # (S, P, 3): S = K² sub-samples per pixel
    other_normal: Array  # (S', P, 3): another sampling, for the sampling check
    target: Array  # (3, P): channels first, so per-channel sums run along pixels
    weight: Array  # (P,) 1 for used pixels, 0 for padding and excluded pixels


# --------------------------------------------------------------------------- geometry


def _orthographic_normals(scene: Scene, supersample: int):
    """Interior pixel indices and their sub-sample normals, in NumPy (float64).

    The fit supports only the orthographic camera, whose geometry is a closed form:
    computing it here, once, avoids dozens of small JAX dispatches at start-up. A
    pixel is interior when its centre and its four corners lie inside the outline.
    """
    s = scene.sphere
    cx, cy, r = (float(v) for v in (s.cx, s.cy, s.radius))
    x = np.arange(scene.width) + 0.5
    y = np.arange(scene.height)[:, None] + 0.5
    inside = (x - cx) ** 2 + (y - cy) ** 2 < r**2
    for dx in (-0.5, 0.5):
        for dy in (-0.5, 0.5):
            inside &= (x + dx - cx) ** 2 + (y + dy - cy) ** 2 < r**2
    index = np.flatnonzero(inside)
    rows, columns = np.divmod(index, scene.width)
    k = supersample
    offsets = (np.arange(k) + 0.5) / k
    sub_x = columns[None, None, :] + offsets[None, :, None]  # (1, K, P)
    sub_y = rows[None, None, :] + offsets[:, None, None]  # (K, 1, P)
    dx, dy = np.broadcast_arrays(sub_x - cx, cy - sub_y)
    z = np.sqrt(np.maximum(r**2 - dx**2 - dy**2, 0))
    normal = np.stack([dx, dy, z], axis=-1) / r  # (K, K, P, 3)
    return index, normal.reshape(k * k, index.size, 3)


def _padded_size(count: int) -> int:
    """Pixel counts padded to steps 19 % apart, so similar spheres share compiled code.
    """
    size = _PAD
    while size < count:
        size = int(np.ceil(size * 2**0.25 / 256) * 256)
    return size


def _scene_key(scene: Scene):
    leaves, treedef = jax.tree_util.tree_flatten(scene)
    return treedef, tuple(tuple(np.asarray(leaf).ravel().tolist()) for leaf in leaves)


_GEOMETRY_CACHE: dict = {}


def _geometry(scene: Scene, supersample: int = 1):
    """`(pixel index, valid, normal)` of the interior pixels, padded; cached per scene.

    `normal` has shape `(K², P, 3)`: the normals at each pixel's `K×K` sub-samples.
    Only normals are kept: the fit needs a directional light and the orthographic
    camera, where L and V are one vector each.
    """
    if not isinstance(scene.camera, Orthographic) or not isinstance(
        scene.light, Directional
    ):
        raise ValueError("fit supports a directional light and the orthographic camera")
    key = (_scene_key(scene), supersample, jnp.asarray(0.0).dtype)
    if key not in _GEOMETRY_CACHE:
        if len(_GEOMETRY_CACHE) >= 32:
            _GEOMETRY_CACHE.pop(next(iter(_GEOMETRY_CACHE)))
        index, normal = _orthographic_normals(scene, supersample)
        # Another sampling (2×2 for pixel centres, else half as many per side), to
        # measure how much alpha depends on how pixels are sampled.
        _, other = _orthographic_normals(
            scene, 2 if supersample == 1 else supersample // 2
        )
        padded = _padded_size(index.size)
        take = np.zeros(padded, dtype=np.int32)
        take[: index.size] = index
        valid = np.arange(padded) < index.size

        def pad(normals):
            normals = np.concatenate(
                [normals, np.zeros((normals.shape[0], padded - index.size, 3))], 1
            )
            normals[..., 2] += ~valid  # padding gets the benign normal (0, 0, 1)
            return jnp.asarray(normals)

        _GEOMETRY_CACHE[key] = (
            jnp.asarray(take), jnp.asarray(valid), pad(normal), pad(other)
        )
    return _GEOMETRY_CACHE[key]


def _gather(image, exclude, take, valid, normal, other) -> _Data:
    flat = image.reshape(-1, 3)
    target = flat[take].T
    usable = valid & jnp.all(jnp.isfinite(target), axis=0)
    if exclude is not None:
        usable &= ~exclude.reshape(-1)[take]
    # Clipping: a channel at exactly 1.0 on several pixels, where 1.0 is the image's
    # maximum, is an integer file's top code. (Float images brighter than 1 keep all.)
    at_top = jnp.any(target == 1, axis=0) & usable
    clipped = at_top & (jnp.max(jnp.where(usable, target, 0)) == 1) & (
        jnp.sum(at_top) > 1)
    usable &= ~clipped
    target = jnp.where(usable, target, 0)
    return _Data(normal, other, target, usable.astype(flat.dtype))


# ------------------------------------------------------------------------ the model


class _Lobe(eqx.Module):
    """What the nonlinear parameters set per pixel: `max(N·L, 0)` and `log` of the lobe
    cosine (a large negative number where the lobe is 0), so `spec = exp(alpha*log)`.
    """

    cos_light: Array  # (P,) averaged over the pixel's sub-samples
    log_cosine: Array  # (S, P) per sub-sample


class _Problem(eqx.Module):
    """Everything a residual evaluation needs besides the solver's parameters."""

    data: _Data
    light0: Vector  # the light direction (the start, when it is free)
    tangents: Array  # (2, 3) directions in which a free light may move
    init_colours: Array  # (9,) colours held fixed come from here
    lobe: _Lobe | None  # precomputed when the light is fixed
    model: AbstractSpecular
    free: Free = eqx.field(static=True)
    separable: bool = eqx.field(static=True)


_NO_LOBE = -1e30  # log of a zero lobe: exp(alpha * this) is exactly 0, gradients 0


def _lobe(problem: _Problem, offset: Array) -> _Lobe:
    if problem.lobe is not None:
        return problem.lobe
    return _lobe_for(problem.data.normal, _light(problem, offset), problem.model)


def _lobe_for(normal: Array, light: Vector, model: AbstractSpecular) -> _Lobe:
    view = jnp.array([0.0, 0.0, 1.0], dtype=normal.dtype)
    cos_light = dot(normal, light)
    gap = model.gap(normal, light, view)
    positive = (cos_light > 0) & (gap < 1 - tiny(normal.dtype))
    log_cosine = jnp.where(positive, jnp.log1p(-jnp.where(positive, gap, 0)), _NO_LOBE)
    return _Lobe(jnp.mean(jnp.maximum(cos_light, 0), axis=0), log_cosine)


def _light(problem: _Problem, offset: Array) -> Vector:
    if not problem.free.light:
        return problem.light0
    return normalise(problem.light0 + offset @ problem.tangents)


def _bases(lobe: _Lobe, log_alpha: Array) -> Array:
    """The three linear bases `(1, max(N·L, 0), spec)` averaged over each pixel's
    sub-samples, shape (3, P)."""
    spec = jnp.mean(jnp.exp(jnp.exp(log_alpha) * lobe.log_cosine), axis=0)
    return jnp.stack([jnp.ones_like(spec), lobe.cos_light, spec])


def _normal_equations(problem: _Problem, bases: Array):
    """Gram matrix of the bases (3×3) and their products with the target (3 bases ×
    3 channels), as one small matrix product over the pixels."""
    data = problem.data
    rows = jnp.concatenate([bases, data.target]) * data.weight  # (6, P)
    sums = rows @ bases.T  # (6, 3)
    return sums[:3], sums[3:].T


def _project(
    problem: _Problem, gram: Array, cross: Array, nonnegative: bool = True
) -> Array:
    """The best non-negative nine colours for fixed bases (variable projection).

    A ≤ 9×9 solve on the normal equations, then colours that come out negative are
    held at zero and the rest re-solved.
    """
    tie, fixed = problem.free.colour_map()
    dtype = gram.dtype
    normal_matrix = jnp.kron(gram, jnp.eye(3, dtype=dtype))  # (9, 9)
    fixed_colours = jnp.asarray(fixed, dtype) * problem.init_colours
    if tie.shape[1] == 0:
        return fixed_colours
    rhs = cross.reshape(9) - normal_matrix @ fixed_colours
    tie = jnp.asarray(tie, dtype)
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


def _split(problem: _Problem, params: Array):
    """`(log_alpha, light offset, free colours or None)` from the solver's vector."""
    offset = params[1:3] if problem.free.light else jnp.zeros(2, params.dtype)
    start = 1 + 2 * int(problem.free.light)
    colours = None if problem.separable else params[start:]
    return params[0], offset, colours


def _evaluate(problem: _Problem, params: Array):
    """`(nine colours, bases)` at the solver's parameters."""
    log_alpha, offset, z = _split(problem, params)
    lobe = _lobe(problem, offset)
    bases = _bases(lobe, log_alpha)
    if z is None:
        colours = _project(problem, *_normal_equations(problem, bases))
    else:
        tie, fixed = problem.free.colour_map()
        colours = jnp.asarray(tie, params.dtype) @ z + fixed * problem.init_colours
    return colours, bases


def _predict(colours: Array, bases: Array) -> Array:
    """Radiance per channel and pixel, (3, P), from the nine colours and the bases."""
    return colours.reshape(3, 3).T @ bases


def _residuals(params: Array, problem: _Problem) -> Array:
    colours, bases = _evaluate(problem, params)
    data = problem.data
    return (_predict(colours, bases) - data.target) * data.weight


def _loss(params: Array, problem: _Problem) -> Array:
    return jnp.sum(_residuals(params, problem) ** 2)


# ----------------------------------------------------------------------- the solve


def default_solver() -> optx.AbstractLeastSquaresSolver:
    """Levenberg-Marquardt with tolerances that terminate in float32.

    With `rtol = atol <= 1e-5` it may never stop in float32: at the rounding floor of
    the residuals every step is rejected, and termination is only tested on accepted
    steps. A normal-equations Cholesky solve suits the few nonlinear parameters.
    """
    return optx.LevenbergMarquardt(
        rtol=1e-4, atol=1e-5, linear_solver=lx.Normal(lx.Cholesky())
    )


def _grid_losses(problem: _Problem, log_alphas: Array) -> Array:
    """The projected loss at each exponent of a grid, from sums alone.

    One matrix product gives every grid point's normal equations; the loss follows
    from them without forming residuals.
    """
    data = problem.data
    w, y = data.weight, data.target
    lobe = _lobe(problem, jnp.zeros(2, y.dtype))
    d = lobe.cos_light
    spec = jnp.exp(jnp.exp(log_alphas)[:, None, None] * lobe.log_cosine)
    spec = jnp.mean(spec, axis=1)  # (G, P)
    rows = jnp.concatenate([jnp.stack([jnp.ones_like(d), d]), y]) * w  # (5, P)
    plain = rows @ jnp.stack([jnp.ones_like(d), d]).T  # (5, 2)
    with_spec = rows @ spec.T  # (5, G)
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
        q = _project(problem, gram, cross, nonnegative=False).reshape(3, 3)
        return jnp.sum(yy - 2 * jnp.sum(q * cross, 0) + jnp.sum(q * (gram @ q), 0))

    return jax.vmap(loss)(with_spec.T, spec_spec)


def _start(problem: _Problem, init_alpha) -> Array:
    """The solver's starting vector; `alpha` from a coarse grid unless given."""
    dtype = problem.data.target.dtype
    base = jnp.zeros(1 + 2 * int(problem.free.light), dtype)
    separable = dataclasses.replace(problem, separable=True)
    if init_alpha is None:
        grid = jnp.log(jnp.asarray(_ALPHA_GRID, dtype))
        log_alpha = grid[jnp.argmin(_grid_losses(problem, grid))]
    else:
        log_alpha = jnp.log(jnp.asarray(init_alpha, dtype))
    params = base.at[0].set(log_alpha)
    if not problem.separable:
        colours, _ = _evaluate(separable, params)
        tie, _ = problem.free.colour_map()
        z = jnp.linalg.pinv(jnp.asarray(tie, dtype)) @ colours
        params = jnp.concatenate([params, z])
    return params


def _assess(problem: _Problem, params: Array, solver_result):
    """Standard errors and the two flags at a solution.

    The Gauss-Newton matrix `JᵀJ` is assembled in the full parameter space (log alpha,
    the light offsets, the free colours), whatever the solver saw: its colour block is
    the bases' Gram matrix, and only the ≤ 3 nonlinear directions need derivatives.
    """
    dtype = params.dtype
    data, free = problem.data, problem.free
    w = data.weight
    colours, bases = _evaluate(problem, params)
    log_alpha, offset, _ = _split(problem, params)
    tie = jnp.asarray(free.colour_map()[0], dtype)  # (9, n_colour)
    residual = (_predict(colours, bases) - data.target) * w  # (3, P)

    def predict(nonlinear):
        la = nonlinear[0]
        off = nonlinear[1:] if free.light else offset
        lobe = _lobe(problem, off)
        return _predict(colours, _bases(lobe, la))

    nonlinear = jnp.concatenate([log_alpha[None]] + ([offset] if free.light else []))
    k_nl = nonlinear.size
    jac_nl = jax.jacfwd(predict)(nonlinear) * w[:, None]  # (3, P, k_nl)
    jac_nl = jnp.moveaxis(jac_nl, -1, 0)  # (k_nl, 3, P)
    weighted_bases = bases * w  # (3 bases, P)
    # Colour i (basis b, channel c) has derivative bases[b] in channel c only.
    nl_nl = jac_nl.reshape(k_nl, -1) @ jac_nl.reshape(k_nl, -1).T
    nl_colour = jnp.einsum("kcp,bp->kbc", jac_nl, weighted_bases).reshape(k_nl, 9)
    gram = weighted_bases @ bases.T
    colour_colour = jnp.kron(gram, jnp.eye(3, dtype=dtype))
    jtj = jnp.block([[nl_nl, nl_colour @ tie], [tie.T @ nl_colour.T,
                                                tie.T @ colour_colour @ tie]])

    def transpose_jacobian(r):
        """`Jᵀ r` for a weighted (3, P) array `r`, in the free parameters."""
        return jnp.concatenate([
            jac_nl.reshape(k_nl, -1) @ r.reshape(-1),
            tie.T @ (weighted_bases @ r.T).reshape(9),
        ])

    k = jtj.shape[0]
    pixels = jnp.sum(w)
    n = 3 * pixels
    rss = jnp.sum(residual**2)
    sigma2 = rss / jnp.maximum(n - k, 1)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(jtj), tiny(dtype)))
    eye = jnp.eye(k, dtype=dtype)
    inverse = jnp.linalg.solve(jtj * scale[:, None] * scale + 1e-7 * eye, eye)
    inverse = inverse * scale[:, None] * scale
    free_se = jnp.sqrt(jnp.maximum(jnp.diag(inverse) * sigma2, 0))
    alpha = jnp.exp(log_alpha)
    alpha_se = alpha * free_se[0]
    colour_cov = tie @ inverse[k_nl:, k_nl:] @ tie.T * sigma2
    colour_se = jnp.sqrt(jnp.maximum(jnp.diag(colour_cov), 0))
    colour_se = jnp.where(jnp.any(tie != 0, axis=1), colour_se, jnp.nan)

    # Identifiable: the highlight's shoulder is seen, its signal stands above the
    # noise and the image's own level, and alpha's standard error is small.
    spec_peak = jnp.max(jnp.where(w > 0, bases[2], 0))
    signal = jnp.max(colours[6:9]) * spec_peak
    level = jnp.max(jnp.abs(data.target))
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
    #   half as many samples per side) moves it by < 4 %. A highlight only a few
    #   pixels wide fails this, as its alpha depends on how the image averaged its
    #   pixels (see `supersample`).
    other_lobe = _lobe_for(data.other_normal, _light(problem, offset), problem.model)
    shift = (_predict(colours, _bases(other_lobe, log_alpha))
             - _predict(colours, bases)) * w
    free_colours = jnp.max(tie * colours[:, None], axis=0)  # each tie's value
    keep = jnp.concatenate([jnp.ones(k_nl, bool), free_colours > 0])
    bounded = jnp.where(keep[:, None] & keep[None, :], jtj * scale[:, None] * scale,
                        eye)
    gradients = jnp.stack([transpose_jacobian(residual), transpose_jacobian(shift)], 1)
    steps = scale[:, None] * jnp.linalg.solve(
        bounded + 1e-7 * eye, jnp.where(keep[:, None], gradients * scale[:, None], 0)
    )
    stationary = jnp.abs(steps[0, 0]) < 1e-3
    resolved = jnp.abs(steps[0, 1]) < _SAMPLING_TOLERANCE
    precise = 3 * alpha_se <= 0.05 * alpha
    finite = jnp.all(jnp.isfinite(colours)) & jnp.isfinite(log_alpha)
    converged = (solver_result == optx.RESULTS.successful) & finite & stationary
    converged = converged & identifiable & precise & resolved
    material = Material(alpha, colours[6:9], colours[3:6], colours[0:3])
    stderr = Material(alpha_se, colour_se[6:9], colour_se[3:6], colour_se[0:3])
    rms = jnp.sqrt(rss / jnp.maximum(n, 1))
    light = _light(problem, offset)
    return material, stderr, light, rms, pixels, identifiable, converged


def _problem(data: _Data, light0, init_colours, model, free, separable) -> _Problem:
    dtype = data.target.dtype
    light0 = normalise(jnp.asarray(light0, dtype))
    # Two unit tangents perpendicular to the starting light direction.
    helper = jnp.where(
        jnp.abs(light0[0]) < 0.9,
        jnp.array([1.0, 0, 0], dtype),
        jnp.array([0, 1.0, 0], dtype),
    )
    t1 = normalise(jnp.cross(light0, helper))
    tangents = jnp.stack([t1, jnp.cross(light0, t1)])
    lobe = None if free.light else _lobe_for(data.normal, light0, model)
    colours = jnp.asarray(init_colours, dtype)
    return _Problem(data, light0, tangents, colours, lobe, model, free, separable)


def _solve(
    image, exclude, geometry, light0, init_colours, init_alpha, model, free,
    separable, solver, max_steps,
) -> FitResult:
    take, valid, normal, other = geometry
    data = _gather(image, exclude, take, valid, normal.astype(image.dtype),
                   other.astype(image.dtype))
    problem = _problem(data, light0, init_colours, model, free, separable)
    params0 = _start(problem, init_alpha)
    if isinstance(solver, optx.AbstractMinimiser):
        # A minimiser sees one number, so no per-pixel state enters its loop.
        solution = optx.minimise(
            _loss, solver, params0, args=problem, max_steps=max_steps, throw=False
        )
    else:
        solution = optx.least_squares(
            _residuals, solver, params0, args=problem, max_steps=max_steps,
            throw=False,
        )
    params, result = solution.value, solution.result
    steps = solution.stats["num_steps"]
    assessed = _assess(problem, params, result)
    material, stderr, light, rms, pixels, identifiable, converged = assessed
    return FitResult(
        material, stderr, light, rms, pixels, steps, result, identifiable, converged
    )


_solve_one = eqx.filter_jit(_solve)


@eqx.filter_jit
def _solve_many(images, excludes, *args):
    # `excludes` is None or a stack; closures keep `args` (scene, solver) unbatched.
    if excludes is None:
        return jax.vmap(lambda image: _solve(image, None, *args))(images)
    return jax.vmap(lambda image, exclude: _solve(image, exclude, *args))(
        images, excludes
    )


_DEFAULT_SOLVER = None


def _arguments(scene: Scene, init: Material | None, solver):
    """The scene- and start-dependent arguments of a solve, as cheap host arrays."""
    global _DEFAULT_SOLVER
    if not isinstance(scene.light, Directional):
        raise ValueError("fit supports a directional light")
    if init is None:
        colours, init_alpha = np.zeros(9), None
    else:
        colours = np.concatenate(
            [np.asarray(init.ambient), np.asarray(init.diffuse),
             np.asarray(init.specular)]
        )
        init_alpha = np.asarray(init.alpha)
    if solver is None:
        if _DEFAULT_SOLVER is None:
            _DEFAULT_SOLVER = default_solver()
        solver = _DEFAULT_SOLVER
    light0 = np.asarray(scene.light.vector)
    return light0, colours, init_alpha, solver


def _check_image(image, scene: Scene, batched: bool):
    expected = (scene.height, scene.width, 3)
    shape = image.shape[1:] if batched else image.shape
    if tuple(shape) != expected or (batched and image.ndim != 4):
        what = "(batch, height, width, 3)" if batched else "(height, width, 3)"
        raise ValueError(
            f"image shape {image.shape} does not match the scene: expected {what} "
            f"with height, width = {scene.height}, {scene.width}"
        )


def fit(
    image,
    scene: Scene,
    model: AbstractSpecular,
    *,
    solver: optx.AbstractLeastSquaresSolver | optx.AbstractMinimiser | None = None,
    free: Free = Free(),
    init: Material | None = None,
    exclude=None,
    separable: bool = True,
    max_steps: int = 256,
    supersample: int = 1,
) -> FitResult:
    """Fit `model`'s exponent and colours to a linear image of `scene`'s sphere.

    **Arguments:**

    - `image`: linear radiance, shape `(height, width, 3)` matching the scene.
    - `scene`: where the sphere is and where the light comes from (directional light,
      orthographic camera).
    - `model`: `Phong()` or `Blinn()`; a Phong image fitted with `Blinn()` gives the
      best-matching Blinn exponent.
    - `solver`: any optimistix least-squares solver or minimiser; default
      `default_solver()`.
    - `free`: which parameters to fit (`Free()`: alpha, RGB specular, diffuse and
      ambient).
    - `init`: a starting `Material`; its colours are the values of colours held
      `"fixed"`, its `alpha` the start. Without it, `alpha` starts from the best of
      a coarse grid.
    - `exclude`: optional `(height, width)` boolean mask of pixels to leave out (for
      instance clipped pixels, which a file reader knows best). Pixels on the
      silhouette's edge and non-finite pixels are always left out, and so are
      clipped ones: a channel at exactly 1.0, the image's maximum, on several pixels.
    - `separable`: project out the linear colours (default) or hand every parameter
      to the solver.
    - `max_steps`: the solver's step limit.
    - `supersample`: model each pixel as the mean of `K×K` samples, as an
      anti-aliased renderer (or a camera's pixel area) does. `K = 1` samples pixel
      centres; a narrow highlight (a few pixels across) on an anti-aliased image
      needs `K ≥ 2` or `alpha` comes out low. The cost grows as `K²`.

    **Returns:**

    A `FitResult`. Compiled code is shared by every fit with the same image shape,
    solver, model and `free`; the geometry is cached per scene.
    """
    image = jnp.asarray(image)
    _check_image(image, scene, batched=False)
    exclude = None if exclude is None else jnp.asarray(exclude, bool)
    geometry = _geometry(scene, supersample)
    light0, colours, init_alpha, solver = _arguments(scene, init, solver)
    return _solve_one(image, exclude, geometry, light0, colours, init_alpha, model,
                      free, separable, solver, max_steps)


def fit_batch(
    images,
    scene: Scene,
    model: AbstractSpecular,
    *,
    solver: optx.AbstractLeastSquaresSolver | optx.AbstractMinimiser | None = None,
    free: Free = Free(),
    init: Material | None = None,
    exclude=None,
    separable: bool = True,
    max_steps: int = 256,
    supersample: int = 1,
) -> FitResult:
    """`fit` for a stack of images of one scene, `(batch, height, width, 3)`.

    One compilation serves the whole stack (`vmap`). With more than one local device
    the batch is split across them along its first axis (`jax.sharding`), padding it
    to a multiple of the device count; results come back in order. `exclude` is
    `None` or a `(batch, height, width)` mask. Every field of the returned
    `FitResult` has a leading batch axis.
    """
    images = jnp.asarray(images)
    _check_image(images, scene, batched=True)
    batch = images.shape[0]
    excludes = None if exclude is None else jnp.asarray(exclude, bool)
    devices = jax.local_devices()
    if len(devices) > 1:
        images, excludes = _shard(images, excludes, devices)
    geometry = _geometry(scene, supersample)
    light0, colours, init_alpha, solver = _arguments(scene, init, solver)
    result = _solve_many(images, excludes, geometry, light0, colours, init_alpha,
                         model, free, separable, solver, max_steps)
    return jax.tree_util.tree_map(lambda leaf: leaf[:batch], result)


def _shard(images, excludes, devices):
    """Pad the batch to a multiple of the device count and split it across them."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    batch = images.shape[0]
    padded = -(-batch // len(devices)) * len(devices)

    def pad(x):
        if x is None or padded == batch:
            return x
        # Padding repeats the last image, so the extra fits are well posed.
        return jnp.concatenate([x, jnp.repeat(x[-1:], padded - batch, axis=0)])

    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)),
                             PartitionSpec("batch"))
    images, excludes = pad(images), pad(excludes)
    images = jax.device_put(images, sharding)
    if excludes is not None:
        excludes = jax.device_put(excludes, sharding)
    return images, excludes
