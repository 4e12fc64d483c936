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
from ._pixels import _NO_LOBE, Geometry, Lobe, Pixels, lobe_for
from ._small_linalg import cholesky, lower_solve, spd_solve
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
    lit: "LitRows | None"  # the lit rows as every evaluation uses them; fixed light
    light0: Vector  # the light direction (the start, when it is free)
    tangents: Array  # (2, 3) directions in which a free light may move
    init_colours: Array  # (9,) colours held fixed come from here
    cluster: Array  # (P,) each row's image tile (see `Geometry`)
    triples: Array  # (3, T) rows of horizontal neighbours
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
    const, dark, lit_rows = None, None, None
    if not free.light:
        reference = reference_colours(pixels, g)
        lit = g.lit
        w, y, d = pixels.weight[:lit], pixels.target[:, :lit], g.lobe.cos_light[:lit]
        lit_rows = LitRows.make(w, y, d, reference, g.lobe.log_cosine)
        # Summed apart, lit and dark rows: on the CPU two passes over half the rows
        # are faster than one over them all (XLA splits the larger one across
        # threads, which costs more than it saves at this size).
        sums = _centred_sums(lit_rows.rows, d)
        if lit < pixels.weight.size:
            dark = dark_part(pixels, g, reference)
            sums = sums + dark.sums
        const = _absolute_sums(sums, reference)
    return Problem(pixels, g.lobe, g.other_lobe, g.normal, g.other_normal, const,
                   dark, lit_rows, light0, tangents, colours, g.cluster, g.triples,
                   model, free, separable)


def reference_colours(pixels: Pixels, geometry: Geometry) -> Array:
    """`(a0, kd0)` per channel `(2, 3)`: the best colours without spec on a sample of
    rows (`Geometry.reference`). The residuals against them, `q`, are small, so the
    sums of `q` that stand for the target stay accurate where those of the target
    itself would cancel."""
    rows = geometry.reference
    w, y = pixels.weight[rows], pixels.target[:, rows]
    d = geometry.lobe.cos_light[rows]
    basis = jnp.stack([w, w * d])
    hessian = basis @ jnp.stack([jnp.ones_like(d), d]).T  # Σw·[1, d]ᵀ[1, d]
    right = basis @ y.T  # (2, 3): Σw·[1, d]·y_c
    dtype = y.dtype
    return jnp.linalg.solve(hessian + tiny(dtype) * jnp.eye(2, dtype=dtype), right)


def _centred_rows(w, y, d, reference) -> tuple[Array, ...]:
    """`w`, `w·d` and `q_c = (a0_c + kd0_c·d − y_c)·w` for the three channels."""
    q = [(reference[0, c] + reference[1, c] * d - y[c]) * w for c in range(3)]
    return (w, w * d, *q)


def _centred_sums(rows: tuple[Array, ...], d: Array) -> Array:
    """`Σw`, `Σwd`, `Σwd²`, `Σq_c` (3) and `Σd·q_c` (3) of `rows` `w, w·d, q_r, q_g,
    q_b` (`w` 0 or 1). One reduction each: a matrix-vector product is faster but
    rounds more coarsely along the rows, and these sums set the colours, whose error
    the normal equations amplify when the lobe is broad (the spec basis then nearly
    a mix of the others): on the noiseless 16-bit Blinn α = 3 image of
    `tests/test_fit.py` the colours come out within 4e-6 of a float64 projection
    this way and 2.5e-5 with matrix-vector products, and α then 1.5e-5 off."""
    w, wd, *q = rows
    return pixel_sums([w, wd, wd * d, *q, *(d * x for x in q)])


def _absolute_sums(sums: Array, reference: Array) -> Array:
    """`constant_sums` (with `Σw·y_c` and `Σw·d·y_c`) from `_centred_sums`."""
    w, wd, wdd, q, dq = sums[0], sums[1], sums[2], sums[3:6], sums[6:9]
    a0, kd0 = reference
    return jnp.concatenate([sums[:3], a0 * w + kd0 * wd - q, a0 * wd + kd0 * wdd - dq])


