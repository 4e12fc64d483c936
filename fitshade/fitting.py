"""Recovering shininess and colours from an image with optimistix.

The pixel model `ambient + diffuse*max(N·L, 0) + specular*spec_alpha` is linear in the
nine colour parameters and nonlinear only in `alpha` (and the light direction, when it
is free). By default the fit is *separable* (variable projection, `fitshade/_fit/`):
the solver sees only the nonlinear parameters, through a residual of a few numbers
with the same norm, gradient and Gauss-Newton matrix as the per-pixel one. The
surface geometry is computed once per scene and cached (`_fit/pixels.py`).
"""

import functools
import os
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import _checks, _level, kept_traces, program_memory, transmittance
from ._custom_types import Array, Scalar, Vector
from ._fit import censoring
from ._fit import pixels as _pixels
from ._fit.assessment import assess, lower_bound_at, misfit_is_the_lobes_at
from ._fit.cache import BoundedCache, IdentityCache, value_key
from ._fit.colour_map import colour_map_of
from ._fit.geometry_check import sphere_sensitivity
from ._fit.problem import colour_map as problem_colour_map
from ._fit.problem import make_problem
from ._fit.program_model import program_model
from ._fit.residual import (
    compact_loss,
    compact_residual,
    compact_residual_and_sums,
    joint_loss,
    joint_residual,
)
from ._fit.start import start
from .models import AbstractSpecular
from .rendering import Material
from .response import PixelResponse, resolve
from .scene import Directional, Orthographic, Pinhole, Scene
from .solvers import default
from .verdict import Reason, code_of, reason_code

ColourFreedom = Literal["rgb", "grey", "fixed", "zero"]
_BLOCKS = ("ambient", "diffuse", "specular")  # the order of the linear bases 1, d, s
_ALPHA_GRID = np.geomspace(0.5, 8000.0, 41)  # starting exponents, 27 % apart


