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
from ._vectors import dot, normalise, tiny
from .models import halfway


def _vector(value) -> Array:
    return jnp.broadcast_to(jnp.asarray(value, dtype=float), (3,))


def _scalar(value) -> Array:
    return jnp.asarray(value, dtype=float)


def _show(x) -> str:
    return str(np.asarray(x).tolist())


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


class SphereAt(eqx.Module):
    """The unit sphere of a pinhole scene, centred at `centre` in eye space.

    Eye space as in OpenGL, the camera at the origin looking along −z; lengths in
    sphere radii. The centre must lie in front of the camera (`z < 0`) and the
    camera outside the sphere (`|centre| > 1`).
    """

    centre: Array = eqx.field(converter=_vector)

    def __check_init__(self):
        _checks.finite(self.centre, "SphereAt centre")
        c = _checks.concrete(self.centre)
        if c is None:
            return
        if not c[2] < 0:
            raise ValueError(f"SphereAt centre must lie in front of the camera "
                             f"(z < 0), got {_show(c)}")
        if not np.linalg.norm(np.asarray(c, np.float64)) > 1:
            raise ValueError(f"the camera is inside the sphere: SphereAt centre must "
                             f"be more than 1 radius from the origin, got {_show(c)}")


class AbstractCamera(eqx.Module):
    @abc.abstractmethod
    def see(
        self, sphere, x: Array, y: Array, width: int, height: int
    ) -> tuple[Mask, Directions, Directions, Directions]:
        """`(inside, position, normal, view)` at pixel coordinates `x`, `y`.

        `position` is the surface point in the frame point lights are given in:
        relative to the sphere's centre for the cameras on the sphere's axis,
        relative to the camera for the pinhole; sphere radii.
        """


class _OnAxis(AbstractCamera):
    """A camera on the sphere's axis, whose sphere is a `Sphere` silhouette."""

    @abc.abstractmethod
    def intersect(
        self, dx: Array, dy: Array, radius: Array
    ) -> tuple[Array, Directions, Directions]:
        """`(inside, position, view)` for offsets `(dx, dy)` from the sphere's centre
        (pixels, y up) on the plane through it; positions in sphere radii."""

    def see(self, sphere, x, y, width, height):
        inside, position, view = self.intersect(x - sphere.cx, sphere.cy - y,
                                                sphere.radius)
        # The unit sphere is centred at the origin, so the normal is the position.
        return inside, position, position, view


class Orthographic(_OnAxis):
    """Viewer at infinity along +z: `V = (0, 0, 1)` everywhere (one shared vector)."""

    def intersect(self, dx, dy, radius):
        # r² − dx² − dy² in pixel units is exact for pixel centres, so `z` keeps full
        # precision near the rim, where 1 − u² − v² would cancel.
        z2 = radius**2 - dx**2 - dy**2
        inside = z2 > 0
        z = jnp.sqrt(jnp.maximum(z2, 0)) / radius
        position = jnp.stack([dx / radius, dy / radius, z], axis=-1)
        return inside, position, jnp.array([0.0, 0.0, 1.0], dtype=z.dtype)


class Perspective(_OnAxis):
    """An eye at `(0, 0, distance)` (in sphere radii, `> 1`) looking at the sphere.

    Kept for one release: `Pinhole` with `SphereAt` is the general camera. This is
    its special case with the eye on the sphere's axis: the pixel `(u, v)` names
    the point `(u, v, 0)` on the plane through the sphere's centre, and its ray from
    the eye meets the unit sphere at the surface point. The silhouette is therefore
    slightly larger than `radius` pixels.
    """

    distance: Array = eqx.field(converter=_scalar, default=5.0)

    def __check_init__(self):
        d = _checks.concrete(self.distance)
        if d is not None and not (np.isfinite(d) and d > 1):
            raise ValueError(f"Perspective distance must be > 1 sphere radius, got "
                             f"{d}")

    def intersect(self, dx, dy, radius):
        d = self.distance
        # The eye at the origin sees the sphere at (0, 0, −d) through the ray
        # (u, v, −d); positions move back to the sphere's frame.
        centre = jnp.stack([jnp.zeros_like(d), jnp.zeros_like(d), -d])
        ray = jnp.stack([dx / radius, dy / radius, jnp.broadcast_to(-d, dx.shape)],
                        axis=-1)
        inside, position, _ = hit_sphere(ray, centre)
        position = jnp.where(inside[..., None], position - centre,
                             jnp.array([0.0, 0.0, 1.0]))
        return inside, position, normalise(-ray)