class LitRows(eqx.Module):
    """The lit rows of a fit with a fixed light, in the form each evaluation uses.

    Every sum an evaluation needs is of `spec` or `∂spec` against a fixed row, or
    of `spec` against itself: the fixed rows are stacked into `basis`, and one
    matrix-vector product gives all their sums (on the CPU ~5x faster than a
    reduction per row; its coarser rounding is harmless here, unlike in
    `_centred_sums`). The target enters as `q_c = (a0_c + kd0_c·d − y_c)·w`, its
    residual against `reference_colours`, so that sums against it stay small near a
    solution instead of cancelling.
    """

    rows: tuple[Array, ...]  # (L,) each: w, w·d, q_r, q_g, q_b
    basis: Array  # (5, L): the same rows stacked (a slice of it would be a copy)
    reference: Array  # (2, 3): ambient and diffuse colours (a0, kd0)
    log_cosine: Array  # (S, L), unused rows masked (spec is 0 there)

    @staticmethod
    def make(w, y, d, reference, log_cosine) -> "LitRows":
        rows = _centred_rows(w, y, d, reference)
        return LitRows(rows, jnp.stack(rows), reference,
                       jnp.where(w > 0, log_cosine, _NO_LOBE))


class Dark(eqx.Module):
    """The rows without a lobe, where the model is `a + kd·d` whatever `alpha` is.

    Their squared residual is a quadratic in `(a, kd)` per channel, kept exactly as
    its value, gradient and Hessian at `reference_colours` (which lie near its
    minimum), each summed from the residuals `q` there (expanding `Σ(a + kd·d − y)²`
    about zero would cancel).
    """

    sums: Array  # their `_centred_sums`
    hessian: Array  # (2, 2): Σw·[1, d]ᵀ[1, d]
    at: Array  # (2, 3): the (a, kd) per channel the quadratic is kept at
    least: Array  # the squared residual at `at`
    gradient: Array  # (2, 3): Σw·[1, d]·q_c at `at`
    shift: Array  # (2,): Σw·[1, d]·(d' − d), d' from the other pixel sampling

    def squares(self, ambient: Array, diffuse: Array) -> Array:
        delta = jnp.stack([ambient, diffuse]) - self.at  # (2, 3)
        quadratic = jnp.sum(delta * (self.hessian @ delta))
        return self.least + 2 * jnp.sum(delta * self.gradient) + quadratic


def dark_part(pixels: Pixels, geometry: Geometry, reference: Array) -> Dark:
    """The dark rows' quadratic, from one pass over them."""
    lit = geometry.lit
    w, y = pixels.weight[lit:], pixels.target[:, lit:]
    d = geometry.lobe.cos_light[lit:]
    rows = _centred_rows(w, y, d, reference)
    sums = _centred_sums(rows, d)
    q = rows[2:]
    least = jnp.sum(q[0] ** 2 + q[1] ** 2 + q[2] ** 2)
    change = geometry.other_lobe.cos_light[lit:] - d
    shift = pixel_sums([rows[0] * change, rows[1] * change])
    hessian = jnp.array([[sums[0], sums[1]], [sums[1], sums[2]]])
    gradient = jnp.stack([sums[3:6], sums[6:9]])
    return Dark(sums, hessian, reference, least, gradient, shift)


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
    blocks = _channel_blocks(problem.free)
    if blocks is not None:
        return _project_per_channel(problem, gram, cross, *blocks, nonnegative)
    return _project_tied(problem, gram, cross, nonnegative)


def _project_tied(problem: Problem, gram: Array, cross: Array, nonnegative: bool
                  ) -> Array:
    """`project` for any colour map, grey colours included: one 9×9 solve."""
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


def _channel_blocks(free):
    """`(free, fixed)` flags of the bases (ambient, diffuse, specular), when the
    colour systems fall apart into one `≤ 3×3` system per channel with the bases'
    Gram matrix; None when a grey colour ties the channels together."""
    kinds = [free.ambient, free.diffuse, free.specular]
    if "grey" in kinds:
        return None
    return (np.array([k == "rgb" for k in kinds]),
            np.array([k == "fixed" for k in kinds]))


