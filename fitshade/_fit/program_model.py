"""The model as compiled programs take it.

A program is compiled per model *structure*, not per model: Phong and Blinn become
one `Classic` lobe, GGX and Beckmann (of one Fresnel and diffuse term) one
`Microfacet` lobe, each choosing by a traced flag, so that fits of either model on
one image shape run one compiled program (`select`'s candidates, `--model auto`,
a Blinn-for-Phong fit after a Phong one). A rough diffuse term's roughness travels
as its traced table (`Geometry.transmittance`), so the refits at each new
roughness reuse one program too. Programs take the result as an ordinary (traced)
argument: its static fields key the compilation, its arrays do not.
"""

import functools

import jax
import numpy as np
from jaxtyping import Bool

from .._custom_types import Array
from .._lobes import AbstractSpecular
from ..microfacet import GGX, AbstractMicrofacet, Beckmann
from ..models import Blinn, Phong


class Classic(AbstractSpecular):
    """Phong's lobe where `blinn` is False, Blinn's where it is True (only the
    chosen one's gap is computed)."""

    blinn: Bool[Array, ""]
    name = "classic"

    def gap(self, normal, light, view):
        return jax.lax.cond(self.blinn, Blinn().gap, Phong().gap, normal, light,
                            view)


class Microfacet(AbstractMicrofacet):
    """GGX's lobe where `beckmann` is False, Beckmann's where it is True, with the
    Fresnel and diffuse term of `AbstractMicrofacet`'s fields (its
    `diffuse_roughness` None: the table is traced)."""

    beckmann: Bool[Array, ""] | None = None
    name = "microfacet"

    def samples(self, alpha, log_cosine, log_weight, shape):
        return microfacet_samples(self.beckmann, alpha, log_cosine, log_weight, shape)


def microfacet_samples(beckmann, alpha, log_cosine, log_weight, shape) -> Array:
    """`AbstractMicrofacet.samples` of Beckmann's lobe where the traced `beckmann`
    is True, else GGX's (only the chosen one is computed)."""
    return jax.lax.cond(beckmann, Beckmann().samples, GGX().samples, alpha,
                        log_cosine, log_weight, shape)


def beckmann_flag(model: AbstractMicrofacet):
    """A microfacet model's `Microfacet.beckmann` flag."""
    if isinstance(model, Microfacet):
        return model.beckmann
    return np.asarray(isinstance(model, Beckmann))


@functools.cache
def _classic(blinn: bool) -> "Classic":
    # One object per lobe: a fit makes no Module of its own for it.
    return Classic(np.asarray(blinn))


def program_model(model: AbstractSpecular) -> AbstractSpecular:
    """`model` as compiled programs take it (see the module's docstring)."""
    if isinstance(model, (Phong, Blinn)):
        return _classic(isinstance(model, Blinn))
    if isinstance(model, (GGX, Beckmann)):
        return Microfacet(fresnel=model.fresnel, ior=model.ior, diffuse=model.diffuse,
                          beckmann=beckmann_flag(model))
    return model
