"""Spheres shaded by other reflectance models, as images from other renderers are.

fitshade fits Phong or Blinn; these renders test what it does with a sphere that
is neither: a rough diffuse surface (Oren-Nayar), a diffuse term weighted by
Fresnel transmission, and microfacet (Cook-Torrance with Beckmann, or GGX with
Smith's masking, as rough plastics in physically based renderers have) highlights. The
camera is orthographic and the light directional, with the sphere, pixel and
supersampling conventions of `render_sphere`.

Radiance has the scale of `render_sphere`: a Lambertian surface of reflectance
`kd` lit head-on by `light_colour = 1` gives `kd`, i.e. every BRDF `f` enters as
`π · f · (N·L)`.
"""

import functools

import numpy as np

from ._types import Colour, Image, Vector3
from .pixel_filter import pixel_mean
from .reference import _check_image, _colour, _surface, _unit

_DIFFUSE_MODELS = ("lambert", "oren-nayar", "fresnel-lambert", "rough-lambert")
_SPECULAR_MODELS = ("none", "phong", "blinn", "beckmann", "trowbridge-reitz")
_FRESNELS = ("schlick", "exact")


def render_foreign(
    width: int,
    height: int,
    *,
    sphere: tuple[float, float, float],
    diffuse: Colour,
    specular: Colour = 0.0,
    diffuse_model: str = "lambert",
    specular_model: str = "none",
    diffuse_roughness: float = 0.0,
    specular_roughness: float = 0.3,
    alpha: float | None = None,
    ior: float = 1.5,
    fresnel: str = "schlick",
    masking: str = "v-cavity",
    ambient: Colour = 0.0,
    light: Vector3,
    light_colour: Colour = 1.0,
    background: Colour = 0.0,
    supersample: int | str = 1,
) -> Image:
    """Render a sphere with a non-Lambertian diffuse term and/or a foreign highlight.

    Each sample is `ambient + light_colour * (diffuse * d + specular * s)` with, for
    `n_l = N·L`, `n_v = N·V` (`V = (0, 0, 1)`), both terms 0 where `n_l ≤ 0`:

    - `"lambert"`: `d = n_l`.
    - `"oren-nayar"` (the qualitative model of Oren and Nayar 1994, roughness σ):
      `d = n_l · (A + B · max(0, cos(φi − φr)) · sin(θmax) · tan(θmin))` with
      `A = 1 − 0.5 σ²/(σ² + 0.33)`, `B = 0.45 σ²/(σ² + 0.09)`, which is
      `n_l · A + B · n_l · max(0, L·V − n_l n_v) / max(n_l, n_v)`. σ = 0 is Lambert.
    - `"fresnel-lambert"`: `d = (1 − F(n_l)) (1 − F(n_v)) n_l`, light that the
      surface transmits in and out again.
    - `"phong"` / `"blinn"`: `s = max(R·V, 0)^alpha` / `max(N·H, 0)^alpha`, as in
      `render_sphere`.
    - `"beckmann"`: Cook-Torrance, `s = π · D F G / (4 n_l n_v) · n_l
      = π D(N·H) F(V·H) G / (4 n_v)`, with `H = (L + V)/|L + V|`, the Beckmann
      distribution `D(c) = exp(−tan²θh / m²) / (π m² c⁴)` (normalised:
      `∫ D(N·H) (N·H) dω_H = 1`) and the V-cavity geometry term
      `G = min(1, 2 (N·H) n_v / (V·H), 2 (N·H) n_l / (V·H))` of Cook and Torrance.
    - `"trowbridge-reitz"` (GGX): the same microfacet form with the GGX
      distribution `D(c) = m² / (π (c² (m² − 1) + 1)²)` (normalised as Beckmann's)
      and Smith's separable masking-shadowing for it, `G = G1(n_l) G1(n_v)`,
      `G1(c) = 2c / (c + √(m² + (1 − m²) c²))` (Walter et al. 2007). Its tails
      are far longer than Beckmann's, so no Phong or Blinn lobe has its shape.

    With `masking="smith"` Beckmann's `G` is Smith's separable `G1(n_l) G1(n_v)`
    in the rational approximation of Walter et al. (2007) (what Mitsuba 3 uses):
    `a = 1/(m tanθ)`, `G1 = (3.535a + 2.181a²)/(1 + 2.276a + 2.577a²)` below
    `a = 1.6`, else 1.

    `F` is Schlick's `F0 + (1 − F0)(1 − cos)^5` with `F0 = ((n − 1)/(n + 1))²`, or
    the exact unpolarised dielectric Fresnel reflectance (`fresnel="exact"`).

    **Arguments:**

    - `width`, `height`, `sphere`, `ambient`, `light`, `light_colour`,
      `background`, `supersample` (K, or `"box"`): as in `render_sphere`.
    - `diffuse`, `specular`: kd and ks, a number (grey) or (r, g, b). `specular=0`
      (the default) or `specular_model="none"` gives a sphere with no highlight.
    - `diffuse_model`: `"lambert"`, `"oren-nayar"`, `"fresnel-lambert"` or
      `"rough-lambert"` (`T(n_l) T(n_v) n_l`, the rough surface's transmittance
      `rough_transmittance` at `specular_roughness`, as Mitsuba 3's
      `roughplastic`).
    - `specular_model`: `"none"`, `"phong"`, `"blinn"`, `"beckmann"` or
      `"trowbridge-reitz"`.
    - `diffuse_roughness`: Oren-Nayar's σ in radians, ≥ 0 (about 0.3 is chalky).
    - `specular_roughness`: the microfacet roughness m, > 0: Beckmann's RMS slope,
      GGX's width (Mitsuba's and most renderers' `alpha` for both).
    - `alpha`: the Phong/Blinn exponent, needed by those two only.
    - `ior`: the refractive index n > 1 of the Fresnel terms.
    - `fresnel`: `"schlick"` or `"exact"`.
    - `masking`: Beckmann's geometry term, `"v-cavity"` or `"smith"`.

    **Returns:**

    A float64 array of shape `(height, width, 3)`.
    """
    _check_models(diffuse_model, specular_model, fresnel)
    if masking not in ("v-cavity", "smith"):
        raise ValueError(f"masking must be 'v-cavity' or 'smith', got {masking!r}")
    _check_parameters(specular_model, diffuse_roughness, specular_roughness, alpha,
                      ior)
    width, height = _check_image(width, height, sphere, supersample)
    shading = dict(
        diffuse_model=diffuse_model,
        specular_model=specular_model,
        diffuse_roughness=float(diffuse_roughness),
        specular_roughness=float(specular_roughness),
        alpha=None if alpha is None else float(alpha),
        ior=float(ior),
        fresnel=fresnel,
        masking=masking,
    )
    kd = _colour(diffuse, "diffuse")
    ks = _colour(specular, "specular")
    ambient = _colour(ambient, "ambient")
    light_colour = _colour(light_colour, "light_colour")
    background = _colour(background, "background")
    to_light = _unit(light, "light")


    def sample(u, v):
        hit, _, normal, _ = _surface(u, v, "orthographic", None)
        d, s = _terms(normal, to_light, **shading)
        radiance = ambient + light_colour * (kd * d[..., None] + ks * s[..., None])
        return np.where(hit[..., None], radiance, background)

    return pixel_mean(width, height, sphere, supersample, sample,
                      silhouette_radius=sphere[2])