def _project_per_channel(problem, gram, cross, free_bases, fixed_bases, nonnegative):
    """`project` with no grey colour: one system per channel, unrolled (cheaper than
    a LAPACK call on the 9×9 one, most of all inside the solver's loop)."""
    dtype = gram.dtype
    held = jnp.asarray(fixed_bases[:, None], dtype)
    fixed = held * problem.init_colours.reshape(3, 3)  # (basis, channel)
    if not free_bases.any():
        return fixed.reshape(9)
    eye = jnp.eye(3, dtype=dtype)
    free = free_bases[:, None]
    a = jnp.where(free & free.T, gram, eye)
    b = jnp.where(free, cross - gram @ fixed, 0)  # (basis, channel)
    # Unit diagonal, so that a dark basis does not upset the solve.
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diag(a), tiny(dtype)))
    a = a * scale[:, None] * scale[None, :]
    b = b * scale[:, None]
    z = spd_solve(a + 1e-6 * eye, b)
    if nonnegative:
        # One active-set round, as in `project`; now a system per channel.
        keep = (z > 0) & free  # (basis, channel)
        a_active = jnp.where(keep[:, None] & keep[None, :], a[:, :, None],
                             eye[:, :, None])
        z = spd_solve(a_active + 1e-6 * eye[:, :, None], jnp.where(keep, b, 0))
    z = jnp.where(free, jnp.maximum(z, 0) * scale[:, None], 0)
    return (z + fixed).reshape(9)


def _blocked_sums(rows: list[Array], blocks: int = 128) -> Array:
    """The sums of rows of the same length (a multiple of `blocks`) in one pass,
    each summed in `blocks` pieces and the pieces then added: a single variadic
    reduction adds along the whole row one term after another, and its rounding
    grows with the row (the loss jittered by 1e-6 of itself, against 2e-8 so, as
    with one reduction per row)."""
    zero = jnp.zeros((), rows[0].dtype)
    pieces = jax.lax.reduce(
        tuple(row.reshape(blocks, -1) for row in rows), (zero,) * len(rows),
        lambda x, y: tuple(a + b for a, b in zip(x, y)), (1,))
    return jnp.stack([jnp.sum(piece) for piece in pieces])


def pixel_sums(rows: list[Array]) -> Array:
    """Sums over the pixels of each row, one reduction per row: XLA fuses each row's
    products into its reduction. (Stacking the rows first costs a copy of them all.
    A matrix-vector product against rows that stay fixed is ~5x faster, but it
    accumulates its rounding along the row: see `_centred_sums`.)"""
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
        # The fit's own sampling has unused rows masked: spec is 0 there.
        log_cosine = lobe.log_cosine if other else problem.lit.log_cosine
        alpha = jnp.exp(theta[0])
        lobes = jnp.exp(alpha * log_cosine)
        spec = mean_samples(lobes)
        d_spec = alpha * mean_samples(log_cosine * lobes)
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
    features: Features | None  # None in the solver's `aux`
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
    if problem.lit is not None:
        return _evaluate_fixed_light(problem, theta, colours)
    data = problem.pixels
    n = theta.size
    f = features(problem, theta)
    s, d = f.spec, f.diffuse
    w, y = data.weight, data.target  # a free light lights every row
    const = constant_sums(w, y, d)
    ws = w * s
    sums = pixel_sums([ws, ws * d, ws * s, *(s * y[c] for c in range(3))])
    gram, cross = _normal_equations(const, sums[:3], sums[3:6])
    if colours is None:
        colours = project(problem, gram, cross)
    residual = jnp.stack(channel_residuals(colours, d, s, y, w))
    squares = jnp.sum(residual**2)
    big_d = derivative(f, colours) * w  # (n, 3, L)
    flat = big_d.reshape(n, -1)
    d_r = jnp.sum(flat * residual.reshape(1, -1), -1)
    d_d = jnp.sum(flat[:, None] * flat[None], -1)
    b = jnp.stack([jnp.ones_like(s), d, s])
    x_d = jnp.sum(b[None, :, None] * big_d[:, None], -1).reshape(n, 9)
    x_r = (gram @ colours.reshape(3, 3) - cross).reshape(9)
    return Evaluation(colours, f, squares, gram, d_r, d_d, x_d, x_r)


def _normal_equations(const: Array, spec_sums: Array, spec_target: Array):
    """The bases' Gram matrix `(3, 3)` and their products with the target
    `(basis, channel)`, from the constant sums and `Σw·s`, `Σw·d·s`, `Σw·s²` and
    `Σw·s·y_c`."""
    gram = jnp.array([
        [const[0], const[1], spec_sums[0]],
        [const[1], const[2], spec_sums[1]],
        [spec_sums[0], spec_sums[1], spec_sums[2]],
    ])
    cross = jnp.stack([const[3:6], const[6:9], spec_target])
    return gram, cross