class Pinhole(AbstractCamera):
    """A pinhole camera at the eye-space origin looking along −z; its sphere is a
    `SphereAt`.

    **Arguments:**

    - `fov`: the horizontal field of view in degrees, in (0, 180). The focal length
      is `f = (W/2)/tan(fov/2)` pixels; pixels are square.
    - `principal`: the principal point `(px, py)` in pixel coordinates (x right,
      y down); default the image centre `(W/2, H/2)`.

    Pixel `(x, y)` is the ray `((x − px)/f, −(y − py)/f, −1)` from the origin; its
    nearest meeting with the sphere is the surface point, and `V` points back along
    the ray. A sphere off the optical axis has an elliptical outline.
    """

    fov: Array = eqx.field(converter=_scalar)
    principal: Array | None = eqx.field(
        default=None,
        converter=lambda p: None if p is None else jnp.broadcast_to(
            jnp.asarray(p, dtype=float), (2,)))

    def __check_init__(self):
        fov = _checks.concrete(self.fov)
        if fov is not None and not (np.isfinite(fov) and 0 < fov < 180):
            raise ValueError(f"Pinhole fov must be in (0, 180) degrees, got "
                             f"{_show(fov)}")
        if self.principal is not None:
            _checks.finite(self.principal, "Pinhole principal point")

    def focal_length(self, width: int) -> Array:
        """`f` in pixels: `(W/2)/tan(fov/2)`."""
        return (width / 2) / jnp.tan(jnp.deg2rad(self.fov) / 2)

    def rays(self, x: Array, y: Array, width: int, height: int) -> Directions:
        """The (unnormalised) ray direction `((x − px)/f, −(y − py)/f, −1)` of each
        pixel coordinate."""
        f = self.focal_length(width)
        if self.principal is None:
            px, py = width / 2, height / 2
        else:
            px, py = self.principal[0], self.principal[1]
        u, v = (x - px) / f, (py - y) / f
        return jnp.stack([u, v, -jnp.ones_like(u)], axis=-1)

    def see(self, sphere, x, y, width, height):
        rays = self.rays(x, y, width, height)
        inside, position, normal = hit_sphere(rays, sphere.centre)
        return inside, position, normal, normalise(-rays)


def hit_sphere(rays: Directions, centre: Vector) -> tuple[Mask, Directions,
                                                         Directions]:
    """`(inside, position, normal)` where rays from the origin meet the unit sphere
    at `centre` first.

    The nearer root of `a t² − 2 b t + c = 0` (`a = |D|²`, `b = D·C`,
    `c = |C|² − 1`) is taken as `c / (b + √(b² − a c))`, which does not cancel.
    Values and gradients are finite everywhere: the square root is guarded at a
    grazing ray and misses divide by 1; there `position` is 0 and `normal`
    `(0, 0, 1)`, meaningless but finite.
    """
    a = dot(rays, rays)
    b = dot(rays, centre)
    c = dot(centre, centre) - 1
    disc = b * b - a * c
    inside = (disc > 0) & (b > 0)
    root = jnp.sqrt(jnp.maximum(disc, tiny(disc.dtype)))
    t = jnp.where(inside, c / jnp.where(inside, b + root, 1), 0)
    position = t[..., None] * rays
    normal = jnp.where(inside[..., None], normalise(position - centre),
                       jnp.array([0.0, 0.0, 1.0], dtype=position.dtype))
    return inside, position, normal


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


FALLOFFS = ("none", "inverse-square")


class Point(AbstractLight):
    """A point light at `position` in eye space, in sphere radii: relative to the
    sphere's centre with a `Sphere` (orthographic camera), relative to the camera
    with a `SphereAt` (pinhole camera). It must lie outside the sphere.

    **Arguments:**

    - `position`: where the light is.
    - `falloff`: `"none"` (the default; only the direction varies over the surface,
      as POV-Ray's point lights without fade) or `"inverse-square"` (a real lamp:
      irradiance ∝ 1/d², d the distance from the surface point to the light,
      normalised to 1 at the sphere's centre).
    """

    position: Array = eqx.field(converter=_vector)
    falloff: str = eqx.field(static=True, default="none")

    def __check_init__(self):
        _checks.finite(self.position, "Point light position")
        if self.falloff not in FALLOFFS:
            raise ValueError(f"Point falloff must be one of "
                             f"{', '.join(map(repr, FALLOFFS))}, got {self.falloff!r}")

    def direction(self, position):
        return normalise(self.position - position)

    def attenuation(self, position: Directions, centre: Vector) -> Array | None:
        """The falloff factor `(d0/d)²` at each surface point (`d0`: from the
        sphere's `centre` to the light), or None without falloff."""
        if self.falloff == "none":
            return None
        to_light = self.position - position
        to_centre = self.position - centre
        # A lamp at the pinhole camera is at 0 from the misses' placeholder points.
        squared = jnp.maximum(dot(to_light, to_light), tiny(to_light.dtype))
        return dot(to_centre, to_centre) / squared


