"""One evaluation of the fit at the nonlinear parameters: the bases that depend
on them, the colours by projection, and the sums of the residual and its
derivatives."""


import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Float

from .._custom_types import Array
from .._vectors import mean_samples
from .pixels import lobe_of, lobe_samples
from .problem import Problem, lobe_at
from .projection import project
from .sums import blocked_sums, constant_sums, pixel_sums


class Features(eqx.Module):
    """The per-pixel bases that depend on the nonlinear parameters `θ` (`n` of them)
    and their derivatives."""

    spec: Float[Array, " L"]  # the specular basis on the lit rows
    d_spec: Float[Array, "n L"]  # ∂spec/∂θ
    diffuse: Float[Array, " L"]  # max(N·L, 0)
    d_diffuse: Float[Array, "n L"] | None  # ∂diffuse/∂θ; None for a fixed light


def features(problem: Problem, theta: Array, other: bool = False) -> Features:
    if not problem.free.light:
        lobe = problem.other_lobe if other else problem.lobe
        # The fit's own sampling has unused rows masked: spec is 0 there.
        log_cosine = lobe.log_cosine if other else problem.lit.log_cosine
        alpha = jnp.exp(theta[0])
        if lobe.kind != "power":
            # A microfacet lobe: its derivative in log alpha by forward mode.
            spec, d_spec = jax.jvp(lambda t: mean_samples(lobe_samples(
                jnp.exp(t), log_cosine, lobe.log_falloff, lobe.shape, lobe.kind,
                lobe.beckmann)),
                (theta[0],), (jnp.ones_like(theta[0]),))
            return Features(spec, d_spec[None], lobe.cos_light[: spec.size], None)
        lobes = lobe_samples(alpha, log_cosine, lobe.log_falloff)
        spec = mean_samples(lobes)
        d_spec = alpha * mean_samples(log_cosine * lobes)
        return Features(spec, d_spec[None], lobe.cos_light[: spec.size], None)

    def at(t):
        lobe = lobe_at(problem, t[1:3], other)
        spec = mean_samples(lobe_of(jnp.exp(t[0]), lobe))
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

    colours: Float[Array, "9"]
    features: Features | None  # None in the solver's `aux`
    squares: Array  # ‖r‖², r = prediction − target over the pixels used
    gram: Float[Array, "3 3"]  # the bases' Gram matrix
    d_r: Float[Array, " n"]  # Dᵀr
    d_d: Float[Array, "n n"]  # DᵀD
    x_d: Float[Array, "n 9"]  # XᵀD
    x_r: Float[Array, "9"]  # Xᵀr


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
    squares, d_r = blocked_sums([r[0] ** 2 + r[1] ** 2 + r[2] ** 2,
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