def _evaluate_fixed_light(problem: Problem, theta: Array, colours: Array | None
                          ) -> Evaluation:
    """`evaluate` for a fixed light: only spec moves, so `D = ks ⊗ ∂spec`, and the
    sums are of `spec` or `∂spec` against the rows of `LitRows.basis` or against
    each other, except `‖r‖²` and `Dᵀr`, summed from the residual itself in one
    pass: expanded, the terms of `‖r‖²` would cancel to float32's rounding (the
    solver compares it step to step), and those of `Dᵀr` where the lobe is broad.
    """
    rows = problem.lit
    const = problem.constant_sums
    f = features(problem, theta)
    s, ds = f.spec, f.d_spec[0]
    on_s, on_ds = rows.basis @ s, rows.basis @ ds  # against w, w·d, q_r, q_g, q_b
    s_s, s_ds, ds_ds = jnp.sum(s * s), jnp.sum(s * ds), jnp.sum(ds * ds)
    a0, kd0 = rows.reference
    # Σ s·y_c from Σ s·q_c: q_c = (a0_c + kd0_c·d − y_c)·w, and s is 0 where w is.
    s_y = a0 * on_s[0] + kd0 * on_s[1] - on_s[2:]
    gram, cross = _normal_equations(const, jnp.stack([on_s[0], on_s[1], s_s]), s_y)
    if colours is None:
        colours = project(problem, gram, cross)
    a, kd, ks = colours[0:3], colours[3:6], colours[6:9]
    da, dkd = a - a0, kd - kd0
    # The residual of channel c is q_c + Δa_c·w + Δkd_c·w·d + ks_c·s.
    w, wd, *q = rows.rows
    r = [q[c] + da[c] * w + dkd[c] * wd + ks[c] * s for c in range(3)]
    # ‖r‖² and Dᵀr = Σ ∂spec·Σ_c ks_c·r_c, in one pass (the lit rows are padded to
    # a multiple of 256).
    squares, d_r = _blocked_sums([r[0] ** 2 + r[1] ** 2 + r[2] ** 2,
                                  ds * (ks[0] * r[0] + ks[1] * r[1] + ks[2] * r[2])])
    if problem.dark is not None:
        squares = squares + problem.dark.squares(a, kd)
    d_r = d_r[None]
    d_x = jnp.stack([on_ds[0], on_ds[1], s_ds])  # ∂spec against the bases 1, d, spec
    d_d = (ks @ ks * ds_ds).reshape(1, 1)
    x_d = (d_x[:, None] * ks[None]).reshape(1, 9)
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
    blocks = _channel_blocks(problem.free)
    if blocks is not None:
        return _reduced_per_channel(e, blocks[0])
    return _reduced_tied(problem, e)


def _reduced_tied(problem: Problem, e: Evaluation):
    """`reduced` for any colour map, grey colours included: one 9×9 solve."""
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


def _reduced_per_channel(e: Evaluation, free_bases: np.ndarray):
    """`reduced` with no grey colour: one unrolled system per channel."""
    n = e.d_r.size
    dtype = e.colours.dtype
    active = (e.colours.reshape(3, 3) > 0) & free_bases[:, None]  # (basis, channel)
    x_d = e.x_d.reshape(n, 3, 3).transpose(1, 0, 2)  # (basis, n, channel)
    right = jnp.concatenate([x_d, e.x_r.reshape(3, 1, 3)], axis=1)
    right = jnp.where(active[:, None], right, 0)
    eye = jnp.eye(3, dtype=dtype)[:, :, None]
    x_x = jnp.where(active[:, None] & active[None, :], e.gram[:, :, None], eye)
    scale = 1 / jnp.sqrt(jnp.maximum(jnp.diagonal(x_x).T, tiny(dtype)))  # (basis, ch)
    scaled = x_x * scale[:, None] * scale[None, :] + 1e-7 * eye
    solved = scale[:, None] * spd_solve(scaled, right * scale[:, None])
    x_d = right[:, :n]
    gradient = e.d_r - jnp.einsum("bnc,bc->n", x_d, solved[:, n])
    matrix = e.d_d - jnp.einsum("bnc,bmc->nm", x_d, solved[:, :n])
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
    """The solver's starting vector; unless given, `alpha` from a grid of exponents
    (the vertex of the parabola through its best point and their neighbours)."""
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
