"""The specular lobes: the two classic ones, Phong (`R·V`) and Blinn (`N·H`), and
the microfacet lobes of `fitshade.microfacet` (GGX, Beckmann)."""

from ._lobes import AbstractSpecular, blinn_gap, halfway
from ._vectors import dot
from .microfacet import GGX, AbstractMicrofacet, Beckmann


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
        return blinn_gap(normal, light, view)


__all__ = ["AbstractMicrofacet", "AbstractSpecular", "Beckmann", "Blinn", "GGX",
           "Phong", "halfway", "is_microfacet", "model_named"]

MODELS = {"phong": Phong(), "blinn": Blinn()}
MODEL_NAMES = ("phong", "blinn", "ggx", "beckmann")


def model_named(name: str, **options) -> AbstractSpecular:
    """The model for `"phong"`, `"blinn"`, `"ggx"` or `"beckmann"`, the microfacet
    lobes with `options` (`fresnel`, `ior`, `diffuse`; see `AbstractMicrofacet`);
    ValueError for anything else."""
    if name in MODELS:
        if options:
            raise ValueError(f"{', '.join(options)} apply to ggx and beckmann, "
                             f"not {name}")
        return MODELS[name]
    if name in MODEL_NAMES:
        return GGX(**options) if name == "ggx" else Beckmann(**options)
    raise ValueError(
        f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")


def is_microfacet(model: AbstractSpecular) -> bool:
    """Whether `model` is a microfacet lobe, whose `alpha` is `1/roughness²`."""
    return isinstance(model, AbstractMicrofacet)
