"""Array aliases used across fitshade's signatures."""

from jaxtyping import Array, ArrayLike, Bool, Float

Scalar = Float[Array, ""]
ScalarLike = Float[ArrayLike, ""]
Vector = Float[Array, "3"]
VectorLike = Float[ArrayLike, "3"]
# A direction per sample, or one shared by every sample (a "uniform").
Directions = Float[Array, "*samples 3"]
Image = Float[Array, "height width 3"]
Mask = Bool[Array, "*samples"]

__all__ = [
    "Array",
    "Directions",
    "Image",
    "Mask",
    "Scalar",
    "ScalarLike",
    "Vector",
    "VectorLike",
]
