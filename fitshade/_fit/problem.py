"""A fit's problem: the pixels, the fixed sums and the parameters' layout.

Everything an evaluation needs besides the nonlinear parameters is set up once per
image: with a fixed light the rows without a lobe are reduced to a quadratic, and
the target enters centred on reference colours so that sums against it stay small.
"""

from typing import Any

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Float, Int

from .._custom_types import Array, Vector
from .._vectors import normalise, tiny
from ..models import AbstractSpecular
from .colour_map import ColourMap
from .pixels import NO_LOBE, Geometry, Lobe, Pixels, lobe_for
from .sums import pixel_sums


class Problem(eqx.Module):
    """Everything an evaluation needs besides the nonlinear parameters."""

    pixels: Pixels
    lobe: Lobe  # at the starting light
    other_lobe: Lobe  # the same for another pixel sampling (see `Geometry`)
    normal: Float[Array, "S P 3"]  # for a free light
    other_normal: Float[Array, "S2 P 3"]
    view: Float[Array, "S P 3"] | None  # for a free light: per sample (pinhole)
    other_view: Float[Array, "S2 P 3"] | None  # None: the orthographic (0, 0, 1)
    constant_sums: Array | None  # see `constant_sums`; None for a free light
    dark: "Dark | None"  # the rows without a lobe, summed once
    lit: "LitRows | None"  # the lit rows as every evaluation uses them; fixed light
    light0: Vector  # the light direction (the start, when it is free)
    tangents: Float[Array, "2 3"]  # directions in which a free light may move
    init_colours: Float[Array, "9"]  # colours held fixed come from here
    colours: ColourMap  # how the nine colours follow from the free ones
    triples: Int[Array, "3 T"]  # rows of horizontal neighbours
    model: AbstractSpecular
    transmittance: Array | None  # `Geometry.transmittance`, for a free light
    free: Any = eqx.field(static=True)  # a `fitshade.Free`: its `light` counts
    separable: bool = eqx.field(static=True)


def make_problem(pixels: Pixels, geometry: Geometry, light0, init_colours,
                 colours: ColourMap, model, free, separable) -> Problem:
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
    init = jnp.asarray(init_colours, dtype)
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
    return Problem(pixels, g.lobe, g.other_lobe, g.normal, g.other_normal, g.view,
                   g.other_view, const, dark, lit_rows, light0, tangents, init,
                   colours, g.triples, model, g.transmittance, free, separable)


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
    a mix of the others): with matrix-vector products the colours of a noiseless
    broad-lobe image, and α with them, come out several times further from a
    float64 projection (the noiseless cases of `tests/test_fit.py` bound it)."""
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
    matrix-vector product gives all their sums (on the CPU much faster than a
    reduction per row; its coarser rounding is harmless here, unlike in
    `_centred_sums`). The target enters as `q_c = (a0_c + kd0_c·d − y_c)·w`, its
    residual against `reference_colours`, so that sums against it stay small near a
    solution instead of cancelling.
    """

    rows: tuple[Float[Array, " L"], ...]  # w, w·d, q_r, q_g, q_b
    basis: Float[Array, "5 L"]  # the same rows stacked (a slice would be a copy)
    reference: Float[Array, "2 3"]  # ambient and diffuse colours (a0, kd0)
    log_cosine: Float[Array, "S L"]  # unused rows masked (spec is 0 there)

    @staticmethod
    def make(w, y, d, reference, log_cosine) -> "LitRows":
        rows = _centred_rows(w, y, d, reference)
        return LitRows(rows, jnp.stack(rows), reference,
                       jnp.where(w > 0, log_cosine, NO_LOBE))


class Dark(eqx.Module):
    """The rows without a lobe, where the model is `a + kd·d` whatever `alpha` is.

    Their squared residual is a quadratic in `(a, kd)` per channel, kept exactly as
    its value, gradient and Hessian at `reference_colours` (which lie near its
    minimum), each summed from the residuals `q` there (expanding `Σ(a + kd·d − y)²`
    about zero would cancel).
    """

    sums: Array  # their `_centred_sums`
    hessian: Float[Array, "2 2"]  # Σw·[1, d]ᵀ[1, d]
    at: Float[Array, "2 3"]  # the (a, kd) per channel the quadratic is kept at
    least: Array  # the squared residual at `at`
    gradient: Float[Array, "2 3"]  # Σw·[1, d]·q_c at `at`
    shift: Float[Array, "2"]  # Σw·[1, d]·(d' − d), d' the other sampling's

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
    for a fixed light, the precomputed one. A free light is directional, so it has
    no falloff."""
    if not problem.free.light:
        return problem.other_lobe if other else problem.lobe
    normal = problem.other_normal if other else problem.normal
    view = problem.other_view if other else problem.view
    return lobe_for(normal, light(problem, offset), problem.model, view,
                    table=problem.transmittance)


def colour_map(problem: Problem, dtype):
    """`(tie, fixed)` of the problem's colour map, in `dtype`."""
    m = problem.colours
    return jnp.asarray(m.tie, dtype), jnp.asarray(m.fixed, dtype)
