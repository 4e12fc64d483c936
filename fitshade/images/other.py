"""JPEG, TIFF, WebP, BMP and the rest that Pillow reads, through imageio.

The size is taken from Pillow's lazy open, which reads only the header, and checked
before the pixels are decoded. Pillow refuses, at open, images of more than twice its
`MAX_IMAGE_PIXELS` (a decompression-bomb guard) before the size can be asked; that
refusal is reported against `max_pixels` when it is the lower limit, and otherwise as
Pillow's own.
"""

import re
import warnings

from .errors import ImageError, image_error
from .limits import check_pixel_count, check_pixels, decoding
from .loaded import LoadedImage, from_array


def read_other(name, colorspace, saturation, max_pixels) -> LoadedImage:
    """Read a file that is neither PNG nor OpenEXR; see `read_image`."""
    import imageio.v3 as iio
    from PIL import Image

    try:
        # Plugin deprecation notices (and Pillow's DecompressionBombWarning, as the
        # limit here is max_pixels) are not the user's business, and would break the
        # CLI's one-line error contract on stderr.
        with warnings.catch_warnings(), decoding(name):
            warnings.simplefilter("ignore")
            with iio.imopen(name, "r", plugin="pillow") as image:
                height, width = image.properties(index=0).shape[:2]
                check_pixels(name, width, height, max_pixels)
                _check_mode(name)
                array = image.read(index=0)
            return from_array(name, array, colorspace, saturation)
    except ImageError:
        raise
    except Exception as exc:  # imageio's plugins raise many kinds
        bomb = _cause(exc, Image.DecompressionBombError)
        if bomb is not None:
            _report_bomb(name, bomb, max_pixels)
        message = str(exc)
        if type(exc).__name__ == "InitializationError":
            # imageio's text goes on about plugins to install; the point is this:
            message = "not an image format that can be read here"
        raise image_error(name, f"unreadable image ({message})") from None


# Pillow modes whose four or more channels are not RGB(A): read as RGBA they would
# take a colour for coverage.
_NOT_RGB = {"CMYK": "CMYK", "YCbCr": "YCbCr", "LAB": "CIE L*a*b*"}


def _check_mode(name) -> None:
    """An `ImageError` for an image whose channels are not RGB: converting CMYK
    (or Lab) to linear RGB needs the colour profile it was made for."""
    from PIL import Image

    with Image.open(name) as probe:
        mode = probe.mode
    if mode in _NOT_RGB:
        raise image_error(name, f"is a {_NOT_RGB[mode]} image, not RGB: convert it "
                          "to RGB (with its colour profile) first")


def _cause(exc, kind) -> BaseException | None:
    """`exc` or the first exception of type `kind` in its chain of causes."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, kind):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _report_bomb(name, bomb, max_pixels):
    found = re.search(r"\((\d+) pixels\)", str(bomb))
    if found and max_pixels is not None:
        check_pixel_count(name, "", int(found.group(1)), max_pixels)
    raise image_error(name, f"too large for Pillow to decode ({bomb})") from None
