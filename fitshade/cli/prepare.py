"""One image made ready to fit: read, checked, its sphere, light and the pixels
left out.

NumPy only (JAX is not needed until the fit). Every problem is a `Failure` naming
the file, so that `fit` reports it in one line and goes on with the other files.
"""

import dataclasses
import functools
import math
import time

import numpy as np

from .. import _level
from .._fit.censoring import top_code
from ..detect import (
    DetectionError,
    estimate_light,
    find_sphere,
    find_sphere_centre,
    outline_circle,
    outline_depth,
    sphere_from_mask,
)
from ..detect.sphere import background_level
from ..disc import centre_distance
from ..images import ImageError, LoadedImage, read_image
from ..images.native_output import OUTPUT_LOCK
from .arguments import MIN_SIDE
from .errors import Failure, report
from .light_list import ImageLight
from .records import fmt
from .reduce import binned_sampling, reduced

MIN_RADIUS = 3.0
MIN_PIXELS = 20  # usable sphere pixels a fit needs
MIN_INSIDE_SHARE = 0.1  # of the sphere's area that must lie inside the image
AUTO_MARGIN = 1.5  # px left out inside a detected outline, for its uncertainty
_OTHER_SPHERE_GAP = 2.0  # px beyond a found outline where another object starts
_MAX_SPHERES = 16  # counted at most, for the note about them

@dataclasses.dataclass
class PreparedImage:
    """One image, read and checked, with its sphere, light and excluded pixels."""

    path: str
    loaded: LoadedImage  # binned by `factor` (see `reduce`)
    sphere: tuple  # (cx, cy, r), file pixels; the pinhole outline's bounding circle
    light: tuple  # unit (x, y, z): given, or the estimate the fit starts from
    exclude: np.ndarray  # (H, W) bool: clipped, partly covered, near a found outline
    clipped: int  # clipped pixels on the sphere
    seconds: float  # spent reading and preparing it
    centre: tuple | None = None  # the pinhole camera's sphere, eye space (radii)
    light_position: tuple | None = None  # a point light, as given
    factor: int = 1  # `loaded` holds the means of factor x factor pixels of the file
    supersample: tuple | None = None  # (K, known) for a binned image
    notes: tuple = ()  # one-line notes for stderr, said in input order
    mismatch: str | None = None  # how a given --sphere disagrees with the outline
    intensity: tuple | None = None  # (r, g, b) the image was divided by
    # A found outline's standard errors (σcx, σcy, σr), `loaded`'s pixels.
    sphere_stderr: tuple | None = None

    @property
    def fit_sphere(self) -> tuple:
        """The sphere in `loaded`'s pixels."""
        return tuple(value / self.factor for value in self.sphere)

    @property
    def nbytes(self) -> int:
        return self.loaded.linear.nbytes + self.exclude.nbytes


def prepare_image(path, args, light: ImageLight | None = None) -> PreparedImage:
    """Read `path` and make it ready to fit with the options in `args`, and with
    `light`, the image's own (`--lights` and the like) where given.

    **Raises:**

    `Failure` naming the file for an unreadable or unsuitable image, one too
    large for `--max-pixels`, or one that does not fit in memory.
    """
    started = time.perf_counter()
    try:
        prepared = _prepare(path, args, light or ImageLight())
    except MemoryError:
        raise Failure(path, "out of memory while reading it") from None
    prepared.seconds = time.perf_counter() - started
    return prepared


def _read(path, args) -> LoadedImage:
    """The image, its size checked from the file's header before decoding."""
    try:
        return read_image(path, args.colorspace, max_pixels=args.max_pixels)
    except ImageError as exc:
        raise Failure("", str(exc)) from None


