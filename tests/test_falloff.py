"""Point lights with inverse-square falloff: rendering against data_synth's float64
reference, the fit with and without the falloff, and the command line's checks."""

import numpy as np
import pytest
from helpers import MATERIAL, run_cli

import data_synth as ds
import fitshade as fs
from fitshade.images import read_image
from fitshade.models import model_named

_SIZE = 96
_ALPHA = 30.0
# A lamp about 5 radii away: irradiance over the visible half varies by about ±50 %.
_SPHERE = (48.0, 47.0, 40.0)
_LAMP = (2.0, 2.5, 4.0)  # |_LAMP| ≈ 5.1 radii from the sphere's centre
_PINHOLE_CENTRE = (0.3, -0.2, -4.5)
_PINHOLE_LAMP = (2.5, 2.0, -1.0)  # ≈ 4.6 radii from the sphere's centre
_FOV = 40.0

_CAMERAS = {
    "orthographic": (
        dict(sphere=_SPHERE, light_position=_LAMP),
        lambda falloff: fs.Scene(_SIZE, _SIZE, fs.Sphere(*_SPHERE),
                                 light=fs.Point(_LAMP, falloff=falloff))),
    "pinhole": (
        dict(camera="pinhole", fov=_FOV, sphere_centre=_PINHOLE_CENTRE,
             light_position=_PINHOLE_LAMP),
        lambda falloff: fs.Scene(_SIZE, _SIZE, fs.SphereAt(_PINHOLE_CENTRE),
                                 camera=fs.Pinhole(_FOV),
                                 light=fs.Point(_PINHOLE_LAMP, falloff=falloff))),
}


def _interior(camera_kwargs):
    if "sphere" in camera_kwargs:
        return ds.interior_mask(_SIZE, _SIZE, camera_kwargs["sphere"], margin=1.5)
    return ds.interior_mask(_SIZE, _SIZE, margin=1.5, camera="pinhole", fov=_FOV,
                            sphere_centre=_PINHOLE_CENTRE)


@pytest.mark.parametrize("model", ("phong", "blinn"))
@pytest.mark.parametrize("camera", tuple(_CAMERAS))
def test_render_matches_the_reference_with_inverse_square_falloff(camera, model):
    reference_kwargs, scene = _CAMERAS[camera]
    kwargs = dict(model=model, alpha=_ALPHA, **MATERIAL, **reference_kwargs)
    reference = ds.render_sphere(_SIZE, _SIZE, falloff="inverse-square", **kwargs)
    ours = np.asarray(fs.render(scene("inverse-square"),
                                fs.Material(_ALPHA, **MATERIAL), model_named(model)))
    interior = _interior(reference_kwargs)
    assert interior.sum() > 2000
    # float32 against float64: relative to the brightest pixel.
    error = np.abs(ours - reference)[interior].max() / reference.max()
    assert error <= 1e-5
    # The falloff is a real change: without it the renders differ by tens of percent.
    plain = ds.render_sphere(_SIZE, _SIZE, **kwargs)
    assert np.abs(plain - reference)[interior].max() / reference.max() > 0.1


def test_the_reference_falloff_is_one_at_the_centre_and_inverse_square():
    # A diffuse sphere lit from the viewer's side, orthographic: the pixel at the
    # sphere's centre is the surface point (0, 0, 1), d = |lamp − (0, 0, 1)|.
    lamp = (0.0, 0.0, 5.0)
    kwargs = dict(sphere=(32.0, 32.0, 20.0), model="phong", alpha=10.0, specular=0.0,
                  diffuse=1.0, light_position=lamp)
    plain = ds.render_sphere(64, 64, **kwargs)
    lamp_lit = ds.render_sphere(64, 64, falloff="inverse-square", **kwargs)
    np.testing.assert_allclose(lamp_lit[31, 31] / plain[31, 31], (5.0 / 4.0) ** 2,
                               rtol=2e-3)  # the pixel centre is 0.5 px off the axis


@pytest.fixture(scope="module")
def lamp_images():
    """Noisy 16-bit-like images of a sphere lit by a lamp with inverse-square
    falloff, per camera."""
    images = {}
    for seed, (camera, (reference_kwargs, _)) in enumerate(_CAMERAS.items()):
        linear = ds.render_sphere(_SIZE, _SIZE, model="phong", alpha=_ALPHA,
                                  falloff="inverse-square", **MATERIAL,
                                  **reference_kwargs)
        noisy = ds.add_noise(linear, 2e-3, seed=seed)
        images[camera] = noisy.astype(np.float32)
    return images


