"""What a photograph does to a render that `degrade` does not: a colour filter array
and its demosaicing, sensor saturation, exposure, shot and read noise, JPEG
compression, a light known only roughly, and a frame that cuts the sphere.

Everything is float64 NumPy (JPEG through imageio's codec), independent of
fitshade. Images are `(height, width, 3)` arrays; the functions that work on
radiance take *linear* values, `jpeg` takes sRGB-encoded ones.
"""

import io

import numpy as np

from .degrade import quantise

_CHANNELS = {"R": 0, "G": 1, "B": 2}
_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
# Bilinear demosaicing as normalised convolution: green has a neighbour on each
# side, red and blue on each side or diagonal.
_GREEN_KERNEL = np.array([[0.0, 1.0, 0.0], [1.0, 4.0, 1.0], [0.0, 1.0, 0.0]]) / 4
_RED_BLUE_KERNEL = np.array([[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]]) / 4


def _image(image, name="image") -> np.ndarray:
    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name} must have shape (height, width, 3), got "
                         f"{image.shape}")
    return image


def bayer_mosaic_demosaic(image: np.ndarray, pattern: str = "RGGB") -> np.ndarray:
    """Sample `image` through a Bayer colour filter array, then demosaic it
    bilinearly, as a simple camera pipeline does.

    The mosaic keeps one channel per pixel: `pattern` names the filters of the 2×2
    tile at the image's top-left corner in reading order (row 0 left, row 0 right,
    row 1 left, row 1 right), repeated over the image. Each channel's missing values
    are then the mean of its nearest known neighbours: for green the four edge
    neighbours, for red and blue the two or four nearest (edge or diagonal). This is
    written as a normalised convolution (the kernel's weights over the known sites
    only), so pixels at the border use the neighbours that exist and known sites
    keep their values. A flat colour therefore comes back exactly (to rounding), and
    a linear gradient exactly away from the border.

    **Arguments:**

    - `image`: linear values `(height, width, 3)`.
    - `pattern`: `"RGGB"`, `"BGGR"`, `"GRBG"` or `"GBRG"`.

    **Returns:**

    A float64 array of the same shape.
    """
    image = _image(image)
    if pattern not in _PATTERNS:
        raise ValueError(f"pattern must be one of {_PATTERNS}, got {pattern!r}")
    height, width, _ = image.shape
    rows, columns = np.indices((height, width))
    site = 2 * (rows % 2) + columns % 2  # position in the 2×2 tile
    filters = np.array([_CHANNELS[c] for c in pattern])[site]
    result = np.empty_like(image)
    for channel in range(3):
        known = (filters == channel).astype(np.float64)
        kernel = _GREEN_KERNEL if channel == 1 else _RED_BLUE_KERNEL
        weights = _convolve(known, kernel)
        values = _convolve(image[..., channel] * known, kernel)
        result[..., channel] = np.where(known > 0, image[..., channel],
                                        values / np.maximum(weights, 1e-300))
    return result