class Free(eqx.Module):
    """Which parameters the fit frees besides `alpha` (always free).

    Colours are `"rgb"` (three values), `"grey"` (one value for all channels),
    `"fixed"` (held at `init`'s value) or `"zero"`. `light=True` also fits the light
    direction (a directional light only, with either camera), starting from the
    scene's.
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
    - `light`: the unit light direction (fitted when `Free.light`); for a point
      light, its direction from the sphere's centre.
    - `rms`: root-mean-square residual over the pixels used.
    - `noise`: the image's noise σ (linear units), measured on the residual's
      pixel-to-pixel variation, which no smooth misfit reaches.
    - `misfit`: `rms / max(noise, 1e-3 · the image's level)`; near 1 when the
      model explains the image (the floor: noiseless renders, found spheres).
    - `adequate`: `misfit <= 1.5`, the model explains the image to within its noise.
      Not part of `converged`: a Blinn lobe fitted to a Phong image is an
      approximation on purpose.
    - `supersample`: the `K` of the `K×K` pixel sampling the fit modelled.
    - `blur`: the `σ` (pixels) of the Gaussian point-spread the fit modelled.
    - `pixels`: how many pixels entered the fit.
    - `clipped`: how many clipped pixels (a channel at the top code) lie among the
      pixels the fit may use; they are censored ("at least this bright"): those
      the fitted material predicts below the clip level are among `pixels`, the
      rest are not.
    - `steps`, `result`: the solver's step count and its `optimistix.RESULTS`.
    - `identifiable`: whether the image determines `alpha` (a visible highlight with
      signal above the noise and a small standard error).
    - `reason`: the check that decided `converged` (`fitshade.Reason`: `converged`
      when all pass, else the first that fails; `fs.Reason[result.reason]` says it
      in words, `fs.reason_name(result.reason)` gives its name).
    - `converged`: the solver succeeded; the solution is a stationary point (a last
      Gauss-Newton step would move `alpha` by < 0.1 %); `alpha` is identifiable and
      precise (three standard errors within 5 %, the standard error robust to a
      misfit that is correlated over the sphere — or the classical one where
      that misfit is not the geometry's: a highlight of another shape over the
      right sphere and light, see `fitshade._fit.assessment`); and, unless the
      pixel sampling was given or found from the image, it does not hang on it
      (another sampling of each pixel would move it by < 2.5 %: a highlight a few
      pixels wide fails this, see `supersample`). The solver's own success flag is
      not enough: optimistix reports success on an image without a highlight, with
      `alpha` left where it started.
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
    noise: Scalar
    misfit: Scalar
    adequate: Array
    supersample: Array
    blur: Scalar
    reason: Reason
    clipped: Array
    alpha_lower_bound: Scalar


# ----------------------------------------------------------------------- the solve


def _solve(
    image, exclude, geometry, light0, init_colours, init_alpha, sampling, colours,
    model, free, separable, solver, max_steps, robust=True, geometry_check=False,
    bound=None,
) -> FitResult:
    # A separable fit finds its bound on alpha, where it needs one, in a program of
    # its own (`_with_lower_bound`); a joint fit's solution holds its colours, so
    # its program finds the bound. (`inf` is a bound left to find.)
    bound = not separable if bound is None else bound
    # At the standard level: any positive scale float32 holds fits alike.
    image, level = _level.in_program(image)
    pixels = _pixels.gather(image, exclude, geometry)
    problem = make_problem(pixels, geometry, light0, init_colours * level, colours,
                           model, free, separable)
    params0 = start(problem, geometry.start, init_alpha, _ALPHA_GRID)
    if separable:
        residual, loss = compact_residual, compact_loss
    else:
        residual, loss = joint_residual, joint_loss
    at_solution = None
    if isinstance(solver, optx.AbstractMinimiser):
        solution = optx.minimise(
            loss, solver, params0, args=problem, max_steps=max_steps, throw=False
        )
    elif separable and isinstance(solver, optx.AbstractGaussNewton):
        # The Gauss-Newton family keeps the `aux` of its last accepted point, the
        # solution, in its state (`solution.aux` is the one before): the assessment
        # reuses those sums instead of evaluating the solution again.
        solution = optx.least_squares(
            compact_residual_and_sums, solver, params0, args=problem,
            has_aux=True, max_steps=max_steps, throw=False,
        )
        at_solution = solution.state.aux
    else:
        solution = optx.least_squares(
            residual, solver, params0, args=problem, max_steps=max_steps, throw=False
        )
    a = assess(problem, solution.value, solution.result, at_solution,
               sampling[1].astype(jnp.int32), robust, geometry.tiles, geometry_check,
               blur=sampling[2], bound=bound)
    return _level.restored(FitResult(
        material=a.material, stderr=a.stderr, light=a.light, rms=a.rms,
        pixels=a.pixels, steps=solution.stats["num_steps"], result=solution.result,
        identifiable=a.identifiable, converged=a.reason == Reason.converged,
        noise=a.noise,
        misfit=a.misfit, adequate=a.adequate,
        supersample=sampling[0].astype(jnp.int32), blur=sampling[2],
        reason=a.reason, clipped=jnp.zeros((), jnp.int32),
        alpha_lower_bound=a.alpha_lower_bound), level)


def _solve_stack(groups, excludes, geometry, light0, init_colours, init_alphas,
                 sampling, colours, model, free, separable, solver, max_steps, robust,
                 geometry_check=False):
    """The fits of a stack split into groups `(G, size, ...)`, one vmapped solve per
    group in turn, as one stack `(G * size, ...)`: a vmapped solver loop runs until
    its slowest image is done, so small groups waste fewer steps than one vmap over
    the whole stack. `init_alphas` holds each image's start, grouped as the images
    `(G, size)` (NaN: the starting grid)."""
    # Closures keep the scene and the solver unbatched.
    def solve_one(image, exclude, start):
        return _solve(image, exclude, geometry, light0, init_colours, start,
                      sampling, colours, model, free, separable, solver, max_steps,
                      robust, geometry_check, bound=False)

    result = jax.lax.map(lambda group: jax.vmap(solve_one)(*group),
                         (groups, excludes, init_alphas))
    return jax.tree_util.tree_map(
        lambda leaf: leaf.reshape(-1, *leaf.shape[2:]), result)


@functools.cache
def _split_solver(solve):
    """`solve` (`_solve` or `_solve_stack`) taking its solver as two arguments, its
    arrays (traced) and the rest (static, in `_Settings`), for `jax.jit`."""
    def fit_program(images, excludes, geometry, light0, init_colours, init_alpha,
                    sampling, colours, solver_arrays, model, settings):
        solver = eqx.combine(solver_arrays, settings.solver_rest)
        return solve(images, excludes, geometry, light0, init_colours, init_alpha,
                     sampling, colours, model, settings.free, settings.separable,
                     solver, settings.max_steps, settings.robust,
                     settings.geometry_check)

    return fit_program


class _Settings:
    """A fit program's static arguments as one value with its hash made once:
    `jax.jit` hashes its static arguments on every call, and a `Free` or a
    solver's static part (Modules) takes tens of microseconds to hash, a share
    of a small fit. Made through `_settings`, once per combination of objects."""

    __slots__ = ("free", "separable", "solver_rest", "max_steps", "robust",
                 "geometry_check", "_values", "_hash")

    def __init__(self, free, separable, solver_rest, max_steps, robust,
                 geometry_check):
        self.free, self.separable, self.solver_rest = free, separable, solver_rest
        self.max_steps, self.robust, self.geometry_check = (max_steps, robust,
                                                            geometry_check)
        self._values = (free, separable, solver_rest, max_steps, robust,
                        geometry_check)
        self._hash = hash(self._values)

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return isinstance(other, _Settings) and (
            self is other or (self._hash == other._hash
                              and self._values == other._values))


_SETTINGS = BoundedCache(32)


def _settings(free, separable, solver_rest, max_steps, robust,
              geometry_check) -> _Settings:
    """The `_Settings` of these values, one object while the same objects come
    back (looked up by their identity: hashing them is what it saves)."""
    # The entry holds `free` and `solver_rest`: their ids are not reused while
    # it lives.
    key = (id(free), separable, id(solver_rest), max_steps, robust, geometry_check)
    return _SETTINGS.get(key, lambda: _Settings(
        free, separable, solver_rest, max_steps, robust, geometry_check))


# On XLA:CPU the default fusion emitters make the first fit compile markedly slower
# and run no faster (`benchmarks/compile_options.py` measures it).
_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
# `_Settings` (the model is traced: `program_model`)
_STATIC = (10,)


def compiler_options() -> dict:
    """The XLA options fits compile with on the default backend. With the
    environment variable `FITSHADE_XLA_DEFAULTS=1` none, so that XLA's defaults can
    be measured against them (`benchmarks/compile_options.py`)."""
    if os.environ.get("FITSHADE_XLA_DEFAULTS") == "1":
        return {}
    return dict(_CPU_OPTIONS) if jax.default_backend() == "cpu" else {}


@functools.cache
def _jitted(function, backend):
    return jax.jit(function, static_argnums=_STATIC,
                   compiler_options=compiler_options())


def _compiled(function):
    """`function` jitted with its static arguments, once per backend (a plain
    `jax.jit`: its dispatch is far cheaper than `eqx.filter_jit`'s)."""
    program_memory.release_if_crowded()
    return _jitted(function, jax.default_backend())


_IMPRECISE = code_of("imprecise")
_SPLIT = BoundedCache(16)
_SPLIT_OF = BoundedCache(16)  # by identity: (solver, split)


def _split(solver):
    """`solver`'s arrays (traced) and the rest (static), keyed by its values (the
    same solver object again is found by its identity, without its key)."""
    # The entry holds the solver: its id is not reused while the entry lives.
    return _SPLIT_OF.get(id(solver), lambda: (solver, _SPLIT.get(
        value_key(solver), lambda: eqx.partition(solver, eqx.is_array))))[1]


def _arguments(scene: Scene, init: Material | None, solver, free: Free):
    """The scene- and start-dependent arguments of a solve, as cheap host arrays."""
    _pixels.check_supported(scene)
    if free.light and not isinstance(scene.light, Directional):
        raise ValueError("Free(light=True) fits a Directional light's direction; "
                         "a Point light is held where it is")
    # No start is a NaN alpha (the program then starts from its grid), so that
    # fits with and without a start (a refit from the last one) share a program.
    if init is None:
        colours, init_alpha = np.zeros(9), np.float32(np.nan)
    else:
        colours = np.concatenate(
            [np.asarray(init.ambient), np.asarray(init.diffuse),
             np.asarray(init.specular)]
        )
        init_alpha = np.asarray(init.alpha, np.float32)
    if solver is None:
        solver = default()
    if isinstance(scene.light, Directional):
        light0 = np.asarray(scene.light.vector)
    else:
        # A point light is reported as its direction from the sphere's centre.
        centre = (np.asarray(scene.sphere.centre) if isinstance(scene.camera, Pinhole)
                  else np.zeros(3))
        light0 = np.asarray(scene.light.position) - centre
    return light0, colours, init_alpha, solver


@functools.cache
def _result_template() -> FitResult:
    """A `FitResult` of placeholders: the structure a saved trace's leaves fill."""
    m = Material(1.0, 0.0, 0.0, 0.0)
    zero = np.zeros(())
    return FitResult(material=m, stderr=m, light=np.zeros(3), rms=zero, pixels=zero,
                     steps=zero, result=optx.RESULTS.successful, identifiable=zero,
                     converged=zero, noise=zero, misfit=zero, adequate=zero,
                     supersample=zero, blur=zero, reason=Reason.converged,
                     clipped=zero, alpha_lower_bound=zero)


def clear_geometry_cache() -> None:
    """Forget the geometry (normals, lobes, pixel layout) kept per scene, so that
    the next fit of a scene builds it again, as a new process would."""
    _pixels.clear_geometry()


_DEVICE_CODES = IdentityCache(4)


@functools.lru_cache(maxsize=8)
def _nothing_excluded(shape: tuple):
    """All-zero pixel codes of `shape` on the device, made once per shape."""
    return _pixels.on_device(np.zeros(shape, np.uint8))


def _check_exclude(exclude, shape):
    """`exclude` on the device as the pixel codes of `shape` (`pixels.EXCLUDED`
    where it is set; uint8 codes as they are; none excluded for None: one
    compiled program serves fits with and without a mask)."""
    if exclude is None:
        return _nothing_excluded(tuple(shape))
    mask = exclude if isinstance(exclude, jax.Array) else np.asarray(exclude)
    if tuple(mask.shape) != tuple(shape):
        raise ValueError(f"exclude has shape {tuple(mask.shape)}, expected "
                         f"{tuple(shape)} (one flag per pixel)")
    if mask.dtype == np.uint8:
        return _pixels.on_device(mask, np.uint8)
    if isinstance(mask, jax.Array):
        # A device array cannot change: its codes are made once while it lives.
        return _DEVICE_CODES.get(mask, _device_codes)
    return _pixels.on_device(_excluded(mask != 0), np.uint8)


def _device_codes(mask: jax.Array) -> jax.Array:
    # On the host: a few operations on a device array would each be a dispatch.
    return _pixels.on_device(_excluded(np.asarray(mask) != 0), np.uint8)


def _excluded(masks) -> np.ndarray:
    """Pixel codes (uint8) with `pixels.EXCLUDED` where boolean `masks` is set."""
    return masks.astype(np.uint8) * _pixels.EXCLUDED


def _codes(masks: np.ndarray, clipped_index) -> np.ndarray:
    """Pixel codes (uint8) from boolean `masks` (`(H, W)`, or a stack) and the
    clipped pixels' flat indices (per image of a stack), all marked `CLIPPED`."""
    codes = _excluded(masks)
    if masks.ndim == 2:
        codes.reshape(-1)[clipped_index] |= _pixels.CLIPPED
        return codes
    for i, index in enumerate(clipped_index):
        if index is not None:
            codes[i].reshape(-1)[index] |= _pixels.CLIPPED
    return codes


@_level.checked(batched=False)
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
    uncertainty: Literal["robust", "white"] = "robust",
    supersample: int | Literal["auto"] | None = None,
    response: PixelResponse | Literal["auto"] | None = None,
    layout: Literal["sphere", "lit"] = "sphere",
    sphere_uncertainty=None,
) -> FitResult:
    """Fit `model`'s exponent and colours to a linear image of `scene`'s sphere.

    **Arguments:**

    - `image`: linear radiance, shape `(height, width, 3)` matching the scene.
    - `scene`: where the sphere is and where the light comes from: the orthographic
      camera (`Sphere`) or the pinhole (`SphereAt`), with a `Directional` or a
      `Point` light. The light is held fixed unless `free.light` (directional
      only).
    - `model`: `Phong()`, `Blinn()`, `GGX()` or `Beckmann()` (for these two
      `alpha` is `1/m²` of the roughness `m`: `material.roughness` reads it, and
      its standard error is `m·stderr.alpha/(2·alpha)`); a Phong image fitted with
      `Blinn()` gives the best-matching Blinn exponent.
    - `solver`: any optimistix least-squares solver or minimiser; default
      `default_solver()`.
    - `free`: which parameters to fit (`Free()`: alpha, RGB specular, diffuse and
      ambient).
    - `init`: a starting `Material`; its colours are the values of colours held
      `"fixed"`, its `alpha` the start. Without it, `alpha` starts from a grid of
      41 exponents from 0.5 to 8000, refined by a parabola through the best.
    - `exclude`: optional `(height, width)` boolean mask of pixels to leave out (for
      instance clipped pixels, which a file reader knows best). Pixels on the
      silhouette's edge and non-finite pixels are always left out. Clipped pixels
      (a channel at exactly 1.0, the image's maximum, on several pixels) not
      excluded are censored: they say "at least this bright", so those the fit
      predicts at or above 1.0 stay out and the rest enter at their value, the
      fit refitted from its solution until that set stops changing (at most 4
      refits; `FitResult.clipped` counts them).
    - `separable`: project out the linear colours (default) or hand every parameter
      to the solver.
    - `max_steps`: the solver's step limit.
    - `uncertainty`: `"robust"` (default): `alpha`'s standard error is the larger
      of the classical one and one that holds when the residual is correlated over
      the sphere (a misfit); `"white"`: the classical one alone, for images that a
      model matches on purpose only approximately, such as one lobe fitted to a
      noiseless render of another (`equivalent_alpha`).
    - `supersample`: model each pixel as the mean of `K×K` samples, as an
      anti-aliased renderer (or a camera's pixel area) does. `K = 1` samples pixel
      centres, as a point-sampled render (no anti-aliasing) has them; a narrow
      highlight (a few pixels across) on an anti-aliased image needs `K ≥ 2` or
      `alpha` comes out low. The cost grows as `K²`. `"auto"` finds the sampling
      from the silhouette's edge (`fitshade.detect.estimate_supersample`): a hard
      outline is point-sampled, partial coverage along it tells `K`. A given or
      found sampling is *known*: `converged` then does not ask whether `alpha`
      hangs on it. `None` (default) fits pixel centres as an assumption, and a fit
      whose `alpha` would move with another sampling is not `converged`. At most
      `fitshade.response.MAX_SUPERSAMPLE` (8).
    - `response`: the pixel response as one value, instead of `supersample`: a
      `fs.PixelResponse(K, known, blur, blur_stderr)` (for instance one found
      once with `fs.pixel_response(image, scene)` and reused; `blur` is a lens's
      Gaussian point-spread σ in pixels), or `"auto"`.
    - `layout`: how the compiled program lays out the fit: `"sphere"` (default)
      every pixel on the sphere and the general colour system, so that fits of one
      sphere under any light and with any `Free` (of one `light` setting) share
      one compiled program; `"lit"` only the rows the light can reach, and
      per-channel colour systems where no colour is grey: a program per light
      (its lit-pixel count) and per kind of `Free`, each a little faster to run
      and to compile (`benchmarks/layout.py`).
    - `sphere_uncertainty`: the sphere's standard errors `(σcx, σcy, σr)` in
      pixels, or their covariance `(3, 3)`, for a sphere found from the image
      (`fitshade.detect.find_sphere(image, with_stderr=True)`); orthographic
      camera and directional light only. Every standard error then also holds
      the part due to it, `∂p/∂s · cov · ∂p/∂sᵀ`, the derivative `∂p/∂s` of the
      solution in the sphere from the Gauss-Newton normal equations with the
      sphere free (the implicit function theorem; one more pass over the
      pixels, a second compiled program). The flags judge the fit on the sphere
      given. With clipped pixels, the derivative is taken on the pixels the fit
      may use, the clipped ones included.

    An image whose peak is far from 1 (outside [2⁻¹⁰, 2²⁰]) is fitted multiplied
    by the power of two that brings it near 1, and its colours, their errors, the
    rms and the noise are given back in its own units: any positive scale that
    float32 holds gives the same `alpha`.

    **Raises:**

    `ValueError` / `TypeError` naming the argument: a shape that does not match
    the scene, `max_steps` not a whole number >= 1, `supersample` above 8, an
    `exclude` that is not boolean, an image with no finite pixel left to fit.

    **Returns:**

    A `FitResult`. Compiled code is shared by every fit with the same image shape,
    solver, model structure (Phong or Blinn; GGX or Beckmann of one Fresnel and
    diffuse term), pixel sampling `K`, `free.light` and count of pixels on the
    sphere (padded to steps 19 % apart), whatever the light and the colours
    `free` frees (with `layout="lit"`, the pixels the lobe can reach key it, and
    the colour freedoms with a grey colour share one program and those without
    share another). The geometry is cached per scene.
    """
    image = _checks.image_array(image)
    # Through the class: a Module's bound method is a Module made on each access.
    type(scene).check_image(scene, image)
    covariance = _sphere_covariance(sphere_uncertainty, scene)
    response = resolve(supersample, response, image, scene, batched=False)
    every_row_lit = _every_row_lit(layout)

    def run(model, init):
        return _censored(image, scene, model, solver=solver, free=free, init=init,
                         exclude=exclude, separable=separable, max_steps=max_steps,
                         response=response, every_row_lit=every_row_lit,
                         robust=_robust(uncertainty))

    result, model = transmittance.consistent_fit(run, model, init)
    if covariance is None:
        return result
    return _with_sphere_part(result, covariance, image, scene, model, free,
                             separable, exclude, response, every_row_lit)


