"""The pinhole camera and point lights: rendering against data_synth, fits, safety."""

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import same_fit
from hypothesis import given
from hypothesis import strategies as st

import data_synth as ds
import fitshade as fs
from fitshade import pinhole

_ROOT = pathlib.Path(__file__).resolve().parents[1]
_SIZE = 64
_MATERIAL = dict(specular=(0.5, 0.45, 0.4), diffuse=(0.35, 0.25, 0.2), ambient=0.02)
_MODELS = {"phong": fs.Phong(), "blinn": fs.Blinn()}


def _reference(model, alpha, fov, centre, size=_SIZE, **light):
    return ds.render_sphere(size, size, camera="pinhole", fov=fov,
                            sphere_centre=centre, model=model, alpha=alpha,
                            **_MATERIAL, **light)


def _scene(fov, centre, light, size=_SIZE):
    return fs.Scene(size, size, fs.SphereAt(centre), camera=fs.Pinhole(fov),
                    light=light)


def _sixteen_bit(image):
    return (ds.quantise(np.clip(image, 0, 1), 16) / 65535.0).astype(np.float32)


def _towards(centre, direction, distance):
    """A point `distance` radii from the sphere's centre along `direction`."""
    direction = np.asarray(direction, float)
    return tuple(np.asarray(centre) + distance * direction / np.linalg.norm(direction))


# --- rendering: fitshade against the float64 reference --------------------------------

_RENDER_CASES = [
    dict(fov=40.0, centre=(0.0, 0.0, -4.0), light=dict(light=(0.3, 0.5, 1.0))),
    dict(fov=40.0, centre=(0.0, 0.0, -4.0), light=dict(light_position=(2.0, 3.0, 1.0))),
    dict(fov=55.0, centre=(1.1, -0.7, -4.5), light=dict(light=(-0.4, 0.2, 1.0))),
    dict(fov=55.0, centre=(1.1, -0.7, -4.5),
         light=dict(light_position=(-1.5, 1.0, -2.0))),
]


def test_render_matches_the_reference_on_interior_pixels(tmp_path):
    # float64 in a process of its own (x64 is global): float32 rounding of the
    # eye-space centre alone moves the lobe by more than 2e-6 at these exponents.
    script = textwrap.dedent(f"""
        import json
        import jax
        jax.config.update("jax_enable_x64", True)
        import numpy as np
        import data_synth as ds
        import fitshade as fs
        errors = []
        for case in {_RENDER_CASES!r}:
            for name, model in (("phong", fs.Phong()), ("blinn", fs.Blinn())):
                camera = dict(camera="pinhole", fov=case["fov"],
                              sphere_centre=case["centre"])
                light = case["light"]
                reference = ds.render_sphere({_SIZE}, {_SIZE}, model=name,
                                             alpha=35.0, **{_MATERIAL!r}, **light,
                                             **camera)
                lamp = (fs.Point(light["light_position"]) if "light_position" in light
                        else fs.Directional(light["light"]))
                scene = fs.Scene({_SIZE}, {_SIZE}, fs.SphereAt(case["centre"]),
                                 camera=fs.Pinhole(case["fov"]), light=lamp)
                image = np.asarray(fs.render(scene, fs.Material(35.0, **{_MATERIAL!r}),
                                             model))
                interior = ds.interior_mask({_SIZE}, {_SIZE}, **camera)
                errors.append([int(interior.sum()),
                               float(np.max(np.abs(image - reference)[interior]))])
        print(json.dumps(errors))
    """)
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(_ROOT))
    out = subprocess.run([sys.executable, "-c", script], env=env, check=True,
                         capture_output=True, text=True, cwd=_ROOT).stdout
    errors = json.loads(out.strip().splitlines()[-1])
    assert len(errors) == 2 * len(_RENDER_CASES)
    for count, error in errors:
        assert count > 400
        assert error <= 2e-6


