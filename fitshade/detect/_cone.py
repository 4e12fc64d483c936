"""The pinhole camera's view of a unit sphere, on the host (NumPy only).

`shared/DESIGN.md`: the camera sits at the eye-space origin looking along −z, pixel
`(x, y)` is the ray `((x − W/2)/f, −(y − H/2)/f, −1)` with `f = (W/2)/tan(fov/2)`,
lengths are in sphere radii. The rays that graze a sphere of centre `c` form a
cone about `a = c/|c|` of half-angle `β`, `sin β = 1/|c|`; its image, the outline,
is an ellipse. A cone is kept as `w = a / cos β`: a unit ray `d` lies on it where
`d·w = 1`, inside where `d·w > 1`.
"""

import numpy as np

from ._input import DetectionError


def check_fov(fov) -> float:
    """`fov` as a float, or a `DetectionError` unless it is in (0, 180) degrees."""
    try:
        value = float(fov)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and 0 < value < 180):
        raise DetectionError(f"fov must be between 0 and 180 degrees, got {fov!r}")
    return value


def check_centre(centre) -> np.ndarray:
    """`centre` as a float64 `(3,)` array, or a `DetectionError` unless it is a
    finite point in front of the camera (`z < 0`) more than 1 radius from it."""
    try:
        point = np.array([float(value) for value in centre])
    except (TypeError, ValueError):
        point = np.zeros(0)
    if (point.shape != (3,) or not np.all(np.isfinite(point)) or not point[2] < 0
            or not np.linalg.norm(point) > 1):
        raise DetectionError(f"sphere centre must be finite (x, y, z) in front of "
                             f"the camera and outside the sphere, got {centre!r}")
    return point


def focal_length(width: int, fov: float) -> float:
    """`f` in pixels for a horizontal field of view of `fov` degrees."""
    return (width / 2) / np.tan(np.radians(fov) / 2)


def rays(x, y, width: int, height: int, f: float) -> np.ndarray:
    """Unit eye-space rays `(..., 3)` through image points `(x, y)` (pixels)."""
    ray = np.stack([(x - width / 2) / f, -(y - height / 2) / f,
                    -np.ones(np.shape(x))], axis=-1)
    return ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def cone_of(centre) -> np.ndarray:
    """`w` of the sphere of eye-space centre `centre` (`|centre| > 1`)."""
    centre = np.asarray(centre, dtype=np.float64)
    distance = np.linalg.norm(centre)
    cos_beta = np.sqrt(1 - 1 / distance**2)
    return centre / (distance * cos_beta)


def centre_of(w) -> np.ndarray:
    """The sphere's eye-space centre from its cone `w` (`|w| > 1`):
    `distance = 1/sin β` along `a = w/|w|`."""
    norm = np.linalg.norm(w)
    sin_beta = np.sqrt(1 - 1 / norm**2)
    return w / (norm * sin_beta)


def depth(x, y, width: int, height: int, f: float, w) -> np.ndarray:
    """How far (px) image points lie inside the outline of cone `w`; negative
    outside. `depth_and_normal`'s first half."""
    return depth_and_normal(x, y, width, height, f, w)[0]


def depth_and_normal(x, y, width: int, height: int, f: float, w):
    """`(depth, normal)`: how far (px) image points lie inside the outline of cone
    `w` (negative outside) and the outward unit normal `(..., 2)` of the outline
    through them.

    The depth is the angle off the cone over its rate of change in the image,
    `(β − γ)/|∇γ|` with `γ` a ray's angle from the axis: that rate changes over the
    scale of the image, not of the sphere, so the depth holds several pixels in.
    """
    norm = np.linalg.norm(w)
    axis = w / norm
    d = rays(x, y, width, height, f)
    cos_gamma = np.clip(d @ axis, -1.0, 1.0)
    # d = r/|r| with ∂r/∂x = (1/f, 0, 0) and ∂r/∂y = (0, −1/f, 0).
    r_norm = np.sqrt(((x - width / 2) / f) ** 2 + ((y - height / 2) / f) ** 2 + 1)
    gx = (axis[0] - cos_gamma * d[..., 0]) / (f * r_norm)
    gy = -(axis[1] - cos_gamma * d[..., 1]) / (f * r_norm)
    rate = np.maximum(np.hypot(gx, gy), 1e-30)  # |∇cos γ| = sin γ |∇γ|
    sin_gamma = np.sqrt(np.maximum(1 - cos_gamma**2, 1e-30))
    inside = (np.arccos(1 / norm) - np.arccos(cos_gamma)) * sin_gamma / rate
    # cos γ falls outwards.
    normal = -np.stack([gx, gy], axis=-1) / rate[..., None]
    return inside, normal