@pytest.mark.parametrize("camera", tuple(_CAMERAS))
def test_fit_with_inverse_square_falloff_recovers_alpha(lamp_images, camera):
    scene = _CAMERAS[camera][1]
    image = lamp_images[camera]
    lamp = fs.fit(image, scene("inverse-square"), fs.Phong(), supersample=1)
    alpha, stderr = float(lamp.material.alpha), float(lamp.stderr.alpha)
    assert bool(lamp.converged)
    assert abs(alpha - _ALPHA) <= 3 * stderr
    assert stderr < 0.01 * _ALPHA
    np.testing.assert_allclose(np.asarray(lamp.material.specular),
                               MATERIAL["specular"], rtol=0.02)


def test_fit_without_the_falloff_of_a_lamp_is_biased(lamp_images):
    # The lamp of the image above taken for one without falloff (one camera: each
    # fit compiles a program of its own): alpha comes out low by many of the right
    # fit's standard errors, and the fit does not call itself converged.
    scene = _CAMERAS["orthographic"][1]
    image = lamp_images["orthographic"]
    lamp = fs.fit(image, scene("inverse-square"), fs.Phong(), supersample=1)
    plain = fs.fit(image, scene("none"), fs.Phong(), supersample=1)
    bias = float(plain.material.alpha) - _ALPHA
    assert bias < -0.05 * _ALPHA
    assert abs(bias) > 10 * float(lamp.stderr.alpha)
    assert not bool(plain.converged)


def test_point_rejects_an_unknown_falloff():
    with pytest.raises(ValueError, match="falloff must be one of"):
        fs.Point((0.0, 0.0, 5.0), falloff="linear")
    assert fs.Point((0.0, 0.0, 5.0)).falloff == "none"


def test_render_and_fit_with_falloff_on_the_command_line(capsys, tmp_path):
    out = tmp_path / "lamp.exr"
    lamp = ",".join(map(str, _LAMP))
    sphere = ",".join(map(str, _SPHERE))
    status, _, err = run_cli(capsys, "render", "-o", out, "--size", _SIZE,
                             "--sphere", sphere, "--light-position", lamp,
                             "--falloff", "inverse-square", "--alpha", _ALPHA,
                             "--specular", "0.5,0.4,0.3", "--diffuse", "0.3,0.2,0.35",
                             "--ambient", 0, "--supersample", 1)
    assert status == 0, err
    reference = ds.render_sphere(_SIZE, _SIZE, sphere=_SPHERE, model="phong",
                                 alpha=_ALPHA, specular=(0.5, 0.4, 0.3),
                                 diffuse=(0.3, 0.2, 0.35), light_position=_LAMP,
                                 falloff="inverse-square")
    rendered = read_image(out).linear
    interior = ds.interior_mask(_SIZE, _SIZE, _SPHERE, margin=1.5)
    assert np.abs(rendered - reference)[interior].max() <= 1e-5 * reference.max()
    status, out_text, err = run_cli(capsys, "fit", out, "--sphere", sphere,
                                    "--light-position", lamp, "--falloff",
                                    "inverse-square", "--supersample", 1, "--json")
    assert status == 0, err
    import json

    record = json.loads(out_text)
    assert abs(record["alpha"] / _ALPHA - 1) < 1e-3


@pytest.mark.parametrize("argv", [
    ("render", "-o", "x.png", "--falloff", "inverse-square"),
    ("render", "-o", "x.png", "--light", "0,0,1", "--falloff", "inverse-square"),
    ("fit", "x.png", "--light", "0,0,1", "--falloff", "inverse-square"),
    ("fit", "x.png", "--falloff", "none"),
    ("fit", "x.png", "--light-position", "0,0,5", "--falloff", "linear"),
])
def test_falloff_needs_a_point_light_and_a_known_name(capsys, tmp_path, argv):
    status, out, err = run_cli(capsys, *(str(tmp_path / a) if a == "x.png" else a
                                         for a in argv))
    assert status == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert "--falloff" in err
    assert "Traceback" not in err


def test_help_says_which_falloff_a_real_lamp_needs(capsys):
    for command in ("fit", "render"):
        status, out, _ = run_cli(capsys, command, "--help")
        assert status == 0
        text = " ".join(out.split())
        assert "inverse-square (a real lamp" in text
        assert "POV-Ray's point lights" in text