def test_host_geometry_matches_the_traced_one():
    fov, centre = 50.0, (0.9, 0.6, -4.0)
    f = pinhole.focal_length(_SIZE, fov)
    inside = pinhole.wholly_inside(_SIZE, _SIZE, f, (_SIZE / 2, _SIZE / 2), centre)
    # Wholly inside: every point of the square is covered (the box coverage is 1).
    box = ds.coverage(_SIZE, _SIZE, None, "box", camera="pinhole", fov=fov,
                      sphere_centre=centre)
    np.testing.assert_allclose(box[inside], 1.0, atol=1e-12)
    assert inside.sum() > 0.9 * np.sum(box > 0.999)
    index = np.flatnonzero(inside)
    _, normal, view = pinhole.sample_geometry(index, _SIZE, 1, f,
                                              (_SIZE / 2, _SIZE / 2), centre)
    surface = _scene(fov, centre, fs.Directional((0, 0, 1))).pixel_surface(1)
    # float32 traced against float64 host: N = P − C cancels about |C| ulps.
    np.testing.assert_allclose(np.asarray(surface.normal).reshape(-1, 3)[index],
                               normal[0], atol=1e-5)
    np.testing.assert_allclose(np.asarray(surface.view).reshape(-1, 3)[index],
                               view[0], atol=1e-6)


# --- fits -------------------------------------------------------------------------

# FOV 30–60°, the sphere up to a third of the view off axis, the lamp 2–6 radii away.
# The spheres' sizes are chosen so that fits share compiled code: both Phong fits
# lay out their pixels alike, and so do every Blinn fit of the "wide" scene and
# the candidates of `select` on it (where every pixel is lit).
_FIT_CASES = {
    "narrow": dict(fov=32.0, centre=(0.6, -0.375, -5.25), alpha=30.0,
                   light=((0.5, 0.6, 1.0), 2.5)),
    "wide": dict(fov=58.0, centre=(-0.675, 0.4125, -2.7), alpha=70.0,
                 light=((0.2, -0.5, 1.0), 5.5)),
}


@pytest.fixture(scope="module")
def point_light_images():
    images = {}
    for name, case in _FIT_CASES.items():
        position = _towards(case["centre"], *case["light"])
        for model in _MODELS:
            linear = _reference(model, case["alpha"], case["fov"], case["centre"],
                                light_position=position)
            images[name, model] = (_sixteen_bit(linear),
                                   _scene(case["fov"], case["centre"],
                                          fs.Point(position)))
    return images


@pytest.mark.parametrize("model", _MODELS)
@pytest.mark.parametrize("case", _FIT_CASES)
def test_point_light_fit_recovers_alpha(point_light_images, case, model):
    image, scene = point_light_images[case, model]
    result = fs.fit(image, scene, _MODELS[model], supersample=1)
    alpha = _FIT_CASES[case]["alpha"]
    assert abs(float(result.material.alpha) / alpha - 1) < 5e-3
    assert bool(result.converged)
    np.testing.assert_allclose(result.material.specular, _MATERIAL["specular"],
                               atol=5e-3)
    # A point light is reported as its direction from the sphere's centre.
    c = np.asarray(_FIT_CASES[case]["centre"])
    expected = np.asarray(scene.light.position) - c
    np.testing.assert_allclose(result.light, expected / np.linalg.norm(expected),
                               atol=1e-6)


def test_pixel_sampling_found_from_the_elliptical_outline(point_light_images):
    # A point-sampled render: "auto" reads K = 1 off the ellipse, as known, and
    # fits exactly what the given K fits.
    image, scene = point_light_images["narrow", "phong"]
    found = fs.fit(image, scene, fs.Phong(), supersample="auto")
    given = fs.fit(image, scene, fs.Phong(), supersample=1)
    assert int(found.supersample) == 1
    assert float(found.material.alpha) == pytest.approx(
        float(given.material.alpha), rel=1e-6)
    assert bool(found.converged)


def test_directional_light_fit_and_free_light():
    fov, centre = _FIT_CASES["wide"]["fov"], _FIT_CASES["wide"]["centre"]
    light, alpha = (0.35, 0.0, 1.0), 40.0
    linear = _reference("blinn", alpha, fov, centre, light=light)
    image = _sixteen_bit(linear)
    scene = _scene(fov, centre, fs.Directional(light))
    result = fs.fit(image, scene, fs.Blinn(), supersample=1)
    assert abs(float(result.material.alpha) / alpha - 1) < 5e-3
    assert bool(result.converged)
    # A free light starts off by a few degrees and comes back, with the per-sample
    # views of the pinhole in its lobe.
    start = _scene(fov, centre, fs.Directional((0.3, 0.05, 1.0)))
    free = fs.fit(image, start, fs.Blinn(), supersample=1, free=fs.Free(light=True))
    truth = np.asarray(light) / np.linalg.norm(light)
    assert np.degrees(np.arccos(np.clip(np.dot(free.light, truth), -1, 1))) < 0.1
    assert abs(float(free.material.alpha) / alpha - 1) < 1e-2


