"""Microfacet lobes: GGX (Trowbridge-Reitz) and Beckmann, as Mitsuba 3 and glTF
define the specular term of a rough surface.

The specular factor of a sample is `π·D(H)·F(L·H)·G(L, V)/(4 N·L N·V) · N·L`
(radiance on the scale where a Lambertian `kd` lit head-on gives `kd`), with
`H = (L + V)/|L + V|`, the normal distribution `D` normalised as Walter et al.
(2007) do (`∫ D(H) N·H dω_H = 1`), Smith's separable masking-shadowing
`G = G1(L)·G1(V)` (GGX's exact `G1`; for Beckmann the rational approximation
Mitsuba uses) and a Fresnel factor.

The roughness `m` (GGX's `α` in Mitsuba and glTF, Beckmann's RMS slope) enters
the engine as the exponent `alpha = 1/m²`: Beckmann's `D` is then
`alpha·exp(alpha·(−tan²θh))/(π cos⁴θh)`, of the form `exp(alpha·log_cosine)` that
Phong and Blinn have, with `log_cosine = −tan²θh`; GGX's is
`alpha/(π cos⁴θh (1 + alpha·tan²θh)²)`. A `Material`'s `alpha` for these models is
that exponent (`Material.from_roughness` and `Material.roughness` convert).
"""

import equinox as eqx
import jax.numpy as jnp

from . import transmittance
from ._custom_types import Array, Directions
from ._lobes import AbstractSpecular, blinn_gap
from ._vectors import dot, normalise, tiny

NO_LOBE = -1e30  # as `fitshade._fit.pixels.NO_LOBE`: exp(alpha * this) is 0
_FRESNELS = ("schlick", "dielectric", "none")
_DIFFUSE = ("rough", "fresnel", "lambert")
_SMALLEST_COSINE = 1e-6  # N·H below this shows no microfacet highlight


def roughness_of(alpha):
    """The roughness `m = 1/√alpha` of the engine's exponent `alpha`."""
    return jnp.asarray(alpha) ** -0.5


def exponent_of(roughness):
    """The engine's exponent `alpha = 1/m²` of the roughness `m`."""
    return jnp.asarray(roughness, dtype=float) ** -2


