"""`fs.fit_joint` and `fitshade fit --joint`: one material fitted to many images of
one sphere, each under its own light.

The images are data_synth's float64 renders with noise, 10 images of 72 px: every
test uses that shape and count, so the joint fit compiles once and the per-image
fits (`layout="sphere"`) share one program.
"""

import glob
import json
import os
import pathlib

import numpy as np
import pytest
from helpers import SHARED, lights_round_the_view, run_cli

import data_synth as ds
import fitshade as fs

SIZE = 72
SPHERE = (36.0, 36.0, 30.0)
ALPHA = 120.0
NOISE = 0.005
COUNT = 10
UW_BALLS = str(SHARED / "real" / "uw_balls")


LIGHTS = lights_round_the_view(COUNT)


def _images(alphas, specular=0.5) -> np.ndarray:
    return np.stack([ds.add_noise(ds.render_sphere(
        SIZE, SIZE, sphere=SPHERE, alpha=a, specular=specular, diffuse=(0.5, 0.3, 0.2),
        ambient=0.02, light=light), NOISE, seed)
        for seed, (a, light) in enumerate(zip(alphas, LIGHTS))]).astype(np.float32)


def _scenes():
    return [fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(light))
            for light in LIGHTS]


@pytest.fixture(scope="module")
def one_material():
    return fs.fit_joint(_images([ALPHA] * COUNT), _scenes(), fs.Phong())


ODD = 4  # the image of another material


@pytest.fixture(scope="module")
def one_odd():
    alphas = [ALPHA] * COUNT
    alphas[ODD] = 30.0
    return fs.fit_joint(_images(alphas), _scenes(), fs.Phong())


def test_one_material_under_many_lights(one_material):
    result = one_material
    alpha, stderr = float(result.alpha), float(result.alpha_stderr)
    assert abs(alpha - ALPHA) < 3 * stderr
    # Many images determine alpha better than one: under 1 % here.
    assert stderr < 0.01 * ALPHA
    assert 0.2 < float(result.consistency) < 3
    assert bool(result.converged) and bool(result.identifiable)
    assert bool(result.adequate)
    assert result.reason == "converged"
    assert np.isnan(float(result.alpha_lower_bound))  # identified: no bound
    np.testing.assert_allclose(np.asarray(result.specular), 0.5, rtol=0.02)
    np.testing.assert_allclose(np.asarray(result.diffuse), (0.5, 0.3, 0.2),
                               rtol=0.02)
    np.testing.assert_allclose(np.asarray(result.ambient), 0.02, atol=0.003)
    np.testing.assert_allclose(np.asarray(result.image_rms), NOISE, rtol=0.15)
    assert np.asarray(result.z).shape == (COUNT,)


def test_an_image_of_another_material_is_flagged_and_named(one_odd):
    result = one_odd
    assert not bool(result.adequate) or float(result.consistency) > 4
    assert float(result.consistency) > 4
    assert not bool(result.converged)
    z = np.asarray(result.z)
    assert int(np.nanargmax(np.abs(z))) == ODD


def _write(path, image):
    ds.write_png(path, ds.quantise(np.clip(image, 0, 1), 16), srgb=False, gamma=1.0)


def test_a_faint_broad_highlight_is_identified_as_each_image_alone_identifies_it():
    # Its peak (ks = 0.02) is under 5σ of the noise, its signal over its pixels
    # well above: each image's own fit identifies alpha, and so must the joint
    # fit of all ten.
    result = fs.fit_joint(_images([20.0] * COUNT, specular=0.02), _scenes(),
                          fs.Phong())
    assert 0.02 < 5 * NOISE
    assert np.all(np.asarray(result.per_image.identifiable))
    assert bool(result.identifiable)
    assert abs(float(result.alpha) - 20.0) < 3 * float(result.alpha_stderr)
    assert float(result.alpha_stderr) < float(
        np.min(np.asarray(result.per_image.stderr.alpha)))