def _prepare(path, args, own: ImageLight) -> PreparedImage:
    full = loaded = _read(path, args)
    height, width = loaded.shape
    if min(width, height) < MIN_SIDE:
        raise Failure(path, f"image is too small to hold a sphere ({width}x{height})")
    if float(loaded.linear.max()) <= 0:
        raise Failure(path, "image is all black")
    if np.all(loaded.clipped):
        raise Failure(path, "image is all white (every pixel is saturated)")
    mask = getattr(args, "mask_pixels", None)
    if mask is not None and mask.shape != (height, width):
        raise Failure(path, f"the image is {width}x{height} but --mask "
                      f"{args.mask} is {mask.shape[1]}x{mask.shape[0]}")
    if args.fov is None and args.sphere != "auto":
        _check_inside(path, args.sphere, width, height)
    # The pinhole camera's geometry is fitted at the file's own pixels.
    requested = 1 if args.fov is not None else getattr(args, "bin", 1)
    loaded, factor = reduced(loaded, args.sphere, requested)
    if own.intensity is not None:
        loaded = per_unit_light(path, loaded, own.intensity)
    height, width = loaded.shape
    if mask is not None and factor > 1:
        mask = binned_mask(mask, factor)
    image = loaded.linear
    notes: list[str] = []  # said on stderr when the image's record comes out
    # The detectors see the image at a standard level (as the fit does): an
    # OpenEXR in absolute units, or scaled by 1e-20, has the same outline.
    level = _level.factors(image, batched=False)
    if level is not None:
        image = image * level[0]
    # Clipped pixels that the fit finds itself (a channel at 1.0, the image's top)
    # it censors; the others (a binned pixel partly clipped, a float image's
    # `saturation`) are left out.
    censored = top_code(loaded.linear)
    exclude = loaded.clipped.copy() if censored is None else loaded.clipped & ~censored
    if loaded.coverage is not None:
        exclude |= loaded.coverage < 1
    if mask is not None:
        # The mask's own edge pixels may be partly background.
        exclude |= ~eroded(mask)
    centre, sphere_stderr = None, None
    if args.fov is not None:
        centre, sphere, depth = _pinhole_sphere(path, image, loaded, args, mask)
    elif args.sphere == "auto" and mask is not None:
        sphere = _mask_sphere(path, mask, None)
    elif args.sphere == "auto":
        sphere, sphere_stderr = locate_sphere(path, image, loaded.coverage, factor,
                                              notes)
    else:
        sphere = tuple(value / factor for value in args.sphere)
    if args.fov is None:
        depth = sphere[2] - _centre_distance(height, width, tuple(sphere))
        _check_share(path, np.count_nonzero(depth > 0), sphere[2], width, height,
                     factor)
    if args.sphere == "auto":
        # The detected outline is good to a few tenths of a pixel; stay clear of it.
        exclude |= depth < AUTO_MARGIN
    on_sphere = depth > 1
    usable = int(np.count_nonzero(on_sphere & ~(exclude | loaded.clipped)))
    clipped = int(np.count_nonzero(on_sphere & loaded.clipped))
    if usable < MIN_PIXELS:
        why = f", {clipped} of them clipped" if clipped else ""
        raise Failure(path, f"too few usable pixels on the sphere ({usable}{why})")
    position = own.position or args.light_position
    if args.light == "auto":
        try:
            light = estimate_light(image, sphere if centre is None else centre,
                                   clipped=loaded.clipped, fov=args.fov)
        except DetectionError as exc:
            raise Failure(path, str(exc)) from None
    elif position is not None:
        light = _towards(path, position, centre)
    else:
        direction = own.direction or args.light
        norm = math.sqrt(sum(c * c for c in direction))
        light = tuple(c / norm for c in direction)
    if args.fov is None and args.sphere != "auto":
        full_sphere = tuple(args.sphere)
    else:
        full_sphere = tuple(value * factor for value in sphere)
    supersample = None if factor == 1 else binned_sampling(
        full, full_sphere, factor, args.supersample)
    mismatch = None
    if args.fov is None and args.sphere != "auto" and args.light == "auto":
        mismatch = outline_mismatch(image, loaded.coverage, sphere, factor)
        if mismatch is not None:
            notes.append(f"{path}: {mismatch}; not converged")
    return PreparedImage(path, loaded, full_sphere, light, exclude, clipped, 0.0,
                         centre, position, factor, supersample,
                         tuple(notes), mismatch, own.intensity, sphere_stderr)


def per_unit_light(path, loaded: LoadedImage, intensity) -> LoadedImage:
    """`loaded` with its linear values divided by its light's `intensity`
    `(r, g, b)`, so that the fitted colours are per unit light; a value that
    float32 cannot hold after the division is an error naming the file."""
    linear = loaded.linear / np.asarray(intensity, np.float32)
    if min(intensity) < 1 and not np.all(np.isfinite(linear[~loaded.clipped])):
        raise Failure(path, f"divided by its light intensity {fmt(intensity, 3)} "
                      "its values overflow float32")
    return dataclasses.replace(loaded, linear=linear)


