"""Matching one model's exponent to another's: "Phong alpha = 20 is Blinn alpha = ?".

The match is a least-squares fit of the target lobe (with a free grey scale) to the
source lobe alone, over the visible sphere, for one light direction: the same `fit`
that recovers materials from images.
"""

import functools
import math

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array
from .fitting import Free, fit
from .models import AbstractSpecular, Blinn, Phong, is_microfacet
from .rendering import Material, render
from .response import PixelResponse
from .scene import Directional, Scene, Sphere

_LOBE_ONLY = Free(specular="grey", diffuse="zero", ambient="zero")


class Equivalence(eqx.Module):
    """The best-matching exponent of the target model.

    - `alpha`: the target exponent.
    - `scale`: the target's `ks` relative to the source's (its brightness match).
    - `rms`: root-mean-square mismatch of the two lobes, for a source peak of 1.
    - `converged`: whether the fit converged (see `FitResult.converged`).
    """

    alpha: Array
    scale: Array
    rms: Array
    converged: Array


def light_at(angle_degrees: float) -> Directional:
    """A directional light `angle_degrees` from the viewer, in the x–z plane."""
    theta = math.radians(angle_degrees)
    return Directional((math.sin(theta), 0.0, math.cos(theta)))


def matching_scene(angle_degrees: float = 0.0, size: int = 256) -> Scene:
    """A centred sphere filling most of a square image, lit `angle_degrees` off axis."""
    sphere = Sphere(size / 2, size / 2, 0.45 * size)
    return Scene(size, size, sphere, light=light_at(angle_degrees))


def equivalent_alpha(
    alpha,
    scene: Scene | None = None,
    source: AbstractSpecular = Phong(),
    target: AbstractSpecular = Blinn(),
) -> Equivalence:
    """The `target` exponent whose lobe best matches `source`'s at `alpha`.

    **Arguments:**

    - `alpha`: the source exponent.
    - `scene`: the sphere and light to match over; default `matching_scene(0)`, the
      light behind the viewer.
    - `source`, `target`: the models (default Phong to Blinn).

    **Returns:**

    An `Equivalence`. For Phong to Blinn the exponent ratio approaches `4·cos(θ/2)`
    from above as `alpha` grows (θ the angle between light and viewer).
    """
    scene = matching_scene() if scene is None else scene
    image = render(scene, Material(alpha, specular=1.0), source)
    options = {}
    if is_microfacet(source) or is_microfacet(target):
        # A microfacet lobe's peak is not 1: the source scaled to a peak of 1, so
        # that `rms` is for that peak. Both images are point-sampled (a known
        # sampling): a lobe's misfit to another's shape must not read as the
        # fit depending on the sampling.
        image = image / jnp.max(image)
        options["response"] = PixelResponse(1, known=True)
        options["solver"] = _matching_solver()
    # A lobe matched to another on purpose: its misfit is the question, not noise.
    result = fit(image, scene, target, free=_LOBE_ONLY, uncertainty="white",
                 **options)
    return Equivalence(
        result.material.alpha,
        result.material.specular[0],
        result.rms,
        result.converged,
    )


@functools.cache
def _matching_solver():
    """The default solver with `atol = rtol`: a lobe fitted to another's shape
    stops at a misfit, where float32's rounding of the loss can keep
    `atol = 1e-5` from ever being met (one object, so that matches share their
    compilation)."""
    import lineax as lx

    from .solvers import TolerantDogleg

    return TolerantDogleg(rtol=3e-4, atol=3e-4, linear_solver=lx.Normal(lx.Cholesky()))


def folklore_ratio() -> float:
    """The folklore rule: Blinn's exponent is four times Phong's."""
    return 4.0


def half_angle_ratio(angle_degrees) -> Array:
    """`4·cos(θ/2)`: the large-exponent limit of the Blinn/Phong exponent ratio."""
    return 4 * jnp.cos(jnp.deg2rad(jnp.asarray(angle_degrees, float)) / 2)
