"""The orthographic sphere's pixel-to-surface mapping on the host, without JAX.

`shared/DESIGN.md`: the centre of pixel (row i, column j) is at `(j + 0.5, i + 0.5)`,
y down, and maps to `u = (x − cx)/r`, `v = (cy − y)/r`, inside the silhouette where
`u² + v² < 1`, with normal `(u, v, √(1 − u² − v²))`. The fit's pixel selection,
detection and the command line use these; `Scene.surface` is the same mapping
for traced code (rendering), which NumPy index work cannot share, and detection
must run before JAX is imported.
"""

import numpy as np


def disc_coordinates(height: int, width: int, sphere) -> tuple[np.ndarray, np.ndarray]:
    """`(u, v)` of every pixel centre, `(H, W)` each, in sphere radii."""
    cx, cy, r = (float(value) for value in sphere)
    u = (np.arange(width) + 0.5 - cx) / r
    v = (cy - (np.arange(height) + 0.5)) / r
    return np.meshgrid(u, v)


def centre_distance(height: int, width: int, sphere) -> np.ndarray:
    """Each pixel centre's distance from the sphere's centre, in pixels, `(H, W)`."""
    cx, cy, _ = (float(value) for value in sphere)
    x = np.arange(width) + 0.5 - cx
    y = np.arange(height) + 0.5 - cy
    return np.hypot(x[None, :], y[:, None])


def wholly_inside(height: int, width: int, sphere, margin: float = 0.0
                  ) -> np.ndarray:
    """`(H, W)`: the pixels whose centre and four corners lie inside the outline,
    the only ones a fit uses (an edge pixel mixes sphere and background); with
    `margin`, the corners of the pixel's square widened by `margin` pixels on
    every side (the footprint of a blurred pixel)."""
    cx, cy, r = (float(value) for value in sphere)
    x = np.arange(width) + 0.5
    y = np.arange(height)[:, None] + 0.5
    inside = (x - cx) ** 2 + (y - cy) ** 2 < r**2
    half = 0.5 + margin
    for dx in (-half, half):
        for dy in (-half, half):
            inside &= (x + dx - cx) ** 2 + (y + dy - cy) ** 2 < r**2
    return inside


def grid_offsets(offsets) -> np.ndarray:
    """The 1-D sample offsets per side in pixels from the pixel's corner, float64:
    `offsets` as they are, or for a whole number `K` the `K×K` grid inside the
    pixel, `(arange(K) + 0.5)/K`."""
    if isinstance(offsets, int | np.integer):
        return (np.arange(offsets) + 0.5) / offsets
    return np.asarray(offsets, np.float64).reshape(-1)


def sample_normals(index: np.ndarray, width: int, sphere, offsets) -> np.ndarray:
    """Unit normals `(n², P, 3)` at the `n×n` sub-samples of the pixels with flat
    indices `index` (whose footprint must lie inside the outline), in float64.
    `offsets`: the `n` sample positions per side (`grid_offsets`; a
    `PixelResponse`'s are `fitshade.response.PixelResponse.offsets`)."""
    cx, cy, r = (float(value) for value in sphere)
    rows, columns = np.divmod(index, width)
    offsets = grid_offsets(offsets)
    n = offsets.size
    sub_x = columns[None, None, :] + offsets[None, :, None]  # one row of n offsets
    sub_y = rows[None, None, :] + offsets[:, None, None]  # one column of n offsets
    dx, dy = np.broadcast_arrays(sub_x - cx, cy - sub_y)
    z = np.sqrt(np.maximum(r**2 - dx**2 - dy**2, 0))
    normal = np.stack([dx, dy, z], axis=-1) / r
    return normal.reshape(n * n, index.size, 3)
