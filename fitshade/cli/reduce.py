"""Photo-sized images fitted on binned pixels: the mean of each `k×k` block.

Binning is exact in the fit's model when the fit samples each binned pixel as the
original pixels were sampled: a point-sampled image binned by `k` is a `k×k` box of
samples at the original pixel centres, and an image whose pixels are means of
`K×K` samples binned by `k` is `K·k` samples per side, at the same positions as
the fit's own `K·k` grid (sample `m` of a side at `(m + 0.5)/(K·k)` of the binned
pixel). So only the cost changes, not the answer: a sphere of a thousand pixels'
radius holds millions of pixels, far more than `alpha` needs, and its fit would
take a minute and gigabytes. `k` is chosen so that the binned sphere keeps a
radius of at least `MIN_BINNED_RADIUS` pixels. Samples per side are capped at
`MOST_SAMPLES_PER_SIDE`; a capped sampling is an approximation, so the fit is
told that it is assumed, not known, and its own check (does `alpha` move under
another sampling?) decides whether it is converged.

Detection never reads the full-resolution image as a whole: the sphere is found on
a binned copy, and the pixel sampling on a crop of the full-resolution outline.
"""

import math

import numpy as np

from ..detect import DetectionError, estimate_supersample, find_sphere
from ..images import LoadedImage

MIN_BINNED_RADIUS = 200.0  # px: enough pixels for alpha and the sampling check
MOST_SAMPLES_PER_SIDE = 3  # the fit's cost grows as the square of this
_DETECTION_SIDE = 500  # px: the shorter side of the copy the sphere is first found on
_CROP_MARGIN = 16  # px around the outline arc that the sampling is read from
_DEFAULT_SAMPLES = 2  # the sampling of an outline that does not tell