def schlick_fresnel(cosine, ior: float):
    """Schlick's `F0 + (1 − F0)(1 − c)^5`, `F0 = ((n − 1)/(n + 1))²`, c in [0, 1]."""
    f0 = ((ior - 1) / (ior + 1)) ** 2
    c = np.clip(cosine, 0.0, 1.0)
    return f0 + (1 - f0) * (1 - c) ** 5


def dielectric_fresnel(cosine, ior: float):
    """The exact unpolarised Fresnel reflectance from air into index n > 1.

    `F = ½ ((g − c)/(g + c))² (1 + ((c(g + c) − 1)/(c(g − c) + 1))²)`,
    `g = √(n² − 1 + c²)`; `F(1) = ((n − 1)/(n + 1))²`, `F(0) = 1`.
    """
    c = np.clip(cosine, 0.0, 1.0)
    g = np.sqrt(ior * ior - 1 + c * c)
    ratio = ((c * (g + c) - 1) / (c * (g - c) + 1)) ** 2
    return 0.5 * ((g - c) / (g + c)) ** 2 * (1 + ratio)


def beckmann_distribution(cos_half, roughness: float):
    """Beckmann's `D(c) = exp(−tan²θ / m²) / (π m² c⁴)` for `c = N·H`; 0 where c ≤ 0.

    Normalised as a microfacet distribution: `∫ D(N·H) (N·H) dω_H = 1` over the
    hemisphere.
    """
    c = np.asarray(cos_half, dtype=np.float64)
    safe = np.where(c > 0, c, 1.0)
    tan2 = (1 - safe * safe) / (safe * safe)
    m2 = roughness * roughness
    return np.where(c > 0, np.exp(-tan2 / m2) / (np.pi * m2 * safe**4), 0.0)


def ggx_distribution(cos_half, roughness: float):
    """GGX's (Trowbridge-Reitz) `D(c) = m² / (π (c² (m² − 1) + 1)²)` for `c = N·H`;
    0 where c ≤ 0. Normalised as `beckmann_distribution` is."""
    c = np.asarray(cos_half, dtype=np.float64)
    m2 = roughness * roughness
    denominator = c * c * (m2 - 1) + 1
    return np.where(c > 0, m2 / (np.pi * denominator * denominator), 0.0)


