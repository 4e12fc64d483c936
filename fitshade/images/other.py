"""JPEG, TIFF, WebP, BMP and the rest that Pillow reads, through imageio.

The size is taken from Pillow's lazy open, which reads only the header, and checked
before the pixels are decoded; Pillow's own decompression-bomb refusal is an
`ImageError` like the others.
"""

import warnings

from .errors import ImageError, image_error
from .limits import check_pixels, decoding
from .loaded import LoadedImage, from_array


def read_other(name, colorspace, saturation, max_pixels) -> LoadedImage:
    """Read a file that is neither PNG nor OpenEXR; see `read_image`."""
    import imageio.v3 as iio
    from PIL import Image

    try:
        # Plugin deprecation notices and the like are not the user's business, and
        # would break the CLI's one-line error contract on stderr.
        with warnings.catch_warnings(), decoding(name):
            warnings.simplefilter("ignore")
            with iio.imopen(name, "r", plugin="pillow") as image:
                height, width = image.properties(index=0).shape[:2]
                check_pixels(name, width, height, max_pixels)
                array = image.read(index=0)
            return from_array(name, array, colorspace, saturation)
    except Image.DecompressionBombError as exc:
        raise image_error(name, f"too large for Pillow to decode ({exc})") from None
    except ImageError:
        raise
    except Exception as exc:  # imageio's plugins raise many kinds
        message = str(exc)
        if type(exc).__name__ == "InitializationError":
            # imageio's text goes on about plugins to install; the point is this:
            message = "not an image format that can be read here"
        raise image_error(name, f"unreadable image ({message})") from None
