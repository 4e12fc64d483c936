"""The reference renderer: an analytic sphere shaded with Phong or Blinn, in float64.

It follows the conventions of `shared/DESIGN.md` literally and shares no code with
`fitshade`, so that the two can be compared.
"""

import numpy as np

from ._types import Colour, Coverage, Image, Mask, Vector3
from .pixel_filter import pixel_mean, samples_per_side

_MODELS = ("phong", "blinn")
_CAMERAS = ("orthographic", "perspective", "pinhole")
_FALLOFFS = ("none", "inverse-square")


def render_sphere(
    width: int,
    height: int,
    *,
    sphere: tuple[float, float, float] | None = None,
    model: str = "phong",
    alpha: float,
    specular: Colour,
    diffuse: Colour,
    ambient: Colour = 0.0,
    light: Vector3 | None = None,
    light_position: Vector3 | None = None,
    light_colour: Colour = 1.0,
    camera: str = "orthographic",
    camera_distance: float = 5.0,
    fov: float | None = None,
    sphere_centre: Vector3 | None = None,
    background: Colour = 0.0,
    supersample: int | str = 1,
    falloff: str = "none",
) -> Image:
    """Render a Phong- or Blinn-shaded sphere as linear radiance.

    Each sample is
    `ambient + light_colour * f * (diffuse * max(N·L, 0) + specular * s)`,
    with `s = max(R·V, 0)^alpha` (Phong, `R = 2(N·L)N − L`) or `max(N·H, 0)^alpha`
    (Blinn, `H = (L + V)/|L + V|`), and `s = 0` wherever `N·L ≤ 0`; `f` is the point
    light's falloff (1 for a directional light). Samples that miss the sphere are
    `background`.

    **Arguments:**

    - `width`, `height`: image size in pixels.
    - `sphere`: `(cx, cy, r)` in pixels; the centre of pixel (row i, column j) is at
      `(j + 0.5, i + 0.5)`, y down. The orthographic and perspective cameras only.
    - `model`: `"phong"` or `"blinn"`.
    - `alpha`: the specular exponent, ≥ 0.
    - `specular`, `diffuse`: the reflectances ks and kd, a number (grey) or (r, g, b).
    - `ambient`: ambient *radiance*, added as it is (it is not multiplied by kd; pass
      `a * kd` for the "ambient times kd" convention).
    - `light`: direction from the surface towards a directional light, eye space
      (+x right, +y up, +z towards the viewer), any non-zero length.
    - `light_position`: a point light instead, in eye space with the sphere's radius as
      unit, relative to the sphere's centre (orthographic, perspective) or to the
      camera (pinhole). Give exactly one of `light` and `light_position`.
    - `light_colour`: multiplies the diffuse and specular terms, not the ambient one.
    - `camera`: `"orthographic"` (V = (0, 0, 1)) or `"perspective"`: the eye at
      `(0, 0, camera_distance)` in sphere radii, looking through the plane z = 0 on
      which each pixel's `(u, v)` lies. There the silhouette is a circle of radius
      `r·d/√(d² − 1)` pixels, a little larger than `r`.
    - `camera_distance`: d > 1, perspective only.
    - `camera="pinhole"`: the eye at the origin looking along −z, horizontal field
      of view `fov` degrees in (0, 180), principal point at the image centre, square
      pixels; with `f = (W/2)/tan(fov/2)` pixel (x, y) is the ray
      `((x − W/2)/f, −(y − H/2)/f, −1)` and V is the unit vector back along it.
    - `sphere_centre`: pinhole only: the unit sphere's centre `(x, y, z)` in eye
      space, sphere radii, with `|c| > 1` (the camera outside) and `z < 0` (in front).
    - `background`: radiance where a sample misses the sphere.
    - `supersample`: K; each pixel is the mean of K×K samples at
      `(j + (a + 0.5)/K, i + (b + 0.5)/K)`. K = 1 samples the pixel centre only;
      `"box"` is the box filter, the mean over the pixel's area (see
      `pixel_filter.pixel_mean`; for the pinhole its fine samples go on every pixel
      within `√½/f` radians of the outline cone, which bounds the pixels it crosses).
    - `falloff`: a point light's distance falloff: `"none"` (`f = 1`) or
      `"inverse-square"`: `f = d0²/d²`, d the distance from the surface point to the
      light and d0 from the sphere's centre to it (so `f = 1` at the centre).

    **Returns:**

    A float64 array of shape `(height, width, 3)`.
    """
    if model not in _MODELS:
        raise ValueError(f"model must be one of {_MODELS}, got {model!r}")
    if not (np.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"alpha must be finite and >= 0, got {alpha!r}")
    if (light is None) == (light_position is None):
        raise ValueError("give exactly one of light= and light_position=")
    if falloff not in _FALLOFFS:
        raise ValueError(f"falloff must be one of {_FALLOFFS}, got {falloff!r}")
    if falloff != "none" and light_position is None:
        raise ValueError("falloff= is for a point light (light_position=)")
    view = _camera_view(width, height, sphere, supersample, camera, camera_distance,
                        fov, sphere_centre)
    shading = dict(
        model=model,
        alpha=float(alpha),
        specular=_colour(specular, "specular"),
        diffuse=_colour(diffuse, "diffuse"),
        ambient=_colour(ambient, "ambient"),
        light=None if light is None else _unit(light, "light"),
        light_position=(
            None
            if light_position is None
            else _vector(light_position, "light_position")
        ),
        light_colour=_colour(light_colour, "light_colour"),
        falloff=falloff,
        # The sphere's centre in the frame of light_position.
        centre=view.centre if camera == "pinhole" else np.zeros(3),
    )
    background = _colour(background, "background")


    def sample(u, v):
        hit, point, normal, to_eye = view.surface(u, v)
        radiance = _shade(point, normal, to_eye, **shading)
        return np.where(hit[..., None], radiance, background)

    return view.pixel_mean(sample)