class AbstractMicrofacet(AbstractSpecular):
    """A microfacet lobe (see the module's docstring).

    **Arguments:**

    - `fresnel`: `"dielectric"` (default: the exact unpolarised reflectance of a
      dielectric of index `n`, what Mitsuba's `roughplastic` uses), `"schlick"`
      (`F0 + (1 − F0)(1 − L·H)⁵`, `F0 = ((n − 1)/(n + 1))²`, glTF's form), or
      `"none"` (`F = 1`: a conductor whose colour, the fitted `ks`, is its `F0`).
      With an orthographic camera and a directional light `L·H` is the same
      everywhere, so the specular Fresnel is a constant that `ks` takes up; only
      the `"fresnel"` diffuse term then depends on it.
    - `ior`: the index of refraction `n > 1` (1.49, Mitsuba's `roughplastic`
      default, polypropylene: `F0 ≈ 0.0387`).
    - `diffuse`: the diffuse term's factor: `"rough"` (default),
      `T_m(N·L) T_m(N·V) N·L`, light that the rough surface lets in and out
      again, `T_m` its transmittance at the roughness `m`
      (`fitshade.transmittance`; Mitsuba's `roughplastic`); `"fresnel"`,
      `(1 − F(N·L))(1 − F(N·V)) N·L`, the smooth surface's (the limit `m → 0`);
      or `"lambert"`,
      `max(N·L, 0)` (also what the others are with `fresnel="none"`). A
      conductor's fitted `kd` is 0 either way.
    - `diffuse_roughness`: the `m` of `"rough"`'s transmittance; None (default)
      for the material's own: a render takes its roughness, and a fit finds the
      roughness at which the fitted one is the same (a few refits, each from the
      last; `FitResult.material.roughness`).
    """

    fresnel: str = eqx.field(static=True, default="dielectric")
    ior: float = eqx.field(static=True, default=1.49)
    diffuse: str = eqx.field(static=True, default="rough")
    diffuse_roughness: float | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.fresnel not in _FRESNELS:
            raise ValueError(f"fresnel must be one of {', '.join(_FRESNELS)}, got "
                             f"{self.fresnel!r}")
        if not (isinstance(self.ior, int | float) and 1 < self.ior < 10):
            raise ValueError(f"ior must be a number from 1 to 10, got {self.ior!r}")
        if self.diffuse not in _DIFFUSE:
            raise ValueError(f"diffuse must be one of {', '.join(_DIFFUSE)}, got "
                             f"{self.diffuse!r}")
        m = self.diffuse_roughness
        if m is not None and not (isinstance(m, int | float) and 0 < m <= 1):
            raise ValueError(f"diffuse_roughness must be a number in (0, 1], got "
                             f"{m!r}")

    def diffuse_factor(self, normal: Directions, light: Directions,
                       view: Directions, table: Array | None = None) -> Array:
        """The diffuse term's factor (without `kd`) for unit vectors: `max(N·L, 0)`,
        times `(1 − F(N·L))(1 − F(N·V))` for `diffuse="fresnel"`, or the rough
        surface's `T_m(N·L) T_m(N·V)` for `"rough"`, from the transmittance
        `table` (`fitshade.transmittance.table`; None: the one at
        `diffuse_roughness`, or where that is None the smooth surface's)."""
        n_l = jnp.maximum(dot(normal, light), 0)
        if self.diffuse == "lambert" or self.fresnel == "none":
            return n_l
        n_v = jnp.maximum(dot(normal, view), 0)
        if self.diffuse == "fresnel":
            return (1 - self.reflectance(n_l)) * (1 - self.reflectance(n_v)) * n_l
        if table is None:
            table = transmittance.host_table(self)
        return (transmittance.transmitted(n_l, table)
                * transmittance.transmitted(n_v, table) * n_l)

    def needs_transmittance(self) -> bool:
        """Whether the diffuse term is the rough surface's transmittance (which
        depends on the roughness)."""
        return self.diffuse == "rough" and self.fresnel != "none"

    def gap(self, normal, light, view):
        """`1 − N·H`, as Blinn's (the half vector is the lobe's axis)."""
        return blinn_gap(normal, light, view)

    def reflectance(self, cosine: Array) -> Array:
        """The Fresnel factor at `cosine = L·H` in [0, 1]."""
        c = jnp.clip(cosine, 0.0, 1.0)
        n = self.ior
        if self.fresnel == "none":
            return jnp.ones_like(c)
        if self.fresnel == "schlick":
            f0 = ((n - 1) / (n + 1)) ** 2
            return f0 + (1 - f0) * (1 - c) ** 5
        g = jnp.sqrt(n * n - 1 + c * c)
        ratio = ((c * (g + c) - 1) / (c * (g - c) + 1)) ** 2
        return 0.5 * ((g - c) / (g + c)) ** 2 * (1 + ratio)

    def features(self, normal: Directions, light: Directions, view: Directions):
        """Per sample, what the lobe needs besides `alpha`: `(log_cosine, log_weight,
        shape)`, `log_cosine = −tan²θh`, `log_weight = log(F(L·H)/(4 N·V))` and
        `shape = (tan²θ_L, tan²θ_V)` stacked on a leading axis; `log_cosine` and
        `log_weight` are `NO_LOBE` where `N·L ≤ 0` or `N·V ≤ 0`."""
        n_l, n_v = dot(normal, light), dot(normal, view)
        gap = self.gap(normal, light, view)
        cos_half = 1 - gap
        seen = (n_l > 0) & (n_v > 0) & (cos_half > _SMALLEST_COSINE)
        safe_gap = jnp.where(seen, gap, 0)
        # tan² = (1 − c²)/c², with 1 − c² = gap (2 − gap) kept exact near the peak.
        tan2 = safe_gap * (2 - safe_gap) / (1 - safe_gap) ** 2
        half = normalise(normalise(light) + normalise(view))
        l_h = dot(half, light)
        weight = self.reflectance(l_h) / (4 * jnp.where(seen, n_v, 1))
        log_weight = jnp.where(seen, jnp.log(jnp.maximum(weight, tiny(weight.dtype))),
                               NO_LOBE)
        shape = jnp.stack([_tan2(n_l), _tan2(n_v)])
        return jnp.where(seen, -tan2, NO_LOBE), log_weight, shape

    def samples(self, alpha: Array, log_cosine: Array, log_weight: Array,
                shape: Array) -> Array:
        """The lobe `π·D·F·G/(4 N·V)` per sample from `features` (and falloff
        added to `log_weight`); 0 where `log_cosine` is `NO_LOBE`. Finite values
        and gradients in `alpha` everywhere."""
        lobe = log_cosine > NO_LOBE / 2
        tan2 = jnp.where(lobe, -log_cosine, 0)
        value = self.distribution(alpha, tan2, log_weight) * (
            self.masking(alpha, shape[0]) * self.masking(alpha, shape[1]))
        return jnp.where(lobe, value, 0)

    def distribution(self, alpha, tan2, log_weight):
        """`π·D(θh)` times `exp(log_weight)`."""
        raise NotImplementedError

    def masking(self, alpha, tan2):
        """Smith's `G1` of a direction at `tan²θ = tan2` from the normal."""
        raise NotImplementedError

    def specular(self, normal, light, view, alpha):
        """The specular factor (without `ks`) of each sample, `alpha = 1/m²`: as
        `Phong.specular`, with the microfacet lobe."""
        light = normalise(jnp.asarray(light))
        view = normalise(jnp.asarray(view))
        log_cosine, log_weight, shape = self.features(normal, light, view)
        return self.samples(jnp.asarray(alpha), log_cosine, log_weight, shape)


