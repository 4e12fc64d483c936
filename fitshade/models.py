"""The two classic specular lobes: Phong (`R·V`) and Blinn (`N·H`)."""

import abc

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array, Directions
from ._vectors import dot, lobe_from_gap, normalise


class AbstractSpecular(eqx.Module):
    """A specular lobe `max(c, 0) ** alpha`, where the cosine `c` defines the model.

    Subclasses define `gap`, which is `1 − c` computed without cancellation (as half a
    squared distance between unit vectors), so that the lobe keeps its precision near
    its peak even for `alpha` in the thousands. The lobe, the visibility conditions
    and the safe power are shared: every model has finite values and gradients
    everywhere.
    """

    name: eqx.AbstractClassVar[str]

    @abc.abstractmethod
    def gap(self, normal: Directions, light: Directions, view: Directions) -> Array:
        """`1 − cosine` for unit `normal`, `light` and `view` (broadcasting)."""

    def cosine(self, normal: Directions, light: Directions, view: Directions) -> Array:
        """The lobe's cosine (`R·V` or `N·H`) for unit vectors."""
        return 1 - self.gap(normal, light, view)

    def specular(
        self, normal: Directions, light: Directions, view: Directions, alpha: Array
    ) -> Array:
        """The specular factor (without `ks`) of each sample.

        **Arguments:**

        - `normal`: unit surface normals, shape `(..., 3)`.
        - `light`, `view`: directions from the surface towards the light and the viewer,
          any length (normalised here); `(3,)` for a uniform or `(..., 3)`.
        - `alpha`: the shininess exponent, `> 0`.

        **Returns:**

        `max(cosine, 0) ** alpha` where `N·L > 0` and `N·V > 0`, else 0: an unlit
        point, or one facing away from the viewer, shows no highlight. (Every point a
        camera sees has `N·V > 0`, so renders are unaffected by the second condition.)
        """
        light = normalise(jnp.asarray(light))
        view = normalise(jnp.asarray(view))
        seen = (dot(normal, light) > 0) & (dot(normal, view) > 0)
        lobe = lobe_from_gap(self.gap(normal, light, view), alpha)
        return jnp.where(seen, lobe, 0)


class Phong(AbstractSpecular):
    """Phong's lobe `max(R·V, 0) ** alpha`, mirror direction `R = 2(L·N)N − L`."""

    name = "phong"

    def gap(self, normal, light, view):
        mirror = 2 * dot(normal, light)[..., None] * normal - light
        difference = mirror - view
        # 1 − R·V = |R − V|²/2 for unit R and V.
        return dot(difference, difference) / 2


class Blinn(AbstractSpecular):
    """Blinn's lobe `max(N·H, 0) ** alpha` with the halfway vector `H = (L+V)/|L+V|`.

    Where `L = −V` the halfway vector is undefined; it is taken as the zero vector
    there, so the lobe is 0 (a light exactly opposite the viewer lights no visible
    point).
    """

    name = "blinn"

    def gap(self, normal, light, view):
        h = halfway(light, view)
        difference = normal - h
        # 1 − N·H = |N − H|²/2 for unit H; a zero H (L = −V) has N·H = 0.
        return jnp.where(dot(h, h) > 0.5, dot(difference, difference) / 2, 1)


def halfway(light: Directions, view: Directions) -> Directions:
    """`H = (L + V)/|L + V|`, one vector when both are uniforms; 0 where `L = −V`."""
    return normalise(normalise(jnp.asarray(light)) + normalise(jnp.asarray(view)))


MODELS = {"phong": Phong(), "blinn": Blinn()}
MODEL_NAMES = ("phong", "blinn", "ggx", "beckmann")


def model_named(name: str) -> AbstractSpecular:
    """The model for `"phong"`, `"blinn"`, `"ggx"` or `"beckmann"` (the microfacet
    lobes with their defaults); ValueError for anything else."""
    if name in MODELS:
        return MODELS[name]
    if name in MODEL_NAMES:
        from . import microfacet

        return microfacet.GGX() if name == "ggx" else microfacet.Beckmann()
    raise ValueError(
        f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")


def is_microfacet(model: AbstractSpecular) -> bool:
    """Whether `model` is a microfacet lobe, whose `alpha` is `1/roughness²`."""
    return model.name in ("ggx", "beckmann")