def _sphere_covariance(uncertainty, scene: Scene) -> np.ndarray | None:
    """`sphere_uncertainty` as a covariance `(3, 3)` in pixels², checked."""
    if uncertainty is None:
        return None
    if not (isinstance(scene.camera, Orthographic)
            and isinstance(scene.light, Directional)):
        raise ValueError("sphere_uncertainty needs the orthographic camera and a "
                         "directional light")
    value = np.asarray(uncertainty, np.float64)
    if value.shape == (3,) and np.all(np.isfinite(value)) and np.all(value >= 0):
        return np.diag(value**2)
    if (value.shape == (3, 3) and np.all(np.isfinite(value))
            and np.allclose(value, value.T)
            and np.all(np.linalg.eigvalsh(value) >= -1e-12 * np.abs(value).max())):
        return value
    raise ValueError("sphere_uncertainty must be (σcx, σcy, σr), each finite and "
                     ">= 0, or a symmetric positive semi-definite (3, 3) covariance")


def _with_sphere_part(result: FitResult, covariance, image, scene, model, free,
                      separable, exclude, response, every_row_lit) -> FitResult:
    """`result` with the sphere's uncertainty `covariance` (pixels²) added to its
    standard errors."""
    geometry = _pixels.geometry(scene, model, response, image.dtype,
                                free.light or every_row_lit)
    colour_map, keyed = _colour_layout(free, separable, every_row_lit)
    m = result.material
    light0 = (np.asarray(result.light) if free.light
              else _arguments(scene, None, None, free)[0])
    nine = np.concatenate([np.asarray(m.ambient), np.asarray(m.diffuse),
                           np.asarray(m.specular)]).astype(image.dtype)
    theta = np.zeros(1 + 2 * int(free.light), image.dtype)
    theta[0] = np.log(float(m.alpha))
    arrays = (_pixels.on_device(image), _check_exclude(exclude, image.shape[:-1]),
              geometry, light0, nine, colour_map, theta)
    if kept_traces.enabled():
        d_alpha, d_colours = kept_traces.solve(
            _sphere_derivatives, (0, 0), arrays, (model, keyed, separable),
            compiler_options(), kind="sphere")
    else:
        d_alpha, d_colours = _sphere_derivatives_program()(*arrays, model, keyed,
                                                           separable)
    # Pixels to the derivative's sphere parameters: centre offsets in radii (eye
    # space, y up: against the rows) and the log radius.
    r = float(scene.sphere.radius)
    to_eye = np.diag([1 / r, -1 / r, 1 / r])
    eye = to_eye @ covariance @ to_eye.T
    d_alpha, d_colours = np.asarray(d_alpha, np.float64), np.asarray(d_colours,
                                                                     np.float64)
    alpha_var = float(m.alpha) ** 2 * float(d_alpha @ eye @ d_alpha)
    colour_var = np.einsum("is,st,it->i", d_colours, eye, d_colours)
    se = result.stderr

    def widened(value, extra):
        return np.sqrt(np.asarray(value, np.float64) ** 2 + extra).astype(
            np.asarray(value).dtype)

    # Leaf by leaf (not a new `Material`): a colour the fit holds (zero or fixed)
    # has a NaN error, which stays NaN and which `Material`'s check would refuse.
    stderr = eqx.tree_at(
        lambda x: (x.alpha, x.specular, x.diffuse, x.ambient), se,
        (widened(se.alpha, alpha_var), widened(se.specular, colour_var[6:9]),
         widened(se.diffuse, colour_var[3:6]), widened(se.ambient, colour_var[0:3])))
    return eqx.tree_at(lambda x: x.stderr, result, stderr)


