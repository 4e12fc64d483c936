"""How a camera or renderer turned radiance into pixels, as one public value.

A pixel is the mean of `K×K` point samples over its area (`K = 1`: point sampled,
as a render without anti-aliasing has them), then blurred by a Gaussian
point-spread of `σ` pixels (a lens; 0 for renders). `PixelResponse(k, known,
blur, blur_stderr)` says which `K` and `σ` a fit models and whether they are
*known* (given by the caller, or found from the image) rather than assumed: a fit
whose `alpha` would move under another sampling is `converged` only when the
sampling is known, and a response found with an uncertain blur (`blur_stderr >
0`) is `converged` only if `alpha` holds across that uncertainty.

With `σ > 0` the pixel's response is `box(1 px) ⊛ Gaussian(σ)`, which is
separable: the fit models it by `n×n` equal-weight point samples at the 1-D
quantiles `(i + 0.5)/n` of that density (`PixelResponse.offsets`), each with its
own normal, view and light direction, and averages their radiance. Equal-weight
quantiles gather each tail into one point, so the model blurs a little less than
the lens and `alpha` comes out a few per cent low where the highlight is about as
narrow as the blur (2-3 % on a 52 px radius at `σ = 1.5`, `alpha = 100`); `n` is as
large as the sample budget allows from `σ = 0.5` on. Such samples
reach beyond the pixel, so a fit uses only the pixels whose footprint
(`PixelResponse.reach`) lies inside the outline.

`pixel_response(image, scene)` finds the response from the sphere's outline
(`fitshade.detect.estimate_supersample` and `estimate_response`).
"""

import dataclasses
import functools
import math

import numpy as np

from . import _level
from .scene import Pinhole, Scene

