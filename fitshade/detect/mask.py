"""A sphere's outline from a coverage mask (`fitshade fit --mask FILE`)."""

import numpy as np

from ._input import DetectionError
from .sphere import find_sphere
from .sphere_centre import find_sphere_centre


def sphere_from_mask(mask, fov=None):
    """The sphere whose pixels a coverage mask marks: its circle `(cx, cy, r)`
    (orthographic), or with `fov` the pinhole camera's eye-space centre
    `(x, y, z)` (see `find_sphere_centre`).

    The outline is fitted to the mask's boundary inside the image (the frame may
    cut the sphere), read half-way between the mask's pixels and their
    neighbours outside it.

    **Arguments:**

    - `mask`: `(H, W)`, non-zero (or true) on the sphere's pixels.
    - `fov`: the pinhole camera's horizontal field of view in degrees; `None`:
      orthographic.

    A fit on the mask's pixels alone, as `fitshade fit --mask` does it (its edge
    left out, as it may be partly background):

    ```python
    from fitshade.detect import sphere_from_mask

    circle = sphere_from_mask(mask)
    scene = fs.Scene(width, height, fs.Sphere(*circle), light=fs.Directional(light))
    inner = mask.copy()  # less the pixels next to one outside the mask
    inner[1:] &= mask[:-1]; inner[:-1] &= mask[1:]
    inner[:, 1:] &= mask[:, :-1]; inner[:, :-1] &= mask[:, 1:]
    result = fs.fit(image, scene, fs.Phong(), exclude=~inner)
    ```

    **Raises:**

    `DetectionError` when the mask is empty, covers the whole image, or holds no
    round outline.
    """
    marked = np.asarray(mask)
    if marked.ndim != 2:
        raise DetectionError(f"expected an (H, W) mask, got shape {marked.shape}")
    marked = marked != 0
    if not np.any(marked):
        raise DetectionError("the mask marks no pixel")
    if np.all(marked):
        raise DetectionError("the mask marks every pixel (no outline)")
    blank = np.zeros(marked.shape + (3,))
    coverage = marked.astype(np.float64)
    if fov is None:
        return find_sphere(blank, coverage=coverage)
    return find_sphere_centre(blank, fov, coverage=coverage)