def _sphere_derivatives(image, exclude, geometry, light0, nine, colours, theta,
                        model, free, separable):
    """The solution's derivatives in the sphere (`geometry_check.
    sphere_sensitivity`): of `log alpha` `(3,)` and of the nine colours `(9, 3)`
    in the image's units."""
    image, level = _level.in_program(image)
    pixels = _pixels.gather(image, exclude, geometry)
    problem = make_problem(pixels, geometry, light0, jnp.zeros(9, image.dtype),
                           colours, model, free, separable)
    sensitivity = sphere_sensitivity(problem, theta, nine * level)
    tie, _ = problem_colour_map(problem, image.dtype)
    return sensitivity[0], tie @ sensitivity[theta.size:] / level


@functools.cache
def _sphere_derivatives_program():
    return jax.jit(_sphere_derivatives, static_argnums=(7, 8, 9),
                   compiler_options=compiler_options())


def _censored(image, scene, model, *, init, exclude, **options) -> FitResult:
    """`_fit` with the image's clipped pixels censored (`fitshade._fit.censoring`):
    left out, then those the fit predicts below the clip level put back, until
    that set stops changing. An image without clipped pixels is one `_fit`."""
    clipped = _clipped_interior(image, scene, model, exclude, options)
    if clipped is None:
        return _fit(image, scene, model, init=init, exclude=exclude, **options)
    free = options["free"]
    response = options["response"]

    def fit_with(mask, previous):
        start = init if previous is None else _restart(init, previous.material.alpha)
        return _fit(image, scene, model, init=start,
                    exclude=_codes(mask, clipped.index), **options)

    def predict(result, index):
        light = np.asarray(result.light) if free.light else None
        return censoring.predicted(scene, model, response, result.material,
                                   light, index)

    result = censoring.censored_fit(fit_with, predict, clipped,
                                    None if exclude is None else np.asarray(exclude),
                                    image.shape[:-1])
    return eqx.tree_at(lambda r: r.clipped, result,
                       jnp.asarray(clipped.index.size, jnp.int32))


