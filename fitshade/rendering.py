"""Shading surface samples with a material and a specular model."""

import equinox as eqx
import jax.numpy as jnp

from . import _checks
from ._custom_types import Array, Image, Scalar, Vector
from .models import AbstractSpecular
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
    """

    alpha: Scalar = eqx.field(converter=lambda a: jnp.asarray(a, dtype=float))
    specular: Vector = eqx.field(converter=_vector, default=1.0)
    diffuse: Vector = eqx.field(converter=_vector, default=0.0)
    ambient: Vector = eqx.field(converter=_vector, default=0.0)

    def __check_init__(self):
        _checks.positive(self.alpha, "Material alpha")
        for name in ("specular", "diffuse", "ambient"):
            _checks.non_negative(getattr(self, name), f"Material {name}")


def shade(
    surface: Surface,
    material: Material,
    model: AbstractSpecular,
    light_colour: Vector = jnp.ones(3),
) -> Array:
    """Radiance `ambient + light_colour*f*(kd*max(N·L, 0) + ks*spec)` of each sample,
    `f` the light's falloff (`Surface.falloff`; 1 when None).

    Samples outside the sphere get the same formula; callers mask them.
    """
    cos_light = surface.cos_light()
    spec = model.specular(surface.normal, surface.light, surface.view, material.alpha)
    direct = (
        material.diffuse * jnp.maximum(cos_light, 0)[..., None]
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
) -> Image:
    """Render the scene: linear radiance of shape `(height, width, 3)`.

    **Arguments:**

    - `scene`, `material`, `model`: what to draw.
    - `supersample`: `K` for `K×K` samples per pixel, averaged (anti-aliased edges).
    """
    if isinstance(supersample, bool) or not isinstance(supersample, int) or (
            supersample < 1):
        raise ValueError(f"supersample must be a positive integer, got "
                         f"{supersample!r}")
    surface = scene.pixel_surface(supersample)
    radiance = shade(surface, material, model, scene.light_colour)
    radiance = jnp.where(surface.inside[..., None], radiance, scene.background)
    k = supersample
    blocks = radiance.reshape(scene.height, k, scene.width, k, 3)
    return blocks.mean(axis=(1, 3))
