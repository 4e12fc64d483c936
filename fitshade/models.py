"""The two classic specular lobes: Phong (`R·V`) and Blinn (`N·H`)."""

import abc

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array, Directions
from ._vectors import clamped_power, dot, normalise


class AbstractSpecular(eqx.Module):
    """A specular lobe `max(c, 0) ** alpha`, where the cosine `c` defines the model.

    Subclasses define `cosine`; the lobe, the `N·L > 0` condition and the safe power are
    shared, so every model has finite values and gradients everywhere.
    """

    name: eqx.AbstractClassVar[str]

    @abc.abstractmethod
    def cosine(self, normal: Directions, light: Directions, view: Directions) -> Array:
        """The lobe's cosine for unit `normal`, `light` and `view` (broadcasting)."""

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

        `max(cosine, 0) ** alpha` where `N·L > 0`, else 0.
        """
        light = normalise(jnp.asarray(light))
        view = normalise(jnp.asarray(view))
        lit = dot(normal, light) > 0
        lobe = clamped_power(self.cosine(normal, light, view), alpha)
        return jnp.where(lit, lobe, 0)


class Phong(AbstractSpecular):
    """Phong's lobe `max(R·V, 0) ** alpha` with the mirror direction `R = 2(L·N)N − L`."""

    name = "phong"

    def cosine(self, normal, light, view):
        # R·V expanded, so that no per-sample R vector is materialised.
        return 2 * dot(normal, light) * dot(normal, view) - dot(light, view)


class Blinn(AbstractSpecular):
    """Blinn's lobe `max(N·H, 0) ** alpha` with the halfway vector `H = (L+V)/|L+V|`.

    Where `L = −V` the halfway vector is undefined; it is taken as the zero vector there,
    so the lobe is 0 (a light exactly opposite the viewer lights no visible point).
    """

    name = "blinn"

    def cosine(self, normal, light, view):
        return dot(normal, halfway(light, view))


def halfway(light: Directions, view: Directions) -> Directions:
    """`H = (L + V)/|L + V|`, one vector when both are uniforms; 0 where `L = −V`."""
    return normalise(normalise(jnp.asarray(light)) + normalise(jnp.asarray(view)))


MODELS = {"phong": Phong(), "blinn": Blinn()}


def model_named(name: str) -> AbstractSpecular:
    """The model for `"phong"` or `"blinn"`; ValueError for anything else."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(
            f"unknown model {name!r}; choose one of {', '.join(MODELS)}"
        ) from None