class GGX(AbstractMicrofacet):
    """GGX (Trowbridge-Reitz): `D = m²/(π (cos²θh (m² − 1) + 1)²)`, Smith's exact
    `G1 = 2/(1 + √(1 + m² tan²θ))`. See `AbstractMicrofacet`."""

    name = "ggx"

    def distribution(self, alpha, tan2, log_weight):
        # π·D = alpha (1 + t)²/(1 + alpha t)², t = tan²θh: finite as t → ∞.
        ratio = (1 + tan2) / (1 + alpha * tan2)
        return alpha * ratio * ratio * jnp.exp(log_weight)

    def masking(self, alpha, tan2):
        return 2 / (1 + jnp.sqrt(1 + tan2 / alpha))


class Beckmann(AbstractMicrofacet):
    """Beckmann: `D = exp(−tan²θh/m²)/(π m² cos⁴θh)`, Smith's `G1` in the rational
    approximation of Walter et al. (2007) that Mitsuba uses. See
    `AbstractMicrofacet`."""

    name = "beckmann"

    def distribution(self, alpha, tan2, log_weight):
        # π·D = alpha exp(−alpha t) (1 + t)², all in one exponent (t may be huge).
        return jnp.exp(jnp.log(alpha) - alpha * tan2 + 2 * jnp.log1p(tan2)
                       + log_weight)

    def masking(self, alpha, tan2):
        # a = 1/(m tanθ); G1 = 1 from a = 1.6 on (a is capped there: the rational
        # form of a huge a would overflow, and its gradient with it).
        # A tan² near 0 (normal incidence) is G1 = 1, kept out of the division (its
        # derivative would overflow).
        tilted = tan2 > 1e-12
        a = jnp.minimum(jnp.sqrt(alpha / jnp.where(tilted, tan2, 1.0)), 1.6)
        rational = (3.535 * a + 2.181 * a * a) / (1 + 2.276 * a + 2.577 * a * a)
        return jnp.where(tilted & (a < 1.6), rational, 1.0)


def _tan2(cosine: Array) -> Array:
    """`tan²θ` of `cosine = cos θ`, 0 where the cosine is not positive."""
    c = jnp.clip(cosine, 0.0, 1.0)
    safe = jnp.where(c > _SMALLEST_COSINE, c, 1.0)
    return jnp.where(c > _SMALLEST_COSINE, (1 - safe * safe) / (safe * safe), 0.0)
