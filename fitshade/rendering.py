"""Shading surface samples with a material and a specular model."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _checks, transmittance
from ._custom_types import Array, Image, Scalar, Vector
from ._vectors import normalise
from .models import AbstractSpecular, is_microfacet
from .response import MAX_BLUR, MAX_PER_SIDE, spread_cdf
from .scene import Scene, Surface


def _vector(value) -> Array:
    return jnp.broadcast_to(jnp.asarray(value, dtype=float), (3,))


class Material(eqx.Module):
    """What the sphere is made of, in linear radiance units.

    **Arguments:**

    - `alpha`: the shininess exponent, `> 0`.
    - `specular`: `ks` per channel (multiplied by the light colour).
    - `diffuse`: `kd` per channel (multiplied by the light colour).
    - `ambient`: the ambient radiance added everywhere on the sphere (a renderer's
      scalar ambient times `kd`).

    For the microfacet models (`GGX`, `Beckmann`) `alpha` is `1/m²` of the roughness
    `m`: `Material.from_roughness(m, ...)` makes one, `roughness` reads it.
    """

    alpha: Scalar = eqx.field(converter=lambda a: jnp.asarray(a, dtype=float))
    specular: Vector = eqx.field(converter=_vector, default=1.0)
    diffuse: Vector = eqx.field(converter=_vector, default=0.0)
    ambient: Vector = eqx.field(converter=_vector, default=0.0)

    @classmethod
    def from_roughness(cls, roughness, specular=1.0, diffuse=0.0, ambient=0.0
                       ) -> "Material":
        """A material for a microfacet model of roughness `m > 0` (`alpha = 1/m²`)."""
        _checks.positive(jnp.asarray(roughness, dtype=float), "Material roughness")
        return cls(jnp.asarray(roughness, dtype=float) ** -2, specular, diffuse,
                   ambient)

    @property
    def roughness(self) -> Array:
        """The microfacet roughness `m = 1/√alpha`."""
        return self.alpha ** -0.5

    def __check_init__(self):
        _checks.positive(self.alpha, "Material alpha")
        for name in ("specular", "diffuse", "ambient"):
            _checks.non_negative(getattr(self, name), f"Material {name}")


def shade(
    surface: Surface,
    material: Material,
    model: AbstractSpecular,
    light_colour: Vector = np.ones(3),
) -> Array:
    """Radiance `ambient + light_colour*f*(kd*max(N·L, 0) + ks*spec)` of each sample,
    `f` the light's falloff (`Surface.falloff`; 1 when None).

    Samples outside the sphere get the same formula; callers mask them.
    """
    spec = model.specular(surface.normal, surface.light, surface.view, material.alpha)
    if is_microfacet(model):
        table = None
        if model.needs_transmittance() and model.diffuse_roughness is None:
            # The rough surface's transmittance at the material's own roughness.
            table = transmittance.table(model, material.roughness)
        diffuse = model.diffuse_factor(surface.normal, normalise(surface.light),
                                       normalise(surface.view), table)
    else:
        diffuse = jnp.maximum(surface.cos_light(), 0)
    direct = (
        material.diffuse * diffuse[..., None]
        + material.specular * spec[..., None]
    )
    if surface.falloff is not None:
        direct = direct * surface.falloff[..., None]
    return material.ambient + light_colour * direct


@eqx.filter_jit
def render(
    scene: Scene,
    material: Material,
    model: AbstractSpecular,
    *,
    supersample: int = 1,
    blur: float = 0.0,
) -> Image:
    """Render the scene: linear radiance of shape `(height, width, 3)`.

    **Arguments:**

    - `scene`, `material`, `model`: what to draw.
    - `supersample`: `K` for `K×K` samples per pixel, averaged (anti-aliased edges).
    - `blur`: `σ` in pixels of a lens's Gaussian point-spread, from 0 (none) to
      `fitshade.response.MAX_BLUR`. The image is blurred, not each pixel: it is
      drawn at `blur_supersample(K, σ)` samples per pixel side over the frame and
      a margin of `⌈4σ⌉` pixels around it (what the lens sees beyond the frame),
      and each pixel is the mean of those samples weighted by `box(1 px) ⊛
      Gaussian(σ)` integrated over each sample's cell, so that the outline is
      blurred into the background too.
    """
    if isinstance(supersample, bool) or not isinstance(supersample, int) or (
            supersample < 1):
        raise ValueError(f"supersample must be a positive integer, got "
                         f"{supersample!r}")
    blur = _checked_blur(blur)
    if blur > 0:
        return _blurred(scene, material, model, blur_supersample(supersample, blur),
                        blur)
    surface = scene.pixel_surface(supersample)
    radiance = shade(surface, material, model, scene.light_colour)
    radiance = jnp.where(surface.inside[..., None], radiance, scene.background)
    k = supersample
    blocks = radiance.reshape(scene.height, k, scene.width, k, 3)
    return blocks.mean(axis=(1, 3))


def blur_supersample(supersample: int, blur: float) -> int:
    """The samples per pixel side a render with `blur` draws: `K`, or more where
    `σ` is small against the sample spacing (at least `2/σ`, up to 8)."""
    if blur == 0:
        return supersample
    return max(supersample, min(MAX_PER_SIDE, math.ceil(2 / blur)))


def _checked_blur(blur) -> float:
    if isinstance(blur, bool) or not isinstance(blur, int | float | np.integer
                                                 | np.floating):
        raise TypeError(f"blur must be a number of pixels, got {blur!r}")
    if not (math.isfinite(blur) and 0 <= blur <= MAX_BLUR):
        raise ValueError(f"blur must be from 0 to {MAX_BLUR:g} pixels, got {blur!r}")
    return float(blur)


def _blurred(scene: Scene, material, model, k: int, blur: float) -> Image:
    """The render blurred by `blur` pixels, from `k×k` samples per pixel."""
    margin = math.ceil(4 * blur)
    x = (jnp.arange(-margin * k, (scene.width + margin) * k) + 0.5) / k
    y = (jnp.arange(-margin * k, (scene.height + margin) * k) + 0.5) / k
    surface = scene.surface(*jnp.meshgrid(x, y, indexing="xy"))
    radiance = shade(surface, material, model, scene.light_colour)
    radiance = jnp.where(surface.inside[..., None], radiance, scene.background)
    # Channels as the batch of a one-feature convolution, separable: down the
    # columns, then along the rows, each at a stride of one pixel.
    channels = jnp.moveaxis(radiance, -1, 0)[:, None]
    weights = jnp.asarray(_footprint_weights(k, blur, margin), radiance.dtype)
    for axis, stride in ((2, (k, 1)), (3, (1, k))):
        shape = [1, 1, 1, 1]
        shape[axis] = weights.size
        channels = jax.lax.conv_general_dilated(
            channels, weights.reshape(shape), stride, "VALID",
            precision=jax.lax.Precision.HIGHEST)
    return jnp.moveaxis(channels[:, 0], 0, -1)


def _footprint_weights(k: int, blur: float, margin: int) -> np.ndarray:
    """The weight of each sample cell (`1/k` px) from `margin` pixels before a
    pixel to `margin` after it: `box(1 px) ⊛ Gaussian(blur)` integrated over
    the cell (float64, summing to 1)."""
    edges = np.arange((1 + 2 * margin) * k + 1) / k - margin
    weights = np.diff(spread_cdf(edges, blur))
    return weights / weights.sum()