def _clipped_interior(image, scene, model, exclude, options
                      ) -> censoring.Clipped | None:
    """The clipped pixels among those `image`'s fit may use, or None where there are
    none (or `exclude` has the wrong shape: `_fit` says so)."""
    top = censoring.top_code(image)
    if top is None:
        return None
    if exclude is not None and tuple(np.shape(exclude)) != tuple(image.shape[:-1]):
        return None
    clipped = censoring.clipped_pixels(
        image, top, None if exclude is None else np.asarray(exclude, bool),
        _interior(scene, model, image.dtype, options))
    return clipped if clipped.index.size else None


def _interior(scene, model, dtype, options) -> np.ndarray:
    """The flat indices of the pixels a fit of `scene` may use (its geometry's)."""
    free = options["free"]
    geometry = _pixels.geometry(
        scene, model, options["response"], dtype,
        free.light or options.get("every_row_lit", True))
    return np.asarray(geometry.take)[np.asarray(geometry.valid)]


def _restart(init: Material | None, alpha) -> Material:
    """A start at `alpha` that holds `init`'s colours (those of colours held
    `"fixed"`)."""
    if init is None:
        return Material(alpha, 0.0, 0.0, 0.0)
    return Material(alpha, init.specular, init.diffuse, init.ambient)


def _every_row_lit(layout) -> bool:
    if layout not in ("lit", "sphere"):
        raise ValueError(f"layout must be 'lit' or 'sphere', got {layout!r}")
    return layout == "sphere"


def _robust(uncertainty) -> bool:
    if uncertainty not in ("robust", "white"):
        raise ValueError(f"uncertainty must be 'robust' or 'white', got "
                         f"{uncertainty!r}")
    return uncertainty == "robust"


def _fit(image, scene, model, *, solver, free, init, exclude, separable, max_steps,
         response: PixelResponse, every_row_lit=True, robust=True) -> FitResult:
    """`fit` with its arguments resolved. With `every_row_lit` every pixel counts
    as lit, so that the compiled code's shapes depend on the sphere alone, not on
    the light. The caller has checked `image` (`_checks.image_array`,
    `Scene.check_image`)."""
    sampling = response.as_array()
    max_steps = int(max_steps)  # checked at the call (`_level.checked`)
    exclude = _check_exclude(exclude, image.shape[:-1])
    image = _pixels.on_device(image)
    geometry = _pixels.geometry(scene, model, response, image.dtype,
                                free.light or every_row_lit)
    light0, colours, init_alpha, solver = _arguments(scene, init, solver, free)
    colour_map, free = _colour_layout(free, separable, every_row_lit)
    arrays = (image, exclude, geometry, light0, colours, init_alpha, sampling,
              colour_map)
    checked = robust and _geometry_checked(scene)
    if checked and separable:
        # Most fits converge or fail without the geometry check, so the fit
        # program leaves it out; one that only its precision keeps from converging
        # asks it at its solution, in a small program of its own (compiled only
        # where a fit asks).
        result = _solve_program(arrays, model, free, separable, solver, max_steps,
                                robust, False)
        if reason_code(result.reason) == _IMPRECISE and _geometry_explains(
                arrays, model, free, result):
            result = eqx.tree_at(lambda r: (r.reason, r.converged), result,
                                 (Reason.converged, jnp.ones((), bool)))
        return _with_lower_bound(arrays, model, free, result)
    if checked:
        # A joint fit's solution holds its colours: one that may ask the check
        # (identifiable, not converged) runs again with it in its program.
        result = _solve_program(arrays, model, free, separable, solver, max_steps,
                                robust, False)
        if not bool(result.identifiable) or bool(result.converged):
            return result
    result = _solve_program(arrays, model, free, separable, solver, max_steps,
                            robust, checked)
    return _with_lower_bound(arrays, model, free, result) if separable else result