def test_joint_command_line_round_trip(capsys, tmp_path, one_material):
    images = _images([ALPHA] * COUNT)
    paths = []
    for k, image in enumerate(images):
        paths.append(tmp_path / f"ball.{k:02d}.png")
        _write(paths[-1], image)
    lights = tmp_path / "lights.txt"
    lights.write_text("".join(f"{x} {y} {z}\n" for x, y, z in LIGHTS))
    flags = ["--sphere", ",".join(f"{v:g}" for v in SPHERE), "--lights", lights,
             "--supersample", "1", "--model", "phong", "--joint"]
    status, out, err = run_cli(capsys, "fit", *paths, *flags, "--json")
    assert status == 0, err
    (line,) = out.splitlines()
    record = json.loads(line)
    assert record["images"] == COUNT
    for name in ("model", "alpha", "alpha_stderr", "specular", "diffuse",
                 "converged", "identifiable", "adequate", "reason", "consistency",
                 "rms", "seconds"):
        assert name in record
    assert record["converged"] and record["reason"] == "converged"
    assert record["alpha_lower_bound"] is None
    assert abs(record["alpha"] - ALPHA) < 3 * record["alpha_stderr"]
    assert [p["image"] for p in record["per_image"]] == [str(p) for p in paths]
    for entry, light in zip(record["per_image"], LIGHTS):
        assert set(entry) >= {"image", "alpha", "alpha_stderr", "converged",
                              "light", "rms"}
        np.testing.assert_allclose(entry["light"], light, atol=1e-5)
    # The text summary names the images that disagree most.
    status, out, _ = run_cli(capsys, "fit", *paths, *flags)
    assert status == 0 and "most in disagreement: " in out


def test_joint_without_a_light_per_image_is_a_usage_error(capsys, tmp_path):
    path = tmp_path / "ball.png"
    _write(path, _images([ALPHA] * COUNT)[0])
    status, out, err = run_cli(capsys, "fit", path, path, "--joint")
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "--joint needs a light" in err


@pytest.mark.skipif(not os.path.exists(f"{UW_BALLS}/chrome.mask.png"),
                    reason="the UW chrome ball photographs are not here")
@pytest.mark.skipif(os.environ.get("FITSHADE_REAL_TESTS") != "1",
                    reason="minutes on the CPU: set FITSHADE_REAL_TESTS=1")
def test_chrome_ball_has_no_finite_alpha(capsys):
    """A mirror: no finite exponent is right, and the honest answer is not
    converged."""
    paths = sorted(glob.glob(f"{UW_BALLS}/chrome.[0-9]*.png"))
    status, out, _ = run_cli(capsys, "fit", *paths, "--lights",
                             f"{UW_BALLS}/lights.txt", "--mask",
                             f"{UW_BALLS}/chrome.mask.png", "--joint", "--json")
    record = json.loads(out)
    assert status == 3 and not record["converged"]
    assert record["alpha_lower_bound"] is not None


@pytest.mark.skipif(not os.path.exists(f"{UW_BALLS}/chrome.mask.png"),
                    reason="the UW chrome ball photographs are not here")
@pytest.mark.skipif(os.environ.get("FITSHADE_REAL_TESTS") != "1",
                    reason="minutes on the CPU: set FITSHADE_REAL_TESTS=1")
def test_two_halves_of_the_lights_agree(capsys, tmp_path):
    """The chrome ball under the odd and under the even lights: the same verdict,
    and the same lower bound on alpha within 25 %."""
    paths = sorted(glob.glob(f"{UW_BALLS}/chrome.[0-9]*.png"))
    lights = (pathlib.Path(UW_BALLS) / "lights.txt").read_text().splitlines()
    records = []
    for half in (0, 1):
        light_file = tmp_path / f"lights-{half}.txt"
        light_file.write_text("".join(f"{line}\n" for line in lights[half::2]))
        status, out, _ = run_cli(capsys, "fit", *paths[half::2], "--lights",
                                 light_file, "--mask", f"{UW_BALLS}/chrome.mask.png",
                                 "--joint", "--json")
        records.append(json.loads(out))
    first, second = records
    assert first["reason"] == second["reason"] and not first["converged"]
    low, high = sorted([first["alpha_lower_bound"], second["alpha_lower_bound"]])
    assert high / low < 1.25


def test_model_auto_chooses_the_rendered_model():
    """`select_joint` on a Phong set: Phong by a wide BIC margin, and its result
    is the Phong joint fit's."""
    selection = fs.select_joint(_images([ALPHA] * COUNT), _scenes(), own_fits=False)
    assert selection.model == "phong" and selection.distinguishable
    assert selection.margin > 10
    assert set(selection.scores) == {"phong", "blinn"}
    assert abs(float(selection.best.alpha) - ALPHA) < 3 * float(
        selection.best.alpha_stderr)
    # Blinn's exponent for a Phong lobe is about four times Phong's.
    assert float(selection.results["blinn"].alpha) > 2.5 * ALPHA