def coverage(
    width: int,
    height: int,
    sphere: tuple[float, float, float] | None = None,
    supersample: int | str = 4,
    *,
    camera: str = "orthographic",
    camera_distance: float = 5.0,
    fov: float | None = None,
    sphere_centre: Vector3 | None = None,
) -> Coverage:
    """The fraction of each pixel's K×K samples that hit the sphere.

    Uses the same samples as `render_sphere` (`supersample="box"` included), so a
    supersampled render of a flat scene is
    `coverage * inside + (1 − coverage) * background` exactly. The camera arguments
    are those of `render_sphere`.

    **Returns:**

    A float64 array of shape `(height, width)` with values in [0, 1].
    """
    view = _camera_view(width, height, sphere, supersample, camera, camera_distance,
                        fov, sphere_centre)

    def sample(u, v):
        return view.surface(u, v)[0][..., None].astype(float)

    return view.pixel_mean(sample)[..., 0]


def interior_mask(
    width: int,
    height: int,
    sphere: tuple[float, float, float] | None = None,
    margin: float = 1.0,
    *,
    camera: str = "orthographic",
    fov: float | None = None,
    sphere_centre: Vector3 | None = None,
) -> Mask:
    """The pixels whose whole footprint lies inside the silhouette.

    A pixel is interior when its centre is closer than `r − margin` pixels to the
    sphere's centre. A pixel's corners are √½ pixel from its centre, so the default
    margin of 1 leaves every interior pixel fully covered, for any supersampling and
    for the perspective camera too (its silhouette is larger than `r`).

    With `camera="pinhole"` (and its `fov`, `sphere_centre`) a pixel is interior
    when its centre's ray is more than `margin/f` radians inside the cone of rays
    tangent to the sphere: no point of a pixel's square is more than `√½/f` radians
    from its centre's ray.

    **Returns:**

    A boolean array of shape `(height, width)`.
    """
    if camera == "pinhole":
        view = _camera_view(width, height, None, 1, camera, 5.0, fov, sphere_centre)
        return view.outline_angle() < -margin / view.focal
    cx, cy, r = sphere
    x = np.arange(width) + 0.5
    y = np.arange(height) + 0.5
    distance = np.hypot(x[None, :] - cx, y[:, None] - cy)
    return distance < r - margin