def smith_ggx_masking(cosine, roughness: float):
    """Smith's masking of GGX for one direction at `cosine = N·ω` in [0, 1]:
    `G1(c) = 2c / (c + √(m² + (1 − m²) c²))`; 1 at normal incidence, 0 at grazing."""
    c = np.clip(cosine, 0.0, 1.0)
    m2 = roughness * roughness
    return 2 * c / np.maximum(c + np.sqrt(m2 + (1 - m2) * c * c), 1e-300)


def smith_beckmann_masking(cosine, roughness: float):
    """Smith's masking of Beckmann for one direction at `cosine = N·ω` in [0, 1], in
    the rational approximation of Walter et al. (2007): `a = 1/(m tanθ)`,
    `(3.535a + 2.181a²)/(1 + 2.276a + 2.577a²)` for `a < 1.6`, else 1."""
    c = np.clip(np.asarray(cosine, dtype=np.float64), 0.0, 1.0)
    tan = np.sqrt(np.maximum(1 - c * c, 0.0)) / np.maximum(c, 1e-300)
    a = 1 / np.maximum(roughness * tan, 1e-300)
    rational = (3.535 * a + 2.181 * a * a) / (1 + 2.276 * a + 2.577 * a * a)
    return np.where(c <= 0, 0.0, np.where(a >= 1.6, 1.0, rational))


def _terms(normal, to_light, *, diffuse_model, specular_model, diffuse_roughness,
           specular_roughness, alpha, ior, fresnel, masking="v-cavity"):
    """The diffuse factor `d` and specular factor `s` of every sample."""
    view = np.array([0.0, 0.0, 1.0])
    n_l = normal @ to_light
    n_v = normal[..., 2]
    lit = n_l > 0
    reflectance = schlick_fresnel if fresnel == "schlick" else dielectric_fresnel
    if diffuse_model == "lambert":
        d = n_l
    elif diffuse_model == "oren-nayar":
        d = _oren_nayar(n_l, n_v, to_light @ view, diffuse_roughness)
    elif diffuse_model == "rough-lambert":
        t = rough_transmittance(specular_model, specular_roughness, ior, fresnel)
        d = t(n_l) * t(n_v) * n_l
    else:
        d = (1 - reflectance(n_l, ior)) * (1 - reflectance(n_v, ior)) * n_l
    half = to_light + view
    half = half / max(np.linalg.norm(half), 1e-300)
    n_h = normal @ half
    if specular_model == "none":
        s = np.zeros_like(n_l)
    elif specular_model == "phong":
        reflected = 2 * n_l[..., None] * normal - to_light
        s = np.maximum(reflected @ view, 0.0) ** alpha
    elif specular_model == "blinn":
        s = np.maximum(n_h, 0.0) ** alpha
    elif specular_model == "beckmann":
        # L = −V leaves no half vector, but then nothing is lit either.
        v_h = max(float(half @ view), 1e-300)
        distribution = beckmann_distribution(n_h, specular_roughness)
        if masking == "smith":
            geometry = (smith_beckmann_masking(n_l, specular_roughness)
                        * smith_beckmann_masking(n_v, specular_roughness)
                        / np.where(n_v > 0, n_v, 1.0))
        else:
            geometry = _geometry_over_n_v(n_h, n_l, n_v, v_h)
        s = np.pi * distribution * reflectance(v_h, ior) * geometry / 4
    else:
        v_h = max(float(half @ view), 1e-300)
        distribution = ggx_distribution(n_h, specular_roughness)
        s = np.pi * distribution * reflectance(v_h, ior) * _smith_over_n_v(
            n_l, n_v, specular_roughness) / 4
    return np.where(lit, d, 0.0), np.where(lit, s, 0.0)


_POLAR, _AZIMUTH = 1000, 72  # midpoints in x (θ_h = (π/2) x²) and in the azimuth
_BELOW_ONE = 1 - 1e-12  # keeps the masking's tan θ off 0 (its rational form overflows)