def _with_lower_bound(arrays, model, free, result: FitResult) -> FitResult:
    """`result` (a separable fit's) with its bound on alpha found where the fit
    program left it to find (`inf`: a highlight seen whose alpha the image does
    not resolve), in a small program of its own: the loss's scan below the
    solution is a tenth of the fit program, and few fits need it."""
    if not np.isinf(np.asarray(result.alpha_lower_bound)):
        return result
    bound = _at_solution(_bound_at, arrays, model, free, result)
    return eqx.tree_at(lambda r: r.alpha_lower_bound, result, bound)


def _geometry_explains(arrays, model, free, result: FitResult) -> bool:
    """Whether a separable fit that ends `imprecise` converges with the geometry
    check (`assess(..., geometry_check=True)`): the misfit behind its robust
    error is not the geometry's. Asked at its solution, in a small program of its
    own."""
    return bool(_at_solution(_check_at, arrays, model, free, result))


def _at_solution(function, arrays, model, free, result: FitResult):
    """`function` (`_bound_at` or `_check_at`) of `arrays` (`_fit`'s) at a
    separable fit's solution: its `alpha`, its light and alpha's standard error
    (the colours are projected again)."""
    program = _solution_program(function, jax.default_backend())
    return program(*arrays, jnp.log(result.material.alpha), result.light,
                   result.stderr.alpha, program_model(model), free)


@functools.cache
def _solution_program(function, backend):
    program_memory.release_if_crowded()
    return jax.jit(function, static_argnums=(12,),
                   compiler_options=compiler_options())


def _bound_at(image, exclude, geometry, light0, init_colours, init_alpha, sampling,
              colours, log_alpha, fitted_light, alpha_stderr, model, free):
    """`assess`'s bound on alpha at a separable fit's solution, without the
    solve (`lower_bound_at`)."""
    problem, params = _problem_at(image, exclude, geometry, light0, init_colours,
                                  colours, log_alpha, fitted_light, model, free)
    return lower_bound_at(problem, params, alpha_stderr.astype(params.dtype))


def _check_at(image, exclude, geometry, light0, init_colours, init_alpha, sampling,
              colours, log_alpha, fitted_light, alpha_stderr, model, free):
    """`assess`'s geometry check at a separable fit's solution, without the solve
    (`misfit_is_the_lobes_at`)."""
    problem, params = _problem_at(image, exclude, geometry, light0, init_colours,
                                  colours, log_alpha, fitted_light, model, free)
    return misfit_is_the_lobes_at(problem, params, alpha_stderr.astype(params.dtype),
                                  geometry.tiles)


def _problem_at(image, exclude, geometry, light0, init_colours, colours, log_alpha,
                fitted_light, model, free):
    """The problem of a separable `_solve` and the nonlinear parameters of its
    solution `log_alpha` (and the light `fitted_light`, where free)."""
    image, level = _level.in_program(image)
    pixels = _pixels.gather(image, exclude, geometry)
    problem = make_problem(pixels, geometry, light0, init_colours * level, colours,
                           model, free, True)
    params = log_alpha[None].astype(problem.light0.dtype)
    if free.light:
        # The offset along the tangents that gives the fitted light direction.
        light = jnp.asarray(fitted_light, params.dtype)
        offset = problem.tangents @ light / jnp.dot(problem.light0, light)
        params = jnp.concatenate([params, offset])
    return problem, params


def _solve_program(arrays, model, free, separable, solver, max_steps, robust,
                   checked) -> FitResult:
    """The compiled fit of `arrays` (`_fit`'s), kept on disk where enabled."""
    model = program_model(model)  # traced: Phong and Blinn share the program
    if kept_traces.enabled():
        return kept_traces.solve(_solve, _result_template(), (*arrays, model),
                               (free, separable, solver, max_steps, robust, checked),
                               compiler_options())
    solver_arrays, solver_rest = _split(solver)
    return _compiled(_split_solver(_solve))(
        *arrays, solver_arrays, model,
        _settings(free, separable, solver_rest, max_steps, robust, checked))


def _colour_layout(free: Free, separable: bool, shared: bool):
    """`(colour map, the Free a compiled fit is keyed on)`. A separable fit takes
    its colour map as traced values, so that every `Free` with one `light`
    setting shares a program: per-channel colour systems where no colour is grey
    (the cheaper path) and, with `shared`, the general path for every `Free`, so
    that grey and RGB candidates share one program too. The joint fit has one
    solver parameter per free colour: its `Free` is part of its program."""
    return _colour_layout_of(free.specular, free.diffuse, free.ambient, free.light,
                             separable, shared)


@functools.cache
def _colour_layout_of(specular, diffuse, ambient, light, separable, shared):
    """`_colour_layout`, its map on the device once per layout."""
    free = Free(specular=specular, diffuse=diffuse, ambient=ambient, light=light)
    if not separable:
        return jax.device_put(colour_map_of(free, padded=False)), free
    return (jax.device_put(colour_map_of(free, padded=True, per_channel=not shared)),
            Free(light=light))


def _geometry_checked(scene: Scene) -> bool:
    """Whether a fit that only the robust error keeps from converging may ask if
    its misfit is the geometry's: the check moves an orthographic sphere under a
    directional light."""
    return isinstance(scene.camera, Orthographic) and isinstance(scene.light,
                                                                 Directional)


