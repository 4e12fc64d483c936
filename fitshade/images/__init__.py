"""Image files: reading, writing, the sRGB curve, the clipped-pixel mask, size limits.

NumPy only: the CLI uses this package before JAX is needed, so it imports neither JAX
nor the file-format packages at import time (`png`, `OpenEXR`, `imageio` and `PIL`
are imported inside the functions that use them).

- PNG (found by its signature, whatever the file's name) is read at the file's full
  precision; OpenEXR (found by its magic number) with the `OpenEXR` package, half and
  float channels as linear float32; anything else through imageio's Pillow plugin.
- Every file is measured before it is decoded: regular files only, a byte limit, and
  the pixel count from the format's header against `max_pixels`.

Every problem with a file is an `ImageError` whose one-line message starts with the
file's name, so the CLI can print it as it is.
"""

from .errors import ImageError as ImageError
from .limits import DEFAULT_MAX_PIXELS as DEFAULT_MAX_PIXELS
from .loaded import LoadedImage as LoadedImage
from .reading import COLORSPACES as COLORSPACES
from .reading import read_image as read_image
from .srgb import srgb_decode as srgb_decode
from .srgb import srgb_encode as srgb_encode
from .writing import SUPPORTED_WRITE as SUPPORTED_WRITE
from .writing import write_image as write_image
