"""Finding the sphere, the light and the pixel sampling in an image (NumPy only).

The CLI calls these for `--sphere auto`, `--light auto` and `--supersample auto`
before JAX is imported, so nothing here imports JAX.
"""

from ._cone import outline_circle as outline_circle
from ._cone import outline_depth as outline_depth
from ._input import DetectionError as DetectionError
from .light import estimate_light as estimate_light
from .mask import sphere_from_mask as sphere_from_mask
from .sampling import Response as Response
from .sampling import estimate_response as estimate_response
from .sampling import estimate_supersample as estimate_supersample
from .sphere import find_sphere as find_sphere
from .sphere_centre import find_sphere_centre as find_sphere_centre