@_level.checked(batched=True)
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
    uncertainty: Literal["robust", "white"] = "robust",
    supersample: int | Literal["auto"] | None = None,
    response: PixelResponse | Literal["auto"] | None = None,
    pad_to: int | None = None,
) -> FitResult:
    """`fit` for a stack of images of one scene, `(batch, height, width, 3)`.

    One compilation serves the whole stack: it is fitted in groups of up to 128
    images, `vmap` within a group and one group after another, as a vmapped solver
    runs until the group's slowest fit is done. A group is padded (with copies of
    the last image) to one of a few sizes, 8 to 128, so that stacks of any length
    share a few compiled programs; where `fitshade.kept_traces` is enabled (the
    command line) their traces are kept on disk as `fit`'s are. With more than one
    local device each group is split across them (`jax.sharding`), padding it to a
    multiple of the device count; results come back in order. `exclude` is `None`
    or a `(batch, height, width)` mask. `pad_to` pads a shorter stack to that many
    images (their fits are dropped), so that stacks of any length up to it run
    the same compiled program: a program made for more images costs less to run
    than a new one costs to compile. `supersample` and `response` are `fit`'s;
    with `"auto"` the response is read from up to 8 images' outlines. A
    microfacet model whose diffuse term is the rough surface's transmittance
    (`diffuse="rough"`, no `diffuse_roughness`) depends on each image's own
    roughness, which one program cannot hold: the stack's fits start `fit`'s, one
    by one. Every field of the returned `FitResult` has a leading batch axis of
    length `batch`.
    """
    images = _checks.image_array(images, "images")
    scene.check_image(images, batched=True)
    excludes = _check_exclude_stack(exclude, images.shape[:-1])
    response = resolve(supersample, response, images, scene, batched=True)
    sampling = response.as_array()
    max_steps = int(max_steps)
    given = dict(images=images, excludes=excludes, solver=solver, init=init)
    batch = images.shape[0]
    devices = jax.local_devices()
    if pad_to is not None and (isinstance(pad_to, bool) or not isinstance(
            pad_to, int | np.integer) or pad_to < 1):
        raise ValueError(f"pad_to must be a positive whole number, got {pad_to!r}")
    groups, size = _grouping(max(batch, pad_to or 0), len(devices))
    # Padded and grouped where the stack is (NumPy on the host), then moved once.
    grouped = _pixels.on_device(_in_groups(images, groups, size))
    if len(devices) > 1:
        grouped, _ = _shard(grouped, None, devices)
    # Every pixel of the sphere is a row, whatever the light, as for `fit`.
    geometry = _pixels.geometry(scene, model, response, grouped.dtype, True)
    light0, colours, init_alpha, solver = _arguments(scene, init, solver, free)
    robust = _robust(uncertainty)
    colour_map, static_free = _colour_layout(free, separable, True)

    def run(masks, starts) -> FitResult:
        """The stack's fits with the pixels of `masks` left out (None: none),
        each started at `starts` (per image; None: `init`'s start)."""
        if masks is not None and masks.dtype != np.uint8:
            masks = _excluded(np.asarray(masks, bool))
        masks = None if masks is None else _pixels.on_device(
            _in_groups(masks, groups, size))
        # One start per image, `init`'s where none is given: the censored refit,
        # started from each image's last fit, then runs in the same program.
        if starts is None:
            starts = np.full(batch, init_alpha, np.float32)
        alphas = _pixels.on_device(_in_groups(np.asarray(starts, np.float32),
                                              groups, size))
        if len(devices) > 1:
            if masks is not None:
                _, masks = _shard(grouped, masks, devices)
            alphas, _ = _shard(alphas, None, devices)
        arrays = (grouped, masks, geometry, light0, colours, alphas, sampling,
                  colour_map)
        # The geometry check stays out of the vmapped program (both branches of
        # its `cond` would run for every image); the images that may ask it are
        # fitted one by one below.
        program = program_model(model)
        if kept_traces.enabled() and len(devices) == 1:
            result = kept_traces.solve(_solve_stack, _result_template(),
                                       (*arrays, program),
                                       (static_free, separable, solver, max_steps,
                                        robust, False),
                                       compiler_options())
        else:
            solver_arrays, solver_rest = _split(solver)
            result = _compiled(_split_solver(_solve_stack))(
                *arrays, solver_arrays, program,
                _settings(static_free, separable, solver_rest, max_steps, robust,
                          False))
        return result if groups * size == batch else _first(result, batch)

    result = _censored_stack(run, images, excludes, scene, model, geometry,
                             response, free)
    options = dict(free=free, separable=separable, max_steps=max_steps,
                   response=response, robust=robust)
    if transmittance.needs_consistency(model):
        return _consistent_one_by_one(result, scene, model, given, options)
    single = (light0, colours, init_alpha, sampling, colour_map)
    return _checked_one_by_one(result, scene, model, given,
                               robust and _geometry_checked(scene), single,
                               static_free, geometry, **options)


def _consistent_one_by_one(result: FitResult, scene, model, given,
                           options) -> FitResult:
    """`result` with every image fitted again by `fit`'s own program, its rough
    diffuse term held at its own roughness (`transmittance.consistent_fit`), the
    stack's fit standing for the first fit, which holds the smooth surface's for
    every image: each image's roughness moves its diffuse term by its own amount,
    which one program for the stack cannot hold."""
    def refit(i, image, exclude, smooth):
        def run(model, init):
            return _censored(image, scene, model, solver=given["solver"], init=init,
                             exclude=exclude, **options)

        single, _ = transmittance.consistent_fit(
            run, model, given["init"], smooth_roughness=float(smooth.roughness))
        return single

    return _refitted(result, np.arange(given["images"].shape[0]), given, refit)


def _refitted(result: FitResult, indices, given, refit) -> FitResult:
    """`result` with the images at `indices` replaced by `refit(i, image, exclude,
    material)` (a single fit's `FitResult`; `material` is the stack's for it)."""
    images, excludes = given["images"], given["excludes"]
    host = jax.tree_util.tree_map(np.array, result)
    for i in indices:
        material = jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], host.material)
        single = refit(i, images[i], None if excludes is None else excludes[i],
                       material)
        host = jax.tree_util.tree_map(
            lambda whole, one, i=i: _set(whole, i, np.asarray(one)), host, single)
    return jax.device_put(host)


