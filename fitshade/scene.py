"""The analytic sphere scene and its per-sample surface geometry.

Geometry depends on the scene, never on the material: `Scene.surface` computes it once,
and renders and fits reuse it.
"""

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import _checks
from ._custom_types import Array, Directions, Mask, Vector
from ._vectors import dot, normalise
from .models import halfway


def _vector(value) -> Array:
    return jnp.broadcast_to(jnp.asarray(value, dtype=float), (3,))


def _scalar(value) -> Array:
    return jnp.asarray(value, dtype=float)


class Sphere(eqx.Module):
    """A sphere's silhouette: centre `(cx, cy)` and radius `r` in pixel units.

    Pixel centres lie at `(j + 0.5, i + 0.5)`; `y` grows downwards.
    """

    cx: Array = eqx.field(converter=_scalar)
    cy: Array = eqx.field(converter=_scalar)
    radius: Array = eqx.field(converter=_scalar)

    def __check_init__(self):
        _checks.finite(self.cx, "Sphere cx")
        _checks.finite(self.cy, "Sphere cy")
        _checks.positive(self.radius, "Sphere radius")


class AbstractCamera(eqx.Module):
    @abc.abstractmethod
    def intersect(
        self, dx: Array, dy: Array, radius: Array
    ) -> tuple[Array, Directions, Directions]:
        """`(inside, position, view)` for offsets `(dx, dy)` from the sphere's centre
        (pixels, y up) on the plane through it; positions in sphere radii."""


class Orthographic(AbstractCamera):
    """Viewer at infinity along +z: `V = (0, 0, 1)` everywhere (one shared vector)."""

    def intersect(self, dx, dy, radius):
        # r² − dx² − dy² in pixel units is exact for pixel centres, so `z` keeps full
        # precision near the rim, where 1 − u² − v² would cancel.
        z2 = radius**2 - dx**2 - dy**2
        inside = z2 > 0
        z = jnp.sqrt(jnp.maximum(z2, 0)) / radius
        position = jnp.stack([dx / radius, dy / radius, z], axis=-1)
        return inside, position, jnp.array([0.0, 0.0, 1.0], dtype=z.dtype)


class Perspective(AbstractCamera):
    """An eye at `(0, 0, distance)` (in sphere radii, `> 1`) looking at the sphere.

    The pixel `(u, v)` names the point `(u, v, 0)` on the plane through the sphere's
    centre; its ray from the eye meets the unit sphere at the surface point. The
    silhouette is therefore slightly larger than `radius` pixels.
    """

    distance: Array = eqx.field(converter=_scalar, default=5.0)

    def __check_init__(self):
        d = _checks.concrete(self.distance)
        if d is not None and not (np.isfinite(d) and d > 1):
            raise ValueError(f"Perspective distance must be > 1 sphere radius, got "
                             f"{d}")

    def intersect(self, dx, dy, radius):
        u, v = dx / radius, dy / radius
        d = self.distance
        eye = jnp.stack([jnp.zeros_like(d), jnp.zeros_like(d), d])
        ray = jnp.stack([u, v, jnp.broadcast_to(-d, u.shape)], axis=-1)
        # |eye + t ray|^2 = 1, nearest root.
        a = dot(ray, ray)
        half_b = dot(ray, eye)
        c = d**2 - 1
        disc = half_b**2 - a * c
        inside = disc > 0
        t = (-half_b - jnp.sqrt(jnp.maximum(disc, 0))) / a
        position = eye + t[..., None] * ray
        position = jnp.where(inside[..., None], position, jnp.array([0.0, 0.0, 1.0]))
        return inside, position, normalise(eye - position)


class AbstractLight(eqx.Module):
    @abc.abstractmethod
    def direction(self, position: Directions) -> Directions:
        """Unit direction from each surface point towards the light."""


class Directional(AbstractLight):
    """A light at infinity; `direction` points from the surface to it (any length)."""

    vector: Array = eqx.field(converter=_vector)

    def __check_init__(self):
        _checks.direction(self.vector, "Directional light")

    def direction(self, position):
        return normalise(self.vector)


class Point(AbstractLight):
    """A point light at `position` in eye space (sphere radii, sphere at the origin).

    No distance falloff: only the direction varies over the surface.
    """

    position: Array = eqx.field(converter=_vector)

    def __check_init__(self):
        _checks.finite(self.position, "Point light position")

    def direction(self, position):
        return normalise(self.position - position)


class Surface(eqx.Module):
    """Per-sample geometry of a scene, computed once.

    `light` and `view` are `(3,)` uniforms when they are the same for every sample
    (directional light, orthographic camera) and `(..., 3)` arrays otherwise.
    """

    normal: Directions
    light: Directions
    view: Directions
    inside: Mask

    def halfway(self) -> Directions:
        """Blinn's `H`: a single 3-vector when light and view are both uniforms."""
        return halfway(self.light, self.view)

    def cos_light(self) -> Array:
        """`N·L` per sample."""
        return dot(self.normal, self.light)


class Scene(eqx.Module):
    """An image of one analytic sphere under one light.

    **Arguments:**

    - `width`, `height`: image size in pixels.
    - `sphere`: the sphere's silhouette in pixels.
    - `light`: `Directional(vector)` (default `(0, 0, 1)`, behind the viewer) or
      `Point(position)`.
    - `camera`: `Orthographic()` (default) or `Perspective(distance)`.
    - `light_colour`: multiplies the diffuse and specular terms.
    - `background`: the linear colour outside the sphere.
    """

    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    sphere: Sphere
    light: AbstractLight = Directional((0.0, 0.0, 1.0))
    camera: AbstractCamera = Orthographic()
    light_colour: Vector = eqx.field(converter=_vector, default=(1.0, 1.0, 1.0))
    background: Vector = eqx.field(converter=_vector, default=(0.0, 0.0, 0.0))

    def __check_init__(self):
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be at least 1x1, got "
                             f"{self.width}x{self.height}")
        _checks.non_negative(self.light_colour, "Scene light_colour")
        _checks.finite(self.background, "Scene background")

    def sample_points(self, supersample: int = 1) -> tuple[Array, Array]:
        """Pixel coordinates `(x, y)` of the `K×K` sub-samples of every pixel.

        Shapes `(height*K, width*K)`; `K = 1` gives the pixel centres `(j+0.5, i+0.5)`.
        """
        k = supersample
        x = (jnp.arange(self.width * k) + 0.5) / k
        y = (jnp.arange(self.height * k) + 0.5) / k
        return jnp.meshgrid(x, y, indexing="xy")

    def surface(self, x: Array, y: Array) -> Surface:
        """The surface geometry seen at pixel coordinates `x`, `y` (equal shapes)."""
        s = self.sphere
        inside, position, view = self.camera.intersect(x - s.cx, s.cy - y, s.radius)
        # The unit sphere is centred at the origin, so the normal is the position.
        normal = position
        return Surface(normal, self.light.direction(position), view, inside)

    def pixel_surface(self, supersample: int = 1) -> Surface:
        """`surface` at every sub-sample of the image, shape `(height*K, width*K)`."""
        return self.surface(*self.sample_points(supersample))