def test_orthographic_point_light_fit_recovers_alpha():
    # The other pairing the fit now supports: the lamp relative to the sphere's
    # centre, per-pixel light directions under the orthographic camera.
    sphere, position, alpha = (31.0, 33.0, 24.0), (2.0, 2.5, 3.0), 25.0
    linear = ds.render_sphere(_SIZE, _SIZE, sphere=sphere, model="phong", alpha=alpha,
                              light_position=position, **_MATERIAL)
    scene = fs.Scene(_SIZE, _SIZE, fs.Sphere(*sphere), light=fs.Point(position))
    result = fs.fit(_sixteen_bit(linear), scene, fs.Phong(), supersample=1)
    assert abs(float(result.material.alpha) / alpha - 1) < 5e-3
    assert bool(result.converged)


def test_select_and_fit_batch_on_pinhole_scenes(point_light_images):
    image, scene = point_light_images["wide", "blinn"]
    selection = fs.select(image, scene, free=fs.Free(), supersample=1)
    assert selection.best.name == "blinn"
    assert selection.distinguishable
    alpha = _FIT_CASES["wide"]["alpha"]
    assert abs(float(selection.fit.material.alpha) / alpha - 1) < 5e-3
    noisy = ds.add_noise(image.astype(np.float64), 2e-3, seed=1).astype(np.float32)
    batch = fs.fit_batch(np.stack([image, noisy]), scene, fs.Blinn(), supersample=1)
    single = fs.fit(image, scene, fs.Blinn(), supersample=1)
    assert same_fit(batch.material.alpha[0], single.material.alpha,
                    single.stderr.alpha)
    assert abs(float(batch.material.alpha[1]) / alpha - 1) < 0.02
    assert np.all(np.asarray(batch.converged))


# --- finite values and gradients ------------------------------------------------------

_PROPERTY_SIZE = 24
_FOV = 50.0


def _tangent_coordinates(centre, count=8):
    """Pixel coordinates of rays on the sphere's tangent cone (grazing), and just
    inside and outside it."""
    centre = np.asarray(centre, float)
    axis = centre / np.linalg.norm(centre)
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    first = np.cross(axis, helper)
    first /= np.linalg.norm(first)
    second = np.cross(axis, first)
    sin_beta = 1 / np.linalg.norm(centre)
    cos_beta = np.sqrt(1 - sin_beta**2)
    f = pinhole.focal_length(_PROPERTY_SIZE, _FOV)
    xs, ys = [], []
    for angle in np.linspace(0, 2 * np.pi, count, endpoint=False):
        for nudge in (-1e-7, 0.0, 1e-7):
            side = np.cos(angle) * first + np.sin(angle) * second
            ray = (cos_beta - nudge) * axis + (sin_beta + nudge) * side
            xs.append(_PROPERTY_SIZE / 2 + f * ray[0] / -ray[2])
            ys.append(_PROPERTY_SIZE / 2 - f * ray[1] / -ray[2])
    return jnp.asarray(xs), jnp.asarray(ys)


def _shading_sum(alpha, centre, light_position, x, y):
    """The rendered image plus the shading at the grazing samples, as one number."""
    material = fs.Material(alpha, 0.5, 0.3, 0.01)
    total = 0.0
    for model in _MODELS.values():
        scene = fs.Scene(_PROPERTY_SIZE, _PROPERTY_SIZE, fs.SphereAt(centre),
                         camera=fs.Pinhole(_FOV), light=fs.Point(light_position))
        total = total + jnp.sum(fs.render(scene, material, model))
        surface = scene.surface(x, y)
        shaded = fs.shade(surface, material, model)
        total = total + jnp.sum(jnp.where(surface.inside[..., None], shaded, 0))
    return total


