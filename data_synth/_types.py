"""Array and argument aliases shared by the data_synth modules."""

import numpy as np
from jaxtyping import Bool, Float, Shaped

# A linear-radiance image, as rendered.
Image = Float[np.ndarray, "height width 3"]
# A per-pixel boolean or fractional map over the image.
Mask = Bool[np.ndarray, "height width"]
Coverage = Float[np.ndarray, "height width"]
# Integer code values as written to a PNG file: greyscale or RGB.
Codes = Shaped[np.ndarray, "height width *channels"]
# A colour: one number for grey, or (r, g, b).
Colour = float | tuple[float, float, float]
Vector3 = tuple[float, float, float]
