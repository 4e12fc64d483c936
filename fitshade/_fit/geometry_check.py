"""Which part of a fit's residual the geometry it was given would explain.

A fit holds the sphere (centre and radius) and, unless it is free, the light fixed.
If either is wrong, the residual is shaped by the wrong geometry, and `alpha`
hangs on it. The check frees the geometry at the solution: one Gauss-Newton step
in the fit's parameters (`log alpha`, the free light offsets, the free colours)
together with the sphere's centre (two offsets, in radii), its log radius and,
for a fixed light, the light's two tangent offsets. The step is driven by the
geometry's share of the gradient alone (the fit's own share is zero at a
stationary point, which the assessment checks apart), so `J·step` is the
projection of the residual on the geometry's directions, with the fit's own
directions projected out: the part of the misfit a change of geometry explains.

Two things come of it (`assessment` judges them): the step's change of `log
alpha`, how far `alpha` would move if the geometry were fitted too, and the
explained residual. The change alone misses a sphere moved sideways: that shifts
the highlight, which to first order leaves `alpha` where it is (the residual is
odd about the peak, the lobe's derivative in `alpha` even), although the fitted
`alpha` is far off; but the tiles on either side of the peak then support
different exponents, which the explained residual's cluster sandwich sees. With
the right geometry the explained part is small, or lies where the diffuse term
misfits rather than on the highlight.

The normals of a moved sphere follow from the fit's own sub-sample normals: a
sample at `(n_x, n_y)` radii from the centre is at `((n_x − u_x)/ρ, (n_y −
u_y)/ρ)` from a centre moved by `u` radii, with the radius scaled by `ρ`.
"""

import jax
import jax.numpy as jnp

from .._custom_types import Array
from .._vectors import dot, mean_samples, normalise, tiny
from ..models import is_microfacet
from .pixels import lobe_for, lobe_of
from .problem import Problem, colour_map, nonlinear_count
from .projection import active_colours

SPHERE_COUNT = 3  # the centre's two offsets and the log radius
LIGHT_COUNT = 2  # the light's tangent offsets, when the fit holds it fixed


def geometry_count(problem: Problem) -> int:
    """How many geometry parameters the check frees besides the fit's own."""
    return SPHERE_COUNT + (0 if problem.free.light else LIGHT_COUNT)


def geometry_explained(problem: Problem, theta: Array, colours: Array
                       ) -> tuple[Array, list[Array]]:
    """One Gauss-Newton step at the solution with the geometry also free, and the
    part of the residual it explains.

    **Arguments:**

    - `problem`: the fit's problem.
    - `theta`: the nonlinear parameters at the solution (`log alpha`, then the
      light offsets when the light is free).
    - `colours`: the nine colours at the solution.

    **Returns:**

    The step `(n + m + k,)`: the `n` nonlinear parameters (`log alpha` first), the
    `m` geometry parameters (centre offsets and log radius, in radii, then the
    light's tangent offsets when it is fixed) and the `k` free colours (0 for those
    held at their bound); and the explained residual `J·step`, per channel, in the
    layout of the problem's rows (weighted, as the residual is).
    """
    dtype = colours.dtype
    n = nonlinear_count(problem.free)
    q = n + geometry_count(problem)
    jtj, jtr, to_free, keep, features, coefficients = _normal_equations(
        problem, theta, colours)
    # Only the geometry's share of the gradient drives the step.
    size = jtj.shape[0]
    geometry = jnp.zeros(size, bool).at[n:q].set(True)
    gradient = jnp.where(geometry, to_free.T @ jtr, 0)
    eye = jnp.eye(size, dtype=dtype)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(jtj), tiny(dtype)))
    bounded = jnp.where(keep[:, None] & keep[None, :],
                        jtj * scale[:, None] * scale, eye)
    step = -scale * jnp.linalg.solve(bounded + 1e-7 * eye,
                                     jnp.where(keep, gradient * scale, 0))
    nine = to_free @ step
    w = problem.pixels.weight
    explained = [features.T @ (a @ nine) * w for a in coefficients]
    return step, explained


def sphere_sensitivity(problem: Problem, theta: Array, colours: Array) -> Array:
    """How the fit's parameters move with the sphere `(n + k, 3)`: the derivative
    of the solution (`log alpha`, the light offsets when free, the `k` free
    colours; 0 for colours held at their bound) in the sphere's centre offsets
    and log radius (in radii, eye space, y up), by the implicit function theorem
    on the Gauss-Newton normal equations: `−(J_pᵀJ_p)⁻¹ J_pᵀJ_s`. A fixed light
    stays fixed."""
    dtype = colours.dtype
    n = nonlinear_count(problem.free)
    q = n + geometry_count(problem)
    jtj, _, _, keep, _, _ = _normal_equations(problem, theta, colours)
    fit = jnp.concatenate([jnp.arange(n), jnp.arange(q, jtj.shape[0])])
    own = jtj[fit][:, fit]
    cross = jtj[fit][:, n: n + SPHERE_COUNT]
    kept = keep[fit]
    eye = jnp.eye(fit.size, dtype=dtype)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(own), tiny(dtype)))
    bounded = jnp.where(kept[:, None] & kept[None, :], own * scale[:, None] * scale,
                        eye)
    return -scale[:, None] * jnp.linalg.solve(
        bounded + 1e-7 * eye, jnp.where(kept[:, None], cross * scale[:, None], 0))