def outline(w, width: int, height: int, f: float):
    """The outline of cone `w` as a function of `t` in [0, 1) giving image points
    `(n, 2)` and outward unit normals `(n, 2)`, and its length in pixels."""
    norm = np.linalg.norm(w)
    axis = w / norm
    cos_beta, sin_beta = 1 / norm, np.sqrt(1 - 1 / norm**2)
    # Two unit vectors across the axis.
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array(
        [0.0, 1.0, 0.0])
    across = np.cross(axis, helper)
    across /= np.linalg.norm(across)
    other = np.cross(axis, across)

    def points(t):
        angle = 2 * np.pi * np.asarray(t)
        spoke = np.cos(angle)[:, None] * across + np.sin(angle)[:, None] * other
        ray = cos_beta * axis + sin_beta * spoke
        x = width / 2 + f * ray[:, 0] / -ray[:, 2]
        y = height / 2 - f * ray[:, 1] / -ray[:, 2]
        # Out of the cone: the image of the ray tilted further from the axis.
        tilted = ray + 1e-4 * (-sin_beta * axis + cos_beta * spoke)
        out = np.stack([width / 2 + f * tilted[:, 0] / -tilted[:, 2] - x,
                        height / 2 - f * tilted[:, 1] / -tilted[:, 2] - y], axis=-1)
        return np.stack([x, y], axis=-1), out / np.linalg.norm(out, axis=-1,
                                                                keepdims=True)

    ring, _ = points((np.arange(256) + 0.5) / 256)
    closed = np.concatenate([ring, ring[:1]])
    length = float(np.sum(np.linalg.norm(np.diff(closed, axis=0), axis=-1)))
    return points, length


def bounding_circle(w, width: int, height: int, f: float) -> tuple[float, ...]:
    """`(cx, cy, r)` in pixels: the smallest circle around the outline of cone `w`
    (in front of the camera). Its major axis points away from the image centre,
    between the images of the rays at `θ ∓ β` from the optical axis."""
    norm = np.linalg.norm(w)
    axis = w / norm
    beta = np.arccos(1 / norm)
    theta = np.arccos(np.clip(-axis[2], -1, 1))
    near, far = np.tan(theta - beta), np.tan(theta + beta)
    sideways = np.hypot(axis[0], axis[1])
    # In the image, x right and y down.
    unit = (np.array([axis[0], -axis[1]]) / sideways if sideways > 1e-12
            else np.zeros(2))
    middle = np.array([width / 2, height / 2]) + unit * f * (near + far) / 2
    return float(middle[0]), float(middle[1]), float(f * (far - near) / 2)


def outline_depth(height: int, width: int, fov: float, centre) -> np.ndarray:
    """`(H, W)`: how far (px) each pixel centre lies inside the outline of the unit
    sphere at eye-space `centre` seen by a pinhole camera of `fov` degrees;
    negative outside."""
    f = focal_length(width, fov)
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return depth(x, y, width, height, f, cone_of(centre))


def outline_circle(height: int, width: int, fov: float, centre) -> tuple[float, ...]:
    """`(cx, cy, r)`, pixels: the smallest circle around that sphere's outline."""
    f = focal_length(width, fov)
    return bounding_circle(cone_of(centre), width, height, f)