def _shade(
    point,
    normal,
    view,
    *,
    model,
    alpha,
    specular,
    diffuse,
    ambient,
    light,
    light_position,
    light_colour,
    falloff,
    centre,
):
    """Radiance of every sample, whether or not it hits (the caller masks misses)."""
    if light is None:
        to_light = _normalise(light_position - point)
    else:
        to_light = np.broadcast_to(light, point.shape)
    n_l = _dot(normal, to_light)
    if model == "phong":
        reflected = 2 * n_l[..., None] * normal - to_light
        cosine = _dot(reflected, view)
    else:
        cosine = _dot(normal, _normalise(to_light + view))
    # The specular lobe of a light behind the surface would leak past the terminator.
    spec = np.where(n_l > 0, np.maximum(cosine, 0.0) ** alpha, 0.0)
    direct = diffuse * np.maximum(n_l, 0.0)[..., None] + specular * spec[..., None]
    if falloff == "inverse-square":
        d0_squared = np.sum((light_position - centre) ** 2)
        d_squared = np.sum((light_position - point) ** 2, axis=-1)
        direct = direct * (d0_squared / d_squared)[..., None]
    return ambient + light_colour * direct


def _surface(u, v, camera, camera_distance):
    """Hit mask, surface point P, normal N and view direction V for each `(u, v)`.

    Eye space in sphere radii, the sphere's centre at the origin. Where a sample
    misses, P, N and V are finite but meaningless.
    """
    if camera == "orthographic":
        rho2 = u * u + v * v
        normal = np.stack([u, v, np.sqrt(np.maximum(1.0 - rho2, 0.0))], axis=-1)
        view = np.broadcast_to([0.0, 0.0, 1.0], normal.shape)
        return rho2 < 1.0, normal, normal, view
    d = camera_distance
    # Nearest root of |E + tD|² = 1 with E = (0, 0, d) and D = (u, v, −d).
    dd = u * u + v * v + d * d
    discriminant = d**4 - dd * (d * d - 1.0)
    t = (d * d - np.sqrt(np.maximum(discriminant, 0.0))) / dd
    point = np.stack([t * u, t * v, d - t * d], axis=-1)
    view = _normalise(np.array([0.0, 0.0, d]) - point)
    return discriminant > 0.0, point, _normalise(point), view


class _CameraView:
    """Where a camera puts each pixel's samples and what each sample sees.

    `surface(u, v)` gives the hit mask, surface point, normal and view direction at
    the image-plane coordinates `(u, v)` that `pixel_filter.pixel_mean` hands out;
    `pixel_mean(sample)` averages a sample function over each pixel.
    """

    def __init__(self, width, height, sphere, supersample, camera, camera_distance,
                 fov, sphere_centre):
        self.width, self.height, self.supersample = width, height, supersample
        self.camera, self.camera_distance = camera, camera_distance
        if camera == "pinhole":
            self.focal = (width / 2) / np.tan(np.radians(fov) / 2)
            self.centre = sphere_centre
            # With this "sphere", pixel_mean's (u, v) is the ray direction's (x, y).
            self.plane = (width / 2, height / 2, self.focal)
        else:
            self.plane = sphere

    def surface(self, u, v):
        if self.camera != "pinhole":
            return _surface(u, v, self.camera, self.camera_distance)
        return _pinhole_surface(u, v, self.centre)

    def pixel_mean(self, sample):
        if self.camera != "pinhole":
            radius = _silhouette(self.plane, self.camera, self.camera_distance)
            return pixel_mean(self.width, self.height, self.plane, self.supersample,
                              sample, silhouette_radius=radius)
        # No point of a pixel's square is more than √½/f radians from its centre's
        # ray (normalising a point of the plane at distance ≥ f shrinks lengths by
        # ≥ f), so these are all the pixels the outline can cross.
        crossed = np.abs(self.outline_angle()) < np.sqrt(0.5) / self.focal + 1e-9
        return pixel_mean(self.width, self.height, self.plane, self.supersample,
                          sample, edge_pixels=crossed)

    def outline_angle(self):
        """Per pixel centre: the angle from its ray to the tangent cone (< 0 inside)."""
        cx, cy, f = self.plane
        u = (np.arange(self.width) + 0.5 - cx) / f
        v = (cy - (np.arange(self.height) + 0.5)) / f
        rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], -1.0), axis=-1)
        distance = np.linalg.norm(self.centre)
        cosine = _dot(_normalise(rays), self.centre / distance)
        return np.arccos(np.clip(cosine, -1.0, 1.0)) - np.arcsin(1.0 / distance)