def _normal_equations(problem: Problem, theta: Array, colours: Array):
    """`(JᵀJ, Jᵀr, to_free, keep, features, coefficients)` at the solution with the
    geometry free: `JᵀJ` in the parameters `(n + m + k)` (the fit's nonlinear
    ones, the geometry's, the free colours), `Jᵀr` in `(n + m + 9)` and the map
    `to_free` from the former to the latter, which parameters are off their
    bound, and per channel the Jacobian as `features.T @ coefficients[c]`."""
    dtype = colours.dtype
    n = nonlinear_count(problem.free)
    m = geometry_count(problem)
    q = n + m
    psi = jnp.concatenate([theta, jnp.zeros(m, dtype)])
    (diffuse, spec), linear = jax.linearize(lambda p: _bases(problem, p), psi)
    d_diffuse, d_spec = jax.vmap(linear)(jnp.eye(q, dtype=dtype))
    data = problem.pixels
    w = data.weight
    features = jnp.concatenate(
        [jnp.stack([jnp.ones_like(diffuse), diffuse, spec]), d_diffuse, d_spec])
    weighted = features * w
    gram = weighted @ features.T  # (R, R), R = 3 + 2q
    residual = jnp.stack([(colours[c] + colours[3 + c] * diffuse
                           + colours[6 + c] * spec - data.target[c]) * w
                          for c in range(3)])
    against = features @ residual.T  # (R, 3)

    # The Jacobian of channel c is features.T @ coefficients[c], in the columns
    # (psi, the nine colours).
    rows = features.shape[0]
    coefficients = []
    for c in range(3):
        coefficient = jnp.zeros((rows, q + 9), dtype)
        j = jnp.arange(q)
        coefficient = coefficient.at[3 + j, j].set(colours[3 + c])
        coefficient = coefficient.at[3 + q + j, j].set(colours[6 + c])
        coefficient = coefficient.at[jnp.arange(3), q + 3 * jnp.arange(3) + c].set(1)
        coefficients.append(coefficient)
    jtj = sum(a.T @ gram @ a for a in coefficients)
    jtr = sum(a.T @ against[:, c] for c, a in enumerate(coefficients))

    tie, active = active_colours(problem, colours)
    tie_nine, _ = colour_map(problem, dtype)
    k = tie_nine.shape[1]
    to_free = jnp.block([[jnp.eye(q, dtype=dtype), jnp.zeros((q, k), dtype)],
                         [jnp.zeros((9, q), dtype), tie_nine]])
    jtj = to_free.T @ jtj @ to_free
    keep = jnp.concatenate([jnp.ones(q, bool), active])
    return jtj, jtr, to_free, keep, features, coefficients


def _bases(problem: Problem, psi: Array) -> tuple[Array, Array]:
    """The diffuse and specular bases of every row `(P,)` at the nonlinear
    parameters and the geometry `psi`, averaged over each pixel's sub-samples."""
    n = nonlinear_count(problem.free)
    log_alpha, sphere = psi[0], psi[n: n + SPHERE_COUNT]
    offset = psi[1:3] if problem.free.light else psi[n + SPHERE_COUNT:]
    to_light = normalise(problem.light0 + offset @ problem.tangents)
    normal = moved_normals(problem.normal, sphere)
    dtype = normal.dtype
    view = jnp.array([0.0, 0.0, 1.0], dtype)
    cos_light = dot(normal, to_light)
    if is_microfacet(problem.model):
        lobe = lobe_of(jnp.exp(log_alpha), lobe_for(normal, to_light, problem.model,
                                                    table=problem.transmittance))
        return mean_samples(jnp.maximum(cos_light, 0)), mean_samples(lobe)
    gap = problem.model.gap(normal, to_light, view)
    positive = (cos_light > 0) & (gap < 1 - tiny(dtype))
    lobe = jnp.where(positive, jnp.exp(
        jnp.exp(log_alpha) * jnp.log1p(-jnp.where(positive, gap, 0))), 0)
    return mean_samples(jnp.maximum(cos_light, 0)), mean_samples(lobe)


def moved_normals(normal: Array, sphere: Array) -> Array:
    """The normals `(S, P, 3)` of the same sample points on a sphere whose centre is
    moved by `sphere[:2]` radii (eye space, y up) and whose radius is scaled by
    `exp(sphere[2])`."""
    shrink = jnp.exp(-sphere[2])
    nx, ny, nz = normal[..., 0], normal[..., 1], normal[..., 2]
    x = (nx - sphere[0]) * shrink
    y = (ny - sphere[1]) * shrink
    # z² = 1 − x² − y², written from the fit's own z so that at no move it is that
    # z to rounding (1 − x² − y² alone loses digits near the outline).
    z = jnp.sqrt(jnp.maximum(nz * nz + nx * nx + ny * ny - x * x - y * y,
                             tiny(normal.dtype)))
    return jnp.stack([x, y, z], axis=-1)
