"""The base of every specular lobe, and the half vector."""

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


def blinn_gap(normal: Directions, light: Directions, view: Directions) -> Array:
    """`1 − N·H` (`H` the half vector), computed without cancellation; 1 where
    `L = −V` (no half vector: the lobe is 0 there)."""
    h = halfway(light, view)
    difference = normal - h
    # 1 − N·H = |N − H|²/2 for unit H; a zero H (L = −V) has N·H = 0.
    return jnp.where(dot(h, h) > 0.5, dot(difference, difference) / 2, 1)


def halfway(light: Directions, view: Directions) -> Directions:
    """`H = (L + V)/|L + V|`, one vector when both are uniforms; 0 where `L = −V`."""
    return normalise(normalise(jnp.asarray(light)) + normalise(jnp.asarray(view)))