class Surface(eqx.Module):
    """Per-sample geometry of a scene, computed once.

    `light` and `view` are `(3,)` uniforms when they are the same for every sample
    (directional light, orthographic camera) and `(..., 3)` arrays otherwise.
    """

    normal: Directions
    light: Directions
    view: Directions
    inside: Mask
    falloff: Array | None = None  # the light's factor per sample; None: 1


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
    - `sphere`: `Sphere(cx, cy, r)`, the silhouette in pixels, for the orthographic
      camera; `SphereAt((x, y, z))`, the unit sphere's eye-space centre in sphere
      radii, for the pinhole camera.
    - `light`: `Directional(vector)` (default `(0, 0, 1)`, behind the viewer) or
      `Point(position, falloff)` (eye space, sphere radii; see `Point` for its
      origin and falloff).
    - `camera`: `Orthographic()` (default), `Pinhole(fov)`, or the deprecated
      `Perspective(distance)` (with a `Sphere`).
    - `light_colour`: multiplies the diffuse and specular terms.
    - `background`: the linear colour outside the sphere.
    """

    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    sphere: Sphere | SphereAt
    light: AbstractLight = Directional((0.0, 0.0, 1.0))
    camera: AbstractCamera = Orthographic()
    light_colour: Vector = eqx.field(converter=_vector, default=(1.0, 1.0, 1.0))
    background: Vector = eqx.field(converter=_vector, default=(0.0, 0.0, 0.0))

    def __check_init__(self):
        _checks.whole_number(self.width, "Scene width")
        _checks.whole_number(self.height, "Scene height")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be at least 1x1, got "
                             f"{self.width}x{self.height}")
        _checks.non_negative(self.light_colour, "Scene light_colour")
        _checks.finite(self.background, "Scene background")
        pinhole = isinstance(self.camera, Pinhole)
        if pinhole and not isinstance(self.sphere, SphereAt):
            raise ValueError("a Pinhole camera needs its sphere as SphereAt((x, y, z)) "
                             "in eye space")
        if not pinhole and not isinstance(self.sphere, Sphere):
            raise ValueError(f"SphereAt is the sphere of a Pinhole camera; "
                             f"{type(self.camera).__name__} takes Sphere(cx, cy, r)")
        if isinstance(self.light, Point):
            centre = self.sphere.centre if pinhole else jnp.zeros(3)
            gap = _checks.concrete(self.light.position - centre)
            if gap is not None and not np.linalg.norm(np.asarray(gap, float)) > 1:
                raise ValueError(f"the Point light at "
                                 f"{_show(_checks.concrete(self.light.position))} "
                                 f"lies inside the sphere")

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
        inside, position, normal, view = self.camera.see(
            self.sphere, x, y, self.width, self.height)
        falloff = None
        if isinstance(self.light, Point):
            falloff = self.light.attenuation(position, self.sphere_centre())
        return Surface(normal, self.light.direction(position), view, inside, falloff)

    def sphere_centre(self) -> Vector:
        """The sphere's centre in the frame of `Point` positions: the origin for the
        cameras on its axis, `SphereAt.centre` for the pinhole."""
        if isinstance(self.camera, Pinhole):
            return self.sphere.centre
        return jnp.zeros(3)

    def pixel_surface(self, supersample: int = 1) -> Surface:
        """`surface` at every sub-sample of the image, shape `(height*K, width*K)`."""
        return self.surface(*self.sample_points(supersample))

    def check_image(self, image, batched: bool = False) -> None:
        """A `ValueError` unless `image` is `(height, width, 3)` for this scene (with
        `batched`, a stack `(batch, height, width, 3)`)."""
        expected = (self.height, self.width, 3)
        shape = tuple(image.shape[1:] if batched else image.shape)
        if shape != expected or (batched and len(image.shape) != 4):
            what = "(batch, height, width, 3)" if batched else "(height, width, 3)"
            raise ValueError(
                f"image shape {tuple(image.shape)} does not match the scene: "
                f"expected {what} with height, width = {self.height}, {self.width}")
