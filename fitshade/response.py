"""How a camera or renderer turned radiance into pixels, as one public value.

A pixel is the mean of `K×K` point samples over its area (`K = 1`: point sampled,
as a render without anti-aliasing has them). `PixelResponse(k, known)` says which
`K` a fit models and whether that is *known* (given by the caller, or found from
the image) rather than assumed: a fit whose `alpha` would move under another
sampling is `converged` only when the sampling is known.

`pixel_response(image, scene)` finds the response from the sphere's outline
(`fitshade.detect.estimate_supersample`).
"""

import dataclasses

import numpy as np

from . import _level
from .scene import Pinhole, Scene

# The largest K of the K×K sampling a fit models: the fit's cost and memory grow
# as K² (a 64×64 image at K = 64 would hold 17 million samples per channel and
# basis); the command line takes the same bound.
MAX_SUPERSAMPLE = 8
_SAMPLED_IMAGES = 8  # images of a stack whose outlines decide its pixel response
_UNREADABLE = 2  # the sampling fitted where no outline can be read (not known)


@dataclasses.dataclass(frozen=True)
class PixelResponse:
    """A pixel as the mean of `supersample × supersample` point samples.

    - `supersample`: `K`, a whole number from 1 to `MAX_SUPERSAMPLE`.
    - `known`: whether `K` is the image's (given, or found from its outline); when
      False it is an assumption, and a fit whose `alpha` would move under another
      sampling is not `converged`.
    """

    supersample: int = 1
    known: bool = True

    def __post_init__(self):
        k = self.supersample
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not (
                1 <= k <= MAX_SUPERSAMPLE):
            raise ValueError(f"supersample must be a whole number from 1 to "
                             f"{MAX_SUPERSAMPLE}, got {k!r}")
        if not isinstance(self.known, bool | np.bool_):
            raise TypeError(f"known must be True or False, got {self.known!r}")
        object.__setattr__(self, "supersample", int(k))
        object.__setattr__(self, "known", bool(self.known))

    def as_array(self) -> np.ndarray:
        """`[K, known]` as int32, the form a compiled fit takes it in (traced, so
        that known and assumed responses share one program)."""
        return np.array([self.supersample, self.known], np.int32)


ASSUMED = PixelResponse(1, known=False)
"""Pixel centres, as an assumption: the response of `fit(..., supersample=None)`."""


def pixel_response(image, scene: Scene, *, batched: bool = False) -> PixelResponse:
    """The pixel response read from the sphere's outline in `image` (or, with
    `batched`, from up to 8 images of a stack `(batch, height, width, 3)`, the
    most common answer, known only if all agree). Where no outline can be read
    it is 2×2 samples, not known."""
    from .detect import DetectionError, estimate_supersample

    s, fov = scene.sphere, None
    if isinstance(scene.camera, Pinhole):
        if scene.camera.principal is not None:
            raise ValueError("supersample='auto' reads the outline of a pinhole "
                             "camera centred on the image; give K for one with "
                             "another principal point")
        fov = float(scene.camera.fov)
        sphere = tuple(float(c) for c in np.asarray(s.centre))
    else:
        sphere = (float(s.cx), float(s.cy), float(s.radius))
    stack = np.asarray(image) if batched else np.asarray(image)[None]
    # The outline is read at the standard level, as the fit sees the image.
    level = _level.factors(stack, batched=True)
    if level is not None:
        stack = stack * level[:, None, None, None]
    picks = np.unique(np.linspace(0, stack.shape[0] - 1, _SAMPLED_IMAGES).astype(int))
    found = []
    for i in picks:
        try:
            found.append(estimate_supersample(stack[i], sphere, fov=fov))
        except DetectionError:
            found.append((_UNREADABLE, False))
    ks = [k for k, _ in found]
    k = max(set(ks), key=ks.count)
    known = all(known for _, known in found) and len(set(ks)) == 1
    return PixelResponse(int(k), known=bool(known))


def resolve(supersample, response, image, scene: Scene, batched: bool
            ) -> PixelResponse:
    """The response a fit models, from `fit`'s `supersample` and `response`
    arguments (at most one of them given)."""
    if response is not None:
        if supersample is not None:
            raise ValueError("give supersample= or response=, not both")
        if response == "auto":
            return pixel_response(image, scene, batched=batched)
        if not isinstance(response, PixelResponse):
            raise TypeError(f"response must be a PixelResponse or 'auto', got "
                            f"{response!r}")
        return response
    if supersample is None:
        return ASSUMED
    if isinstance(supersample, str):
        if supersample != "auto":
            raise ValueError(f"supersample must be a positive integer or 'auto', "
                             f"got {supersample!r}")
        return pixel_response(image, scene, batched=batched)
    return PixelResponse(supersample, known=True)