def _convolve(plane: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """`plane` convolved with a symmetric 3×3 `kernel`, zero outside the image."""
    padded = np.pad(plane, 1)
    height, width = plane.shape
    total = np.zeros_like(plane)
    for i in range(3):
        for j in range(3):
            if kernel[i, j]:
                total += kernel[i, j] * padded[i: i + height, j: j + width]
    return total


def clip(image: np.ndarray, level: float) -> np.ndarray:
    """A sensor's saturation: every value limited to `[0, level]`.

    With `level = 1` an 8- or 16-bit file then holds the top code on the clipped
    pixels, which fitshade treats as censored.

    **Returns:**

    A float64 array of the same shape.
    """
    if not (np.isfinite(level) and level > 0):
        raise ValueError(f"level must be finite and > 0, got {level!r}")
    return np.clip(np.asarray(image, dtype=np.float64), 0.0, level)


def expose(image: np.ndarray, stops: float) -> np.ndarray:
    """An exposure change of `stops` (positive: brighter): linear values times
    `2**stops`.

    **Returns:**

    A float64 array of the same shape.
    """
    if not np.isfinite(stops):
        raise ValueError(f"stops must be finite, got {stops!r}")
    return np.asarray(image, dtype=np.float64) * 2.0**stops


def poisson_gaussian(image: np.ndarray, gain: float, read_sigma: float, seed: int
                     ) -> np.ndarray:
    """A sensor's noise: photon shot noise and Gaussian read noise.

    A linear value `x` collects `gain·x` electrons on average; the count is
    Poisson-distributed and read back divided by `gain`, then read noise of
    standard deviation `read_sigma` (in the image's linear units) is added. So the
    result has mean `x` and variance `x/gain + read_sigma²`. The result is not
    clipped (apply `clip` after, as a sensor saturates).

    **Arguments:**

    - `image`: linear values ≥ 0, any shape.
    - `gain`: electrons per unit of linear value, > 0 (larger: less shot noise).
    - `read_sigma`: ≥ 0.
    - `seed`: seeds `numpy.random.default_rng`.

    **Returns:**

    A float64 array of the same shape.
    """
    if not (np.isfinite(gain) and gain > 0):
        raise ValueError(f"gain must be finite and > 0, got {gain!r}")
    if not (np.isfinite(read_sigma) and read_sigma >= 0):
        raise ValueError(f"read_sigma must be finite and >= 0, got {read_sigma!r}")
    image = np.asarray(image, dtype=np.float64)
    if not np.all(np.isfinite(image)) or np.any(image < 0):
        raise ValueError("poisson_gaussian needs finite values >= 0")
    rng = np.random.default_rng(seed)
    electrons = rng.poisson(image * gain)
    return electrons / gain + rng.normal(0.0, read_sigma, size=image.shape)


def jpeg(image01_srgb: np.ndarray, quality: int) -> np.ndarray:
    """A JPEG round trip through imageio's codec (Pillow's libjpeg): the image is
    quantised to 8 bits, encoded at `quality` and decoded again.

    **Arguments:**

    - `image01_srgb`: sRGB-encoded values in [0, 1] (clipped), `(height, width, 3)`.
    - `quality`: 1 to 100, as the codec takes it (its default chroma subsampling).

    **Returns:**

    The decoded sRGB values in [0, 1], float64, of the same shape.
    """
    import imageio.v3 as iio

    if isinstance(quality, bool) or int(quality) != quality or not 1 <= quality <= 100:
        raise ValueError(f"quality must be an integer from 1 to 100, got {quality!r}")
    codes = quantise(_image(image01_srgb, "image01_srgb"), 8)
    buffer = io.BytesIO()
    iio.imwrite(buffer, codes, extension=".jpeg", quality=int(quality))
    decoded = iio.imread(buffer.getvalue(), extension=".jpeg")
    return decoded.astype(np.float64) / 255.0


def perturb_light(direction, degrees: float, seed: int) -> np.ndarray:
    """A unit vector exactly `degrees` from `direction`, at a random azimuth about
    it: a light direction known only to within that angle.

    **Arguments:**

    - `direction`: any non-zero 3-vector.
    - `degrees`: the angle, 0 to 180.
    - `seed`: seeds `numpy.random.default_rng` (the azimuth).

    **Returns:**

    A float64 unit vector of shape `(3,)`.
    """
    d = np.asarray(direction, dtype=np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0:
        raise ValueError(f"direction must be a finite non-zero (x, y, z), got "
                         f"{direction!r}")
    if not (np.isfinite(degrees) and 0 <= degrees <= 180):
        raise ValueError(f"degrees must be from 0 to 180, got {degrees!r}")
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    first = np.cross(d, helper)
    first /= np.linalg.norm(first)
    second = np.cross(d, first)
    azimuth = np.random.default_rng(seed).uniform(0.0, 2 * np.pi)
    theta = np.radians(degrees)
    away = np.cos(azimuth) * first + np.sin(azimuth) * second
    result = np.cos(theta) * d + np.sin(theta) * away
    return result / np.linalg.norm(result)


def crop(image: np.ndarray, box, *, sphere) -> tuple[np.ndarray, tuple]:
    """A frame of `image`, which may cut the sphere, and the sphere's circle in
    the frame's pixel coordinates.

    **Arguments:**

    - `image`: `(height, width, 3)`.
    - `box`: `(left, top, right, bottom)` in whole pixels, as slices take them
      (`right` and `bottom` excluded), within the image and not empty.
    - `sphere`: the orthographic sphere's circle `(cx, cy, r)` in `image`'s pixel
      coordinates (pixel centres at `(j + 0.5, i + 0.5)`).

    **Returns:**

    `(frame, (cx − left, cy − top, r))`: the pixels `image[top:bottom, left:right]`
    (a copy) and the circle in their coordinates, which keep the same convention.
    """
    image = np.asarray(image)
    height, width = image.shape[:2]
    left, top, right, bottom = (int(v) for v in box)
    if tuple(box) != (left, top, right, bottom):
        raise ValueError(f"box must be whole pixels, got {box!r}")
    if not (0 <= left < right <= width and 0 <= top < bottom <= height):
        raise ValueError(f"box {box!r} must be a non-empty frame within the "
                         f"{width}x{height} image")
    cx, cy, r = (float(v) for v in sphere)
    return image[top:bottom, left:right].copy(), (cx - left, cy - top, r)
