"""`fit_joint(..., free_light=True)` and `fitshade fit --joint --free light`: each
image's light refined within the joint fit.

Twelve data_synth renders of 72 px, three of them given a light 1–2° off the one
they were rendered under (`data_synth.photo.perturb_light`). Every test uses that
shape and count, so each kind of joint fit compiles once.
"""

import json

import numpy as np
import pytest
from helpers import lights_round_the_view, run_cli

import data_synth as ds
import fitshade as fs
from data_synth import photo

SIZE = 72
SPHERE = (36.0, 36.0, 30.0)
ALPHA = 120.0
NOISE = 0.005
COUNT = 12
OFF = {2: 1.0, 5: 1.5, 9: 2.0}  # image: degrees its given light is off


TRUTH = np.array(lights_round_the_view(COUNT))
GIVEN = np.array([photo.perturb_light(light, OFF[k], k) if k in OFF else light
                  for k, light in enumerate(TRUTH)])


def _degrees(a, b) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


@pytest.fixture(scope="module")
def images() -> np.ndarray:
    return np.stack([ds.add_noise(ds.render_sphere(
        SIZE, SIZE, sphere=SPHERE, alpha=ALPHA, specular=0.5,
        diffuse=(0.5, 0.3, 0.2), ambient=0.02, light=tuple(light)), NOISE, seed)
        for seed, light in enumerate(TRUTH)]).astype(np.float32)


def _scenes():
    return [fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(light))
            for light in GIVEN]


def test_refined_lights_recover_the_true_ones_and_alpha(images):
    result = fs.fit_joint(images, _scenes(), fs.Phong(), free_light=True)
    refined = np.asarray(result.light, np.float64)
    # Every refined light within 0.3 degrees of the one the image was rendered
    # under; the moved ones moved by about their error.
    assert np.all(_degrees(refined, TRUTH) < 0.3)
    moved = np.asarray(result.light_moved, np.float64)
    for k, degrees in OFF.items():
        assert abs(moved[k] - degrees) < 0.3
    assert np.all(np.delete(moved, list(OFF)) < 0.3)
    np.testing.assert_allclose(moved, _degrees(refined, GIVEN), atol=1e-3)
    alpha, stderr = float(result.alpha), float(result.alpha_stderr)
    assert abs(alpha - ALPHA) < 3 * stderr
    assert float(result.consistency) < 4 and result.reason == "converged"


def test_lights_held_off_bias_alpha_or_disagree(images):
    result = fs.fit_joint(images, _scenes(), fs.Phong())
    alpha, stderr = float(result.alpha), float(result.alpha_stderr)
    assert (abs(alpha - ALPHA) > 2 * stderr or float(result.consistency) > 4
            or not bool(result.adequate))
    np.testing.assert_allclose(np.asarray(result.light_moved), 0)


def test_free_light_on_the_command_line(capsys, tmp_path, images):
    paths = []
    for k, image in enumerate(images):
        paths.append(tmp_path / f"ball.{k:02d}.png")
        ds.write_png(paths[-1], ds.quantise(np.clip(image, 0, 1), 16), srgb=False,
                     gamma=1.0)
    lights = tmp_path / "lights.txt"
    lights.write_text("".join(f"{x} {y} {z}\n" for x, y, z in GIVEN))
    flags = ["--sphere", ",".join(f"{v:g}" for v in SPHERE), "--lights", lights,
             "--supersample", "1", "--blur", "0", "--model", "phong", "--joint",
             "--free", "light"]
    status, out, err = run_cli(capsys, "fit", *paths, *flags, "--json")
    assert status == 0, err
    record = json.loads(out)
    refined = np.array([p["light"] for p in record["per_image"]])
    assert np.all(_degrees(refined, TRUTH) < 0.3)
    moved = [p["light_moved"] for p in record["per_image"]]
    assert all(abs(moved[k] - d) < 0.3 for k, d in OFF.items())
    assert abs(record["alpha"] - ALPHA) < 3 * record["alpha_stderr"]


def test_free_light_needs_joint(capsys, tmp_path, images):
    path = tmp_path / "ball.png"
    ds.write_png(path, ds.quantise(np.clip(images[0], 0, 1), 16), srgb=False,
                 gamma=1.0)
    status, out, err = run_cli(capsys, "fit", path, "--light", "0,0,1", "--free",
                               "light")
    assert status == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "--free light" in err