# How far a given sphere may lie from the outline found in the image (px, or a
# share of the radius) before the fit is not converged.
OUTLINE_TOLERANCE_PX = 1.5
OUTLINE_TOLERANCE_SHARE = 0.02


def outline_mismatch(image, coverage, sphere, factor=1) -> str | None:
    """How the given `sphere` (cx, cy, r in `image`'s pixels, which are the means
    of `factor` x `factor` of the file's) disagrees with the outline that
    `find_sphere` sees, or None when they agree or no outline is found.

    With the light fitted too, a sphere drawn too small or too large is partly
    absorbed by the light's direction, and the fit can converge on a wrong
    `alpha`; the silhouette tells the sphere independently of the shading.
    """
    try:
        found = find_sphere(image, coverage=coverage)
    except Exception:  # noqa: BLE001 - no outline to compare with: no verdict
        return None
    tolerance = max(OUTLINE_TOLERANCE_PX / factor,
                    OUTLINE_TOLERANCE_SHARE * sphere[2])
    if max(abs(a - b) for a, b in zip(found, sphere)) <= tolerance:
        return None
    given = fmt([v * factor for v in sphere], 1)
    seen = fmt([v * factor for v in found], 1)
    return (f"--sphere {given} disagrees with the outline in the image ({seen}) "
            f"by more than {tolerance * factor:.1f} px")


@functools.lru_cache(maxsize=4)
def _centre_distance(height, width, sphere) -> np.ndarray:
    """`centre_distance`, kept for a given sphere: every image of a batch has it
    (read-only, as it is shared)."""
    distance = centre_distance(height, width, sphere)
    distance.flags.writeable = False
    return distance


def _pinhole_sphere(path, image, loaded, args, mask=None):
    """`(centre, bounding circle, depth)` of the pinhole camera's sphere: given,
    found in the image or from `mask`, with enough of it inside the image;
    `depth` (H, W) is how far (px) each pixel centre lies inside the outline."""
    height, width = loaded.shape
    if args.sphere == "auto" and mask is not None:
        centre = _mask_sphere(path, mask, args.fov)
    elif args.sphere == "auto":
        try:
            centre = find_sphere_centre(image, args.fov, coverage=loaded.coverage)
        except DetectionError as exc:
            raise Failure(path, str(exc)) from None
    else:
        centre = tuple(args.sphere_centre)
    depth = outline_depth(height, width, args.fov, centre)
    if not np.any(depth > 0):
        raise Failure(path, f"--sphere-centre {fmt(centre, 3)} lies outside the "
                      f"{width}x{height} image (fov {args.fov:g} deg)")
    circle = outline_circle(height, width, args.fov, centre)
    _check_share(path, np.count_nonzero(depth > 0), circle[2], width, height)
    return centre, circle, depth


def _check_share(path, inside, radius, width, height, factor=1):
    """A `Failure` when less than `MIN_INSIDE_SHARE` of a sphere of `radius` px
    (its outline's bounding circle for the pinhole camera) lies inside the image:
    `inside` of its pixels do."""
    share = inside / (math.pi * radius * radius)
    if share < MIN_INSIDE_SHARE:
        raise Failure(path, f"too little of the sphere lies inside the "
                      f"{width * factor}x{height * factor} image ({100 * share:.0f} % "
                      f"of it; at least {100 * MIN_INSIDE_SHARE:.0f} % needed)")


def _mask_sphere(path, mask, fov):
    """The sphere of `--mask`: its circle, or with `fov` its eye-space centre."""
    try:
        return sphere_from_mask(mask, fov=fov)
    except DetectionError as exc:
        raise Failure(path, f"--mask: {exc}") from None


def read_mask(path, max_pixels) -> np.ndarray:
    """The `--mask` file as an `(H, W)` bool array: true where any channel is
    non-zero (any bit depth, grey or colour).

    **Raises:**

    `Failure` naming `--mask` for a file that cannot be read.
    """
    try:
        loaded = read_image(path, "linear", max_pixels=max_pixels)
    except ImageError as exc:
        raise Failure("--mask", str(exc)) from None
    return np.any(loaded.linear > 0, axis=-1)