def _pinhole_surface(u, v, centre):
    """Hit mask, P, N and V for the rays `(u, v, −1)` from the eye at the origin.

    Eye space in sphere radii, the unit sphere at `centre`.
    """
    rays = np.stack(np.broadcast_arrays(u, v, -1.0), axis=-1)
    a = _dot(rays, rays)
    b = _dot(rays, centre)
    c = _dot(centre, centre) - 1.0
    discriminant = b * b - a * c
    # The nearer root of a t² − 2 b t + c = 0 as c / (b + √disc): no cancellation.
    root = np.sqrt(np.maximum(discriminant, 0.0))
    hit = (discriminant > 0.0) & (b > 0.0)
    t = np.where(hit, c / np.where(hit, b + root, 1.0), 0.0)
    point = t[..., None] * rays
    return hit, point, point - centre, -_normalise(rays)


def _camera_view(width, height, sphere, supersample, camera, camera_distance, fov,
                 sphere_centre):
    """Check the image and camera arguments; the `_CameraView` they describe."""
    _check_camera(camera, camera_distance)
    if camera != "pinhole":
        if fov is not None or sphere_centre is not None:
            raise ValueError("fov= and sphere_centre= are for camera='pinhole' only")
        if sphere is None:
            raise ValueError(f"camera={camera!r} needs sphere=(cx, cy, r)")
        width, height = _check_image(width, height, sphere, supersample)
        return _CameraView(width, height, sphere, supersample, camera,
                           camera_distance, None, None)
    if sphere is not None:
        raise ValueError("camera='pinhole' takes sphere_centre=, not sphere=")
    if fov is None or sphere_centre is None:
        raise ValueError("camera='pinhole' needs fov= and sphere_centre=")
    if not (np.isfinite(fov) and 0.0 < fov < 180.0):
        raise ValueError(f"fov must be in (0, 180) degrees, got {fov!r}")
    centre = _vector(sphere_centre, "sphere_centre")
    if not np.linalg.norm(centre) > 1.0:
        raise ValueError(f"the camera is inside the sphere: |sphere_centre| <= 1, "
                         f"got {sphere_centre!r}")
    if not centre[2] < 0.0:
        raise ValueError(f"sphere_centre must be in front of the camera (z < 0), "
                         f"got {sphere_centre!r}")
    width, height = _check_image(width, height, (0.0, 0.0, 1.0), supersample)
    return _CameraView(width, height, None, supersample, camera, camera_distance,
                       float(fov), centre)


def _silhouette(sphere, camera, camera_distance):
    """The silhouette's radius in pixels: r, or `r·d/√(d² − 1)` in perspective."""
    r = sphere[2]
    if camera == "orthographic":
        return r
    return r * camera_distance / np.sqrt(camera_distance**2 - 1)


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _normalise(vectors):
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    # A zero vector (H when L = −V) stays zero instead of becoming NaN.
    return vectors / np.where(norm > 0.0, norm, 1.0)


def _colour(value, name):
    colour = np.asarray(value, dtype=np.float64)
    if colour.shape not in ((), (3,)) or not np.all(np.isfinite(colour)):
        raise ValueError(f"{name} must be a finite number or (r, g, b), got {value!r}")
    return np.broadcast_to(colour, (3,)).copy()


def _vector(value, name):
    vector = np.asarray(value, dtype=np.float64)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"{name} must be a finite (x, y, z), got {value!r}")
    return vector


def _unit(value, name):
    vector = _vector(value, name)
    norm = np.linalg.norm(vector)
    if norm == 0.0:
        raise ValueError(f"{name} must not be the zero vector")
    return vector / norm


def _check_image(width, height, sphere, supersample):
    if int(width) != width or int(height) != height or width < 1 or height < 1:
        raise ValueError(f"image size must be positive integers, got {width}x{height}")
    if len(sphere) != 3 or not np.all(np.isfinite(sphere)) or not sphere[2] > 0:
        raise ValueError(f"sphere must be finite (cx, cy, r) with r > 0, got {sphere}")
    samples_per_side(supersample)
    return int(width), int(height)


def _check_camera(camera, camera_distance):
    if camera not in _CAMERAS:
        raise ValueError(f"camera must be one of {_CAMERAS}, got {camera!r}")
    if camera == "perspective" and not camera_distance > 1.0:
        raise ValueError(f"camera_distance must be > 1, got {camera_distance!r}")