_value_and_gradients = jax.jit(jax.value_and_grad(_shading_sum, argnums=(0, 1, 2)))
_centres = st.tuples(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8), st.floats(-6.0, -2.0))


@st.composite
def _light_places(draw):
    """A point light in one of the hard places: inside the tangent cone in front
    of the sphere, behind the sphere (hidden), or at a grazing angle to it."""
    centre = np.array(draw(_centres))
    kind = draw(st.sampled_from(["in front", "behind", "beside"]))
    axis = centre / np.linalg.norm(centre)
    wobble = np.array(draw(st.tuples(*[st.floats(-0.05, 0.05)] * 3)))
    if kind == "in front":
        distance = draw(st.floats(1.01, np.linalg.norm(centre) - 0.01))
        light = centre - distance * (axis + wobble)
    elif kind == "behind":
        light = centre + draw(st.floats(1.01, 6.0)) * (axis + wobble)
    else:
        side = np.cross(axis, [0.0, 1.0, 0.0])
        light = centre + draw(st.floats(1.01, 6.0)) * (side / np.linalg.norm(side)
                                                        + wobble)
    if np.linalg.norm(light - centre) <= 1.001:
        light = centre + 1.5 * (light - centre) / np.linalg.norm(light - centre)
    return centre, light


@given(place=_light_places(), alpha=st.floats(0.05, 3000.0))
def test_values_and_gradients_are_finite(place, alpha):
    centre, light = place
    x, y = _tangent_coordinates(centre)
    arguments = (jnp.float32(alpha), jnp.asarray(centre, jnp.float32),
                 jnp.asarray(light, jnp.float32), x, y)
    value, gradients = _value_and_gradients(*arguments)
    assert np.isfinite(float(value))
    for gradient in gradients:
        assert np.all(np.isfinite(np.asarray(gradient)))


# --- bad input --------------------------------------------------------------------


@pytest.mark.parametrize(
    "build",
    [
        lambda: fs.Pinhole(0.0),
        lambda: fs.Pinhole(180.0),
        lambda: fs.Pinhole(float("nan")),
        lambda: fs.SphereAt((0.0, 0.0, 3.0)),
        lambda: fs.SphereAt((0.0, 0.3, -0.5)),
        lambda: fs.SphereAt((0.0, 0.0, float("inf"))),
        lambda: fs.Scene(32, 32, fs.SphereAt((0, 0, -4)), camera=fs.Pinhole(40.0),
                         light=fs.Point((0.0, 0.5, -4.2))),
        lambda: fs.Scene(32, 32, fs.Sphere(16, 16, 10), light=fs.Point((0, 0, 0.5))),
        lambda: fs.Scene(32, 32, fs.Sphere(16, 16, 10), camera=fs.Pinhole(40.0)),
        lambda: fs.Scene(32, 32, fs.SphereAt((0, 0, -4))),
        lambda: fs.Scene(32, 32, fs.SphereAt((0, 0, -4)),
                         camera=fs.Perspective(4.0)),
    ],
)
def test_bad_scenes_raise_one_line_value_errors(build):
    with pytest.raises(ValueError) as error:
        build()
    assert "\n" not in str(error.value)


def test_fit_rejects_what_it_cannot_model():
    scene = _scene(40.0, (0.0, 0.0, -4.0), fs.Point((1.0, 2.0, 0.0)), size=32)
    image = np.zeros((32, 32, 3), np.float32)
    with pytest.raises(ValueError, match="Point light"):
        fs.fit(image, scene, fs.Phong(), free=fs.Free(light=True), supersample=1)
    off_centre = fs.Scene(32, 32, fs.SphereAt((0.0, 0.0, -4.0)),
                          camera=fs.Pinhole(40.0, principal=(15.0, 16.0)))
    with pytest.raises(ValueError, match="principal point"):
        fs.fit(image, off_centre, fs.Phong(), supersample="auto")
    far = _scene(40.0, (30.0, 0.0, -4.0), fs.Directional((0, 0, 1)), size=32)
    with pytest.raises(ValueError, match="no pixel"):
        fs.fit(image, far, fs.Phong(), supersample=1)