def binned_mask(mask, k) -> np.ndarray:
    """The mask of the image binned by `k` (`reduce.bin_image`): a binned pixel is
    on the sphere where all of its pixels are."""
    height, width = (side // k for side in mask.shape)
    blocks = mask[:height * k, :width * k].reshape(height, k, width, k)
    return blocks.all(axis=(1, 3))


def eroded(mask) -> np.ndarray:
    """`mask` less its pixels next to (4-neighbours) a pixel outside it; the
    image's frame is not outside."""
    inner = mask.copy()
    inner[1:] &= mask[:-1]
    inner[:-1] &= mask[1:]
    inner[:, 1:] &= mask[:, :-1]
    inner[:, :-1] &= mask[:, 1:]
    return inner


def _towards(path, position, centre) -> tuple:
    """The unit direction from the sphere's centre to a point light (relative to
    the sphere's centre without `centre`); a light inside the sphere is an error."""
    offset = np.asarray(position, float) - (0.0 if centre is None else
                                            np.asarray(centre, float))
    distance = float(np.linalg.norm(offset))
    if distance <= 1:
        where = "" if centre is None else f" found at {fmt(centre, 3)}"
        raise Failure(path, f"--light-position {fmt(position, 3)} lies inside the "
                      f"sphere{where}")
    return tuple(float(c) for c in offset / distance)


def locate_sphere(path, image, coverage, factor=1, notes=None):
    """The largest sphere in the image; a one-line note when there are others
    (which gives the sphere in the file's pixels: `image` holds the means of
    `factor` x `factor` of them), appended to `notes` (None: reported at once);
    with its standard errors `(σcx, σcy, σr)`."""
    try:
        sphere, stderr = find_sphere(image, coverage=coverage, with_stderr=True)
    except DetectionError as exc:
        raise Failure(path, str(exc)) from None
    others = count_other_spheres(image, coverage, sphere)
    if others:
        more = "+" if others + 1 >= _MAX_SPHERES else ""
        note = (f"{path}: {others + 1}{more} separate spheres in the image; fitting "
                f"the largest, {fmt([v * factor for v in sphere], 1)}")
        if notes is not None:
            notes.append(note)
        else:
            with OUTPUT_LOCK:  # images are prepared in threads (see `pipeline`)
                report(note)
    return sphere, stderr


def count_other_spheres(image, coverage, sphere) -> int:
    """How many more spheres `find_sphere` finds once `sphere` is painted over
    with the background (at most `_MAX_SPHERES - 1`).

    Only where something outside `sphere` stands out from the background, by the
    same measure as `find_sphere`'s (a level read off the image's border), is the
    search repeated, so that an image of one sphere costs one pass over it.
    """
    height, width = image.shape[:2]
    image = np.asarray(image, dtype=np.float64)
    background, sigma = background_level(image)
    silhouette = coverage is not None and np.any(coverage < 0.5)
    found = 0
    while found < _MAX_SPHERES - 1:
        outside = centre_distance(height, width, sphere) > sphere[2] + _OTHER_SPHERE_GAP
        if silhouette:
            stray = outside & (coverage >= 0.5)
        else:
            contrast = np.linalg.norm(image - background, axis=-1)
            threshold = max(6 * sigma, 1e-3 * float(contrast.max()), 1e-7)
            stray = outside & (contrast > threshold)
        if np.count_nonzero(stray) < MIN_PIXELS:
            return found
        image = np.where(outside[..., None], image, background)
        if silhouette:
            coverage = np.where(outside, coverage, 0)
        try:
            sphere = find_sphere(image, coverage=coverage if silhouette else None)
        except DetectionError:
            return found
        found += 1
    return found


def _check_inside(path, sphere, width, height):
    cx, cy, r = sphere
    if r < MIN_RADIUS:
        raise Failure(path, f"--sphere radius {r:g} is too small (at least "
                      f"{MIN_RADIUS:g} px)")
    if cx + r <= 0 or cy + r <= 0 or cx - r >= width or cy - r >= height:
        raise Failure(path, f"--sphere {fmt(sphere, 1)} lies outside the "
                      f"{width}x{height} image")