@functools.lru_cache(maxsize=16)
def rough_transmittance(specular_model: str, roughness: float, ior: float,
                        fresnel: str):
    """`T(μ)` for `specular_model` `"trowbridge-reitz"` or `"beckmann"`: the share
    of light at `cos θ = μ` that crosses a rough dielectric surface (refracted
    through its facets, less what they reflect and what Smith's masking takes on
    the way in and on the refracted way), `∫ (1 − F(ω·h)) G1(ω) G1(ω_t) D(h)
    (ω·h)/μ dω_h`, as a function of μ (linear between 129 cosines). A midpoint
    rule over `θ_h = (π/2) x²` and the azimuth, in float64."""
    reflectance = schlick_fresnel if fresnel == "schlick" else dielectric_fresnel
    if specular_model == "trowbridge-reitz":
        distribution, masking = ggx_distribution, smith_ggx_masking
    elif specular_model == "beckmann":
        distribution, masking = beckmann_distribution, smith_beckmann_masking
    else:
        raise ValueError("the rough surface's transmittance needs a microfacet "
                         f"specular_model, got {specular_model!r}")
    x = (np.arange(_POLAR) + 0.5) / _POLAR
    theta = np.pi / 2 * x * x
    d_theta = np.pi * x / _POLAR
    phi = (np.arange(_AZIMUTH) + 0.5) / _AZIMUTH * np.pi  # even in the azimuth
    mus = np.linspace(1e-6, 1.0, 129)
    values = []
    for mu in mus:
        sin_i = np.sqrt(1 - mu * mu)
        th, ph = theta[:, None], phi[None, :]
        i_h = sin_i * np.sin(th) * np.cos(ph) + mu * np.cos(th)
        cos_t = np.sqrt(np.maximum(1 - (1 - i_h * i_h) / ior**2, 0.0))
        t_z = -mu / ior + (i_h / ior - cos_t) * np.cos(th)
        inside = (i_h > 0) & (t_z < 0)
        integrand = np.where(
            inside, (1 - reflectance(np.clip(i_h, 0, 1), ior))
            * masking(min(mu, _BELOW_ONE), roughness)
            * masking(np.minimum(-t_z, _BELOW_ONE), roughness)
            * distribution(np.cos(th), roughness)
            * i_h / mu, 0.0)
        # dω_h = sin θ dθ dφ over the whole circle (twice the half).
        values.append(np.sum(integrand * np.sin(th) * d_theta[:, None])
                      * 2 * np.pi / _AZIMUTH)
    values = np.array(values)
    return lambda mu: np.interp(np.clip(mu, 0.0, 1.0), mus, values)


def _oren_nayar(n_l, n_v, l_v, sigma):
    """Oren-Nayar's factor in the closed form `n_l A + B n_l max(0, L·V − n_l n_v) /
    max(n_l, n_v)` (`sin θmax tan θmin` times `cos(φi − φr)` simplified)."""
    s2 = sigma * sigma
    a = 1 - 0.5 * s2 / (s2 + 0.33)
    b = 0.45 * s2 / (s2 + 0.09)
    largest = np.maximum(np.maximum(n_l, n_v), 1e-300)
    return n_l * a + b * n_l * np.maximum(l_v - n_l * n_v, 0.0) / largest


def _geometry_over_n_v(n_h, n_l, n_v, v_h):
    """`G / n_v` for the V-cavity G; at the silhouette (n_v = 0) its limit
    `2 (N·H)/(V·H)`."""
    masking = 2 * np.maximum(n_h, 0.0) / v_h
    geometry = np.minimum(np.minimum(1.0, masking * n_v), masking * n_l)
    return np.where(n_v > 0, geometry / np.where(n_v > 0, n_v, 1.0), masking)


def _smith_over_n_v(n_l, n_v, roughness: float):
    """`G / n_v` for Smith's GGX `G = G1(n_l) G1(n_v)`: `G1(n_v) / n_v` is written
    out, finite at the silhouette (its limit there is `2 / m`)."""
    c = np.clip(n_v, 0.0, 1.0)
    m2 = roughness * roughness
    masking_over_n_v = 2 / (c + np.sqrt(m2 + (1 - m2) * c * c))
    return smith_ggx_masking(n_l, roughness) * masking_over_n_v


def _check_models(diffuse_model, specular_model, fresnel):
    for value, allowed, name in (
        (diffuse_model, _DIFFUSE_MODELS, "diffuse_model"),
        (specular_model, _SPECULAR_MODELS, "specular_model"),
        (fresnel, _FRESNELS, "fresnel"),
    ):
        if value not in allowed:
            raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _check_parameters(specular_model, diffuse_roughness, specular_roughness, alpha,
                      ior):
    if not (np.isfinite(diffuse_roughness) and diffuse_roughness >= 0):
        raise ValueError(f"diffuse_roughness must be >= 0, got {diffuse_roughness!r}")
    if not (np.isfinite(specular_roughness) and specular_roughness > 0):
        raise ValueError(
            f"specular_roughness must be > 0, got {specular_roughness!r}"
        )
    if not (np.isfinite(ior) and ior > 1):
        raise ValueError(f"ior must be > 1, got {ior!r}")
    if specular_model in ("phong", "blinn") and not (
        alpha is not None and np.isfinite(alpha) and alpha >= 0
    ):
        raise ValueError(f"{specular_model} needs alpha >= 0, got {alpha!r}")