# The largest K of the K×K sampling a fit models: the fit's cost and memory grow
# as K² (a 64×64 image at K = 64 would hold 17 million samples per channel and
# basis); the command line takes the same bound.
MAX_SUPERSAMPLE = 8
# The largest blur σ (pixels) a fit or render models: beyond it a sphere loses
# more than 12σ pixels of its diameter to the footprint margin.
MAX_BLUR = 4.0
# Samples per side of a blurred response: at least K, more as σ grows (the
# density widens), at most this many (S = n² ≤ 64 samples per pixel).
MAX_PER_SIDE = 8
_SPREAD = 3.0  # the footprint reaches this many σ beyond the pixel's square
_SAMPLED_IMAGES = 8  # images of a stack whose outlines decide its pixel response
_UNREADABLE = 2  # the sampling fitted where no outline can be read (not known)
# `PixelResponse.as_array`'s mode: how the response is known.
ASSUMED_MODE, GIVEN_MODE, FOUND_MODE = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class PixelResponse:
    """A pixel as the mean of `supersample × supersample` point samples, blurred by
    a Gaussian of `blur` pixels.

    - `supersample`: `K`, a whole number from 1 to `MAX_SUPERSAMPLE`.
    - `known`: whether `K` (and the blur) are the image's (given, or found from
      its outline); when False they are an assumption, and a fit whose `alpha`
      would move under another sampling is not `converged`.
    - `blur`: `σ` of the Gaussian point-spread in pixels, from 0 (none: the
      pixel is its `K×K` samples) to `MAX_BLUR` (4).
    - `blur_stderr`: the standard error of a `blur` found from the image; 0 for
      a given one. With `known` and `blur_stderr > 0` the fit checks that
      `alpha` moves by less than its own standard error (or 1 %) when the blur
      is one standard error larger.
    """

    supersample: int = 1
    known: bool = True
    blur: float = 0.0
    blur_stderr: float = 0.0

    def __post_init__(self):
        k = self.supersample
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not (
                1 <= k <= MAX_SUPERSAMPLE):
            raise ValueError(f"supersample must be a whole number from 1 to "
                             f"{MAX_SUPERSAMPLE}, got {k!r}")
        if not isinstance(self.known, bool | np.bool_):
            raise TypeError(f"known must be True or False, got {self.known!r}")
        blur = _real(self.blur, "blur")
        if not 0 <= blur <= MAX_BLUR:
            raise ValueError(f"blur must be from 0 to {MAX_BLUR:g} pixels, got "
                             f"{self.blur!r}")
        stderr = _real(self.blur_stderr, "blur_stderr")
        if not stderr >= 0:
            raise ValueError(f"blur_stderr must be >= 0, got {self.blur_stderr!r}")
        object.__setattr__(self, "supersample", int(k))
        object.__setattr__(self, "known", bool(self.known))
        object.__setattr__(self, "blur", blur)
        object.__setattr__(self, "blur_stderr", stderr)

    @property
    def mode(self) -> int:
        """`GIVEN_MODE` (known, no uncertainty), `FOUND_MODE` (known, with a blur
        uncertainty) or `ASSUMED_MODE` (not known)."""
        if not self.known:
            return ASSUMED_MODE
        return FOUND_MODE if self.blur_stderr > 0 else GIVEN_MODE

    def per_side(self) -> int:
        """`n`, the samples per side: `K` without blur, else `max(K, ⌈4 + 8σ⌉)`
        up to `MAX_PER_SIDE` (reached from `σ = 0.5`)."""
        if self.blur == 0:
            return self.supersample
        return max(self.supersample, min(MAX_PER_SIDE, math.ceil(4 + 8 * self.blur)))

    def offsets(self) -> np.ndarray:
        """The `n` sample offsets per side, in pixels from the pixel's left (or
        top) edge, float64: `(arange(K) + 0.5)/K` without blur, else the
        quantiles `(i + 0.5)/n` of `box(1 px) ⊛ Gaussian(σ)` (some outside the
        pixel). A pixel's samples are every pair of them (x, y), of equal
        weight."""
        return _offsets(self.per_side(), self.blur).copy()

    def reach(self) -> float:
        """How far (pixels) the pixel's footprint reaches beyond its square: 0
        without blur, else `3σ`; a fit uses the pixels whose widened square lies
        inside the outline."""
        return _SPREAD * self.blur

    def other(self) -> "PixelResponse":
        """The response the fit compares with to see whether `alpha` hangs on the
        sampling: for a found blur, one standard error more blur; else another
        `K` (2×2 for pixel centres, else half as many samples per side)."""
        if self.mode == FOUND_MODE:
            return dataclasses.replace(
                self, blur=min(self.blur + self.blur_stderr, MAX_BLUR))
        k = self.supersample
        return dataclasses.replace(self, supersample=2 if k == 1 else k // 2)

    def as_array(self) -> np.ndarray:
        """`[K, mode, blur]` as float32, the form a compiled fit takes it in
        (traced, so that given, found and assumed responses share one program;
        `mode` is `ASSUMED_MODE`, `GIVEN_MODE` or `FOUND_MODE`)."""
        return np.array([self.supersample, self.mode, self.blur], np.float32)


def _real(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer
                                                  | np.floating):
        raise TypeError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def spread_cdf(x: np.ndarray, blur: float) -> np.ndarray:
    """The distribution function of `box(1 px) ⊛ Gaussian(blur)` at `x` (pixels
    from the pixel's left edge), float64: `σ·(G(x/σ) − G((x − 1)/σ))` with
    `G(z) = z·Φ(z) + φ(z)`, the integral of the normal distribution function;
    `clip(x, 0, 1)` without blur."""
    x = np.asarray(x, np.float64)
    if blur == 0:
        return np.clip(x, 0.0, 1.0)

    def integral(z):
        phi = np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
        return z * (0.5 * (1 + _erf(z / math.sqrt(2)))) + phi

    return blur * (integral(x / blur) - integral((x - 1) / blur))


_erf = np.vectorize(math.erf, otypes=[np.float64])


@functools.lru_cache(maxsize=64)
def _offsets(per_side: int, blur: float) -> np.ndarray:
    """The `per_side` quantiles `(i + 0.5)/n` of the pixel's footprint, found by
    bisection (the distribution function is increasing) in float64."""
    if blur == 0:
        return (np.arange(per_side) + 0.5) / per_side
    target = (np.arange(per_side) + 0.5) / per_side
    low = np.full(per_side, -10 * blur)
    high = np.full(per_side, 1 + 10 * blur)
    for _ in range(80):
        middle = 0.5 * (low + high)
        below = spread_cdf(middle, blur) < target
        low, high = np.where(below, middle, low), np.where(below, high, middle)
    offsets = 0.5 * (low + high)
    offsets.flags.writeable = False
    return offsets


ASSUMED = PixelResponse(1, known=False)
"""Pixel centres, as an assumption: the response of `fit(..., supersample=None)`."""


def pixel_response(image, scene: Scene, *, batched: bool = False) -> PixelResponse:
    """The pixel response read from the sphere's outline in `image` (or, with
    `batched`, a stack `(batch, height, width, 3)`).

    The sampling `K` comes from up to 8 images' outlines
    (`fitshade.detect.estimate_supersample`: the most common answer, known only
    if all agree; 2×2 samples, not known, where no outline can be read), the
    blur from up to 2 (`found_blur`). Where the outline shows a blur, `K` is the
    one that fits best together with it (`fitshade.detect.estimate_response`)
    and the response is known, its blur uncertain by `blur_stderr`."""
    from .detect import DetectionError, estimate_supersample

    stack, sphere, fov = _outlines(image, scene, batched)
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
    blurred = _read_blur(stack, sphere, fov)
    if blurred is None:
        return PixelResponse(int(k), known=bool(known))
    k, blur, blur_stderr = blurred
    return PixelResponse(k, known=True, blur=blur, blur_stderr=blur_stderr)


def found_blur(image, scene: Scene, *, batched: bool = False
               ) -> tuple[float, float]:
    """`(σ, its standard error)` in pixels: the blur of the sphere's outline in
    `image` (or, with `batched`, a stack's), read as `pixel_response` reads it;
    `(0.0, 0.0)` where the outline is sharp (σ under `SHARP`) or cannot be read."""
    stack, sphere, fov = _outlines(image, scene, batched)
    blurred = _read_blur(stack, sphere, fov)
    return (0.0, 0.0) if blurred is None else blurred[1:]


# A blur under this (px) is modelled as none: the outline's sampling `K` says what
# the pixel does (`fitshade.detect.estimate_response` reads it so too).
SHARP = 0.3
# The found blur's uncertainty is at least this share of it: a lens's point-spread
# is only roughly Gaussian, and the outline's fit leaves a bias of a few
# hundredths of a pixel.
BLUR_MODEL_ERROR = 0.1
_BLUR_IMAGES = 2  # images of a stack whose outlines decide its blur


def _outlines(image, scene: Scene, batched: bool):
    """`(stack at the standard level, the sphere as detection takes it, fov)`."""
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
    return stack, sphere, fov


def _read_blur(stack, sphere, fov) -> tuple[int, float, float] | None:
    """`(K, σ, σ's standard error)` of the outlines of up to `_BLUR_IMAGES` of
    `stack`, or None where none shows a blur of at least `SHARP` px. Several
    images: the median σ, uncertain by the largest error and their spread."""
    from .detect import DetectionError, estimate_response

    picks = np.unique(np.linspace(0, stack.shape[0] - 1, _BLUR_IMAGES).astype(int))
    readings = []
    for i in picks:
        try:
            r = estimate_response(stack[i], sphere, fov=fov)
        except DetectionError:
            continue
        if r.known and math.isfinite(r.blur_stderr) and r.blur >= SHARP:
            readings.append(r)
    if not readings:
        return None
    sigmas = np.array([min(r.blur, MAX_BLUR) for r in readings])
    blur = float(np.median(sigmas))
    spread = float(np.max(np.abs(sigmas - blur)))
    stderr = max(max(r.blur_stderr for r in readings), spread,
                 BLUR_MODEL_ERROR * blur)
    return int(min(readings[0].supersample, MAX_SUPERSAMPLE)), blur, float(stderr)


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