def reduced(loaded: LoadedImage, sphere, requested) -> tuple[LoadedImage, int]:
    """`(image, k)`: `loaded` binned by `k`, where `k` is 1 (`loaded` itself)
    unless the sphere's radius is at least twice `MIN_BINNED_RADIUS`;
    `requested` (`--bin`) is `"auto"` or a given `k`.

    `sphere` is `(cx, cy, r)` in the file's pixels, or `"auto"`: then it is first
    found on a binned copy of the image, well enough to choose `k`.
    """
    if requested != "auto":
        k = int(requested)
        return (loaded if k == 1 else bin_image(loaded, k)), k
    copy, coarse = loaded, 1
    if sphere == "auto":
        height, width = loaded.shape
        if min(height, width) < 2 * MIN_BINNED_RADIUS:
            return loaded, 1  # too small to hold a sphere worth binning
        coarse = max(1, min(height, width) // _DETECTION_SIDE)
        copy = loaded if coarse == 1 else bin_image(loaded, coarse)
        try:
            radius = find_sphere(copy.linear, coverage=copy.coverage)[2] * coarse
        except DetectionError:
            return loaded, 1  # reported when the sphere is looked for in earnest
    else:
        radius = float(sphere[2])
    k = max(1, math.floor(radius / MIN_BINNED_RADIUS))
    if k == coarse:
        return copy, k
    return (loaded if k == 1 else bin_image(loaded, k)), k


def bin_image(loaded: LoadedImage, k: int) -> LoadedImage:
    """The image with each `k×k` block of pixels replaced by its mean (its last
    rows and columns dropped where the size is not a multiple of `k`). A binned
    pixel is clipped where any of its pixels is; coverage is averaged."""
    height, width = (side // k for side in loaded.shape)

    def blocks(array):
        return array[:height * k, :width * k].reshape(height, k, width, k,
                                                      *array.shape[2:])

    # Summed along a block's rows first, then across: float32 throughout, no
    # full-frame copy (the reshape is a view).
    linear = blocks(loaded.linear).sum(axis=1, dtype=np.float32).sum(
        axis=2, dtype=np.float32) * np.float32(1 / (k * k))
    clipped = blocks(loaded.clipped).any(axis=(1, 3))
    coverage = None
    if loaded.coverage is not None:
        coverage = blocks(loaded.coverage).mean(axis=(1, 3), dtype=np.float32)
    return LoadedImage(linear=np.ascontiguousarray(linear), clipped=clipped,
                       coverage=coverage, bits=loaded.bits,
                       colorspace=loaded.colorspace, path=loaded.path)


def binned_sampling(full: LoadedImage, sphere, k: int, requested
                    ) -> tuple[int, bool]:
    """`(K, known)`: the samples per side to fit the `k`-binned image with, and
    whether that sampling is exact (else it is capped, or the file's own sampling
    could not be read, and the fit checks that `alpha` does not hang on it).

    `requested` is `--supersample`: the file's `K` or `"auto"`, read off the
    full-resolution outline of `sphere` (the file's pixels).
    """
    if requested == "auto":
        per_side, known = _file_sampling(full, sphere)
    else:
        per_side, known = int(requested), True
    samples = k * per_side
    if samples > MOST_SAMPLES_PER_SIDE:
        return MOST_SAMPLES_PER_SIDE, False
    return samples, known


def _file_sampling(full: LoadedImage, sphere) -> tuple[int, bool]:
    """The file's pixel sampling, from a crop around the left and then the right
    quarter of the outline (the whole image would be read as float64)."""
    cx, cy, r = (float(value) for value in sphere)
    height, width = full.shape
    reach = r * math.sqrt(0.5)  # the arc within 45 degrees of the horizontal
    top = max(0, int(cy - reach) - _CROP_MARGIN)
    bottom = min(height, int(cy + reach) + _CROP_MARGIN)
    for left, right in ((int(cx - r) - _CROP_MARGIN, int(cx - reach) + _CROP_MARGIN),
                        (int(cx + reach) - _CROP_MARGIN, int(cx + r) + _CROP_MARGIN)):
        left, right = max(0, left), min(width, right)
        if right - left < 2 * _CROP_MARGIN or bottom - top < 2 * _CROP_MARGIN:
            continue
        coverage = None if full.coverage is None else full.coverage[
            top:bottom, left:right]
        try:
            per_side, known = estimate_supersample(
                full.linear[top:bottom, left:right], (cx - left, cy - top, r),
                coverage=coverage)
        except DetectionError:
            continue
        if known:
            return per_side, True
    return _DEFAULT_SAMPLES, False


def fit_binned(prepared, scene, model, *, blur, solver, free, max_steps):
    """`fitshade.fit` of a binned image with its sampling `prepared.supersample`,
    `(K, known)`: a capped sampling is an assumption (not known), so that the fit
    asks whether alpha hangs on it. `blur` is `--blur`."""
    import fitshade as fs

    return fs.fit(prepared.loaded.linear, scene, model, solver=solver, free=free,
                  exclude=prepared.exclude, max_steps=max_steps,
                  response=binned_response(prepared, scene, blur))


def binned_response(prepared, scene, blur):
    """The binned pixel's response: `prepared.supersample`'s `(K, known)` and the
    blur `--blur` (`blur`, file pixels) in binned pixels. Binning `k×k` pixels of
    `box(1) ⊛ Gaussian(σ)` is `box(1) ⊛ Gaussian(σ/k)` in binned pixels; `auto`
    reads the binned outline."""
    import fitshade as fs

    from ..response import found_blur

    per_side, known = prepared.supersample
    if blur == "auto":
        sigma, stderr = found_blur(prepared.loaded.linear, scene)
    else:
        sigma, stderr = float(blur) / prepared.factor, 0.0
    return fs.PixelResponse(per_side, known=bool(known), blur=sigma,
                            blur_stderr=stderr)


def describe_binning(prepared, record) -> dict:
    """The record's fields for a binned fit: `binned`, the factor `k` (`pixels`
    and `clipped` count binned pixels, `supersample` the binned pixel's
    sampling; `sphere` stays in the file's pixels)."""
    return {"binned": prepared.factor}