def _censored_stack(run, images, excludes, scene, model, geometry, response,
                    free) -> FitResult:
    """`run(masks, starts)` (the stack's fits) with each image's clipped pixels
    censored, as `_censored` does for one; one `run` where none is clipped."""
    top = censoring.top_code(images)
    if top is None:
        return run(excludes, None)
    interior = np.asarray(geometry.take)[np.asarray(geometry.valid)]
    host_excludes = None if excludes is None else np.asarray(excludes, bool)
    clipped = [censoring.clipped_pixels(
        images[i], top[i], None if host_excludes is None else host_excludes[i],
        interior) for i in range(len(top))]
    counts = np.array([c.index.size for c in clipped], np.int32)
    if not counts.any():
        return run(excludes, None)

    indices = [None if c is None else c.index for c in clipped]

    def fit_with(masks, previous):
        starts = None if previous is None else np.asarray(previous.material.alpha)
        return jax.tree_util.tree_map(np.asarray, run(_codes(masks, indices), starts))

    def predict(result, i, index):
        material = jax.tree_util.tree_map(lambda leaf: leaf[i], result.material)
        light = np.asarray(result.light[i]) if free.light else None
        return censoring.predicted(scene, model, response, material,
                                   light, index)

    result = censoring.censored_stack(fit_with, predict, clipped, host_excludes,
                                      images.shape[1:-1])
    result = eqx.tree_at(lambda r: r.clipped, result, counts)
    return jax.device_put(result)


def _checked_one_by_one(result: FitResult, scene, model, given, geometry_checked,
                        single, static_free, geometry, **options) -> FitResult:
    """`result` with what the stack's program leaves out, image by image, as `fit`
    does it: the geometry check of a fit that only its precision keeps from
    converging (where `geometry_checked`), and the bound on alpha of a highlight
    the image does not resolve (left `inf`). A separable fit asks them at its
    solution, in the small programs `fit` uses (`_geometry_explains`,
    `_with_lower_bound`); a joint fit (whose solution holds its colours) and an
    image with clipped pixels (whose censored set the stack's fits kept) are
    fitted again by `fit`'s own program. `single` holds a single fit's arguments
    past its image and mask."""
    bound = np.isinf(np.asarray(result.alpha_lower_bound))
    imprecise = reason_code(result.reason) == _IMPRECISE
    if not options["separable"]:
        imprecise = np.asarray(result.identifiable) & ~np.asarray(result.converged)
    check = imprecise & geometry_checked
    refit = (bound | check) & ((np.asarray(result.clipped) > 0)
                               | (not options["separable"]))
    host = None
    excludes = given["excludes"]
    for i in np.flatnonzero((bound | check) & ~refit):
        if host is None:
            host = jax.tree_util.tree_map(np.array, result)
        arrays = (_pixels.on_device(given["images"][i]),
                  _check_exclude(None if excludes is None else excludes[i],
                                 given["images"].shape[1:-1]),
                  geometry, *single)
        one = jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], host)
        if check[i] and _geometry_explains(arrays, model, static_free, one):
            one = eqx.tree_at(lambda r: (r.reason, r.converged), one,
                              (Reason.converged, np.ones((), bool)))
        one = _with_lower_bound(arrays, model, static_free, one)
        host = jax.tree_util.tree_map(
            lambda whole, x, i=i: _set(whole, i, np.asarray(x)), host, one)
    if host is not None:
        result = jax.device_put(host)
    if not refit.any():
        return result

    def fit_again(i, image, exclude, material):
        return _censored(image, scene, model, solver=given["solver"],
                         init=given["init"], exclude=exclude, **options)

    return _refitted(result, np.flatnonzero(refit), given, fit_again)


def _set(whole: np.ndarray, index: int, value: np.ndarray) -> np.ndarray:
    whole[index] = value
    return whole


# Images per vmapped solve in `fit_batch`: a vmapped solver loop runs to its group's
# slowest fit, so smaller groups waste fewer steps, larger ones fewer dispatches
# (the README's bench section measures the choice).
GROUP_SIZE = 128
# Group sizes a stack is padded to: a few shapes serve every stack of one image
# size (each compiled and traced once), and padding adds at most half.
_GROUP_SIZES = (8, 12, 16, 24, 32, 48, 64, 96, GROUP_SIZE)


def _grouping(batch: int, devices: int) -> tuple[int, int]:
    """`(groups, size)`: at most `GROUP_SIZE` images per group, the size one of
    `_GROUP_SIZES` and a multiple of the device count."""
    groups = -(-batch // GROUP_SIZE)
    least = -(-batch // groups)
    size = next(s for s in _GROUP_SIZES if s >= least)
    return groups, -(-size // devices) * devices


def _in_groups(x, groups: int, size: int):
    """A stack as `(groups, size, ...)`, padded by repeating its last entry (so the
    extra fits are well posed); NumPy for a host stack, JAX for a device one."""
    xp = jnp if isinstance(x, jax.Array) else np
    extra = groups * size - x.shape[0]
    if extra:
        x = xp.concatenate([x, xp.repeat(x[-1:], extra, axis=0)])
    return x.reshape(groups, size, *x.shape[1:])


@functools.partial(jax.jit, static_argnums=1)
def _first(tree, count: int):
    """The first `count` entries of every leaf, in one dispatch."""
    return jax.tree_util.tree_map(lambda leaf: leaf[:count], tree)


def _check_exclude_stack(exclude, shape):
    """`exclude` as a boolean stack of `shape` where it is (host or device), or
    None."""
    if exclude is None:
        return None
    mask = exclude if isinstance(exclude, jax.Array) else np.asarray(exclude)
    if tuple(mask.shape) != tuple(shape):
        raise ValueError(f"exclude has shape {tuple(mask.shape)}, expected "
                         f"{tuple(shape)} (one flag per pixel)")
    return mask if mask.dtype == bool else mask.astype(bool)


def _shard(images, excludes, devices):
    """Split each group `(groups, size, ...)` across the devices along `size`."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)),
                             PartitionSpec(None, "batch"))
    images = jax.device_put(images, sharding)
    if excludes is not None:
        excludes = jax.device_put(excludes, sharding)
    return images, excludes
