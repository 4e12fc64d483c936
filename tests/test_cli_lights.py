"""`fitshade fit --lights / --light-positions / --light-intensities`: a light for
each image, from files.

Renders come from data_synth (float64) as 16-bit linear PNGs; the fits of one
module share one compiled program (`layout="sphere"`: every light's images run
the same program). Malformed files are refused before JAX is imported.
"""

import glob
import json
import os
import pathlib

import numpy as np
import pytest
from helpers import SHARED, CompileCounter, run_cli

import data_synth as ds

SIZE = 96
SPHERE = (48.0, 48.0, 40.0)
SPHERE_FLAG = "48,48,40"
ALPHA = 30.0
# Towards each light, of several lengths (the record's light is the unit one).
# On this sphere the light 55 degrees off the view reaches fewer pixels than the
# others, by more than the padding of the pixel counts (19 % steps).
LIGHTS = [(-0.3, 0.4, 1.0), (1.0, 0.4, 2.0), (1.53, 0.56, 1.16), (-1.2, -0.6, 2.4)]


def _write(path, image):
    codes = ds.quantise(np.clip(image, 0, 1), 16)
    ds.write_png(path, codes, srgb=False, gamma=1.0)


def _render(light, seed, colour=1.0, specular=0.5, diffuse=(0.5, 0.3, 0.2),
            ambient=0.02):
    image = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, alpha=ALPHA,
                             specular=specular, diffuse=diffuse, ambient=ambient,
                             light=light, light_colour=colour, supersample=1)
    return ds.add_noise(image, 0.002, seed)


@pytest.fixture(scope="module")
def lit_set(tmp_path_factory):
    """A folder of four renders under four known lights, and their lights.txt
    (a count line, a comment, commas and spaces)."""
    folder = tmp_path_factory.mktemp("lit_set")
    for k, light in enumerate(LIGHTS):
        _write(folder / f"ball.{k:02d}.png", _render(light, seed=k))
    lines = ["4", "# x y z towards the light, one per image in name order"]
    lines += [f"{x}, {y}, {z}" if k % 2 else f"{x} {y}  {z}"
              for k, (x, y, z) in enumerate(LIGHTS)]
    lights = folder.parent / "lit_set_lights.txt"
    lights.write_text("\n".join(lines) + "\n\n")
    return folder, lights


def _records(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_each_image_is_fitted_under_its_own_light(capsys, tmp_path, lit_set):
    folder, lights = lit_set
    results = tmp_path / "results.jsonl"
    with CompileCounter() as compiled:
        status, _, err = run_cli(capsys, "fit", folder, "--sphere", SPHERE_FLAG,
                                 "--lights", lights, "--supersample", "1",
                                 "-o", results)
    assert status == 0, err
    # Every light's fit runs one program (none where an earlier test made it).
    assert compiled.fits <= 1
    records = _records(results)
    assert [os.path.basename(r["image"]) for r in records] == [
        f"ball.{k:02d}.png" for k in range(4)]
    for record, light in zip(records, LIGHTS):
        assert record["converged"] and record["identifiable"], record["reason"]
        # The truth within the fit's own error (noise sigma 0.002).
        assert abs(record["alpha"] - ALPHA) <= 3 * record["alpha_stderr"] + 1e-3 * ALPHA
        assert record["alpha_stderr"] < 0.02 * ALPHA
        np.testing.assert_allclose(record["light"], np.divide(light, np.linalg.norm(
            light)), atol=1e-6)
        np.testing.assert_allclose(record["specular"], 0.5, rtol=0.02)
        assert record["light_auto"] is False
        assert "light_intensity" not in record


def test_intensities_give_the_colours_per_unit_light(capsys, tmp_path):
    """Two images lit at (2, 2, 2) and (0.5, 0.5, 0.5): divided by those, their
    specular is the same (the material's), not 4x apart."""
    specular, diffuse = 0.2, (0.2, 0.12, 0.08)
    colours = (2.0, 0.5)
    for k, colour in enumerate(colours):
        _write(tmp_path / f"shot.{k}.png", _render(
            LIGHTS[k], seed=10 + k, colour=colour, specular=specular,
            diffuse=diffuse, ambient=0.01))
    lights = tmp_path / "lights.txt"
    lights.write_text("".join(f"{x},{y},{z}\n" for x, y, z in LIGHTS[:2]))
    intensities = tmp_path / "intensities.txt"
    intensities.write_text("2\n0.5 0.5 0.5\n")  # a grey value, then r g b
    results = tmp_path / "results.jsonl"
    status, _, err = run_cli(capsys, "fit", tmp_path / "shot.0.png",
                             tmp_path / "shot.1.png", "--sphere", SPHERE_FLAG,
                             "--lights", lights, "--light-intensities", intensities,
                             "--supersample", "1", "-o", results)
    assert status == 0, err
    first, second = _records(results)
    assert first["light_intensity"] == [2.0, 2.0, 2.0]
    assert second["light_intensity"] == [0.5, 0.5, 0.5]
    for record in (first, second):
        assert abs(record["alpha"] - ALPHA) <= 3 * record["alpha_stderr"] + 1e-3 * ALPHA
        np.testing.assert_allclose(record["specular"], specular, rtol=0.03)
        np.testing.assert_allclose(record["diffuse"], diffuse, rtol=0.03)
    # Undivided, the two would be 4x apart.
    np.testing.assert_allclose(first["specular"], second["specular"], rtol=0.03)


def test_a_count_that_does_not_match_fits_nothing(capsys, tmp_path, lit_set):
    folder, lights = lit_set
    results = tmp_path / "results.jsonl"
    # Five inputs (the folder's four and one again) for four lights.
    status, out, err = run_cli(capsys, "fit", folder, folder / "ball.00.png",
                               "--sphere", SPHERE_FLAG, "--lights", lights,
                               "-o", results)
    assert status == 2
    assert out == ""
    assert err.count("\n") == 1
    assert f"{lights}: lists 4 light directions for 5 images" in err
    assert not results.exists()


@pytest.mark.parametrize(("flag", "text", "line", "problem"), [
    ("--lights", "0.1 0.2 1\n\n0.3 0.1\n", 3, "expected 3 numbers"),
    ("--lights", "# two\n0.1 0.2 1\n0 0 0\n", 3, "the zero vector has no direction"),
    ("--lights", "0.1 0.2 1\n0.1 nan 1\n", 2, "'nan' is not finite"),
    ("--lights", "0.1 0.2 1\n0.1 0.2 one\n", 2, "'one' is not a number"),
    ("--lights", "3\n0.1 0.2 1\n0.1 0.2 1\n", 1, "expected 3 numbers"),
    ("--light-positions", "3 4 2\n3, 4\n", 2, "expected 3 numbers"),
    ("--light-intensities", "1 1 1\n0.5 0 0.5\n", 2, "must be > 0"),
    ("--light-intensities", "1 1\n1\n", 1, "expected 3 numbers"),
])
def test_a_malformed_line_is_named(capsys, tmp_path, lit_set, flag, text, line,
                                   problem):
    folder, _ = lit_set
    bad = tmp_path / "bad.txt"
    bad.write_text(text)
    status, out, err = run_cli(capsys, "fit", folder / "ball.00.png",
                               folder / "ball.01.png", "--sphere", SPHERE_FLAG,
                               flag, bad)
    assert status == 2
    assert out == ""
    assert err.count("\n") == 1
    assert err.startswith(f"fitshade: {bad}: line {line}: ")
    assert problem in err


def test_the_light_options_exclude_each_other(capsys, lit_set):
    folder, lights = lit_set
    status, _, err = run_cli(capsys, "fit", folder, "--lights", lights,
                             "--light", "0,0,1")
    assert status == 2
    assert err == "fitshade: --lights: give either --light or --lights, not both\n"


def test_help_teaches_the_file_format(capsys):
    status, out, _ = run_cli(capsys, "fit", "--help")
    assert status == 0
    for text in ("--lights FILE", "--light-positions FILE",
                 "--light-intensities FILE", "light files", "0.40, 0.48, 0.78"):
        assert text in out


UW_BALLS = str(SHARED / "real" / "uw_balls")


@pytest.mark.skipif(not os.path.isdir(UW_BALLS), reason="the real set is absent")
def test_the_grey_ball_set_counts_its_mask_as_an_image(capsys):
    """`gray.*.png` holds the mask too: 13 images for 12 lights."""
    images = sorted(glob.glob(f"{UW_BALLS}/gray.*.png"))
    status, _, err = run_cli(capsys, "fit", *images, "--lights",
                             f"{UW_BALLS}/lights.txt", "--sphere", "245.0,145.0,108.2")
    assert status == 2
    assert "lists 12 light directions for 13 images" in err


def test_each_image_under_its_own_point_light(capsys, tmp_path):
    positions = [(3.0, 4.0, 6.0), (-4.0, 2.0, 5.0)]
    paths = []
    for k, position in enumerate(positions):
        image = ds.add_noise(ds.render_sphere(
            SIZE, SIZE, sphere=SPHERE, alpha=ALPHA, specular=0.5,
            diffuse=(0.5, 0.3, 0.2), ambient=0.02, light_position=position,
            supersample=1), 0.002, 20 + k)
        paths.append(tmp_path / f"point.{k}.png")
        _write(paths[-1], image)
    listed = tmp_path / "positions.txt"
    listed.write_text("2\n" + "".join(f"{x} {y} {z}\n" for x, y, z in positions))
    results = tmp_path / "results.jsonl"
    status, _, err = run_cli(capsys, "fit", *paths, "--sphere", SPHERE_FLAG,
                             "--light-positions", listed, "--supersample", "1",
                             "-o", results)
    assert status == 0, err
    for record, position in zip(_records(results), positions):
        assert abs(record["alpha"] - ALPHA) <= 3 * record["alpha_stderr"] + 1e-3 * ALPHA
        assert record["light_position"] == list(position)
        # `light`: the unit direction from the sphere's centre towards the light.
        np.testing.assert_allclose(record["light"], np.divide(
            position, np.linalg.norm(position)), atol=1e-6)


@pytest.mark.skipif(not os.path.isdir(UW_BALLS), reason="the real set is absent")
def test_the_grey_balls_show_no_highlight_to_fit(capsys, tmp_path):
    """Three of the set's matte grey balls, each under its own light: fitted, and
    alpha not identifiable in any (exit status 3)."""
    picks = (0, 4, 8)
    text = pathlib.Path(UW_BALLS, "lights.txt").read_text()
    lines = [line for line in text.splitlines()
             if line.strip()]
    lights = tmp_path / "lights.txt"
    lights.write_text("".join(lines[k] + "\n" for k in picks))
    results = tmp_path / "results.jsonl"
    status, _, err = run_cli(capsys, "fit",
                             *(f"{UW_BALLS}/gray.{k:02d}.png" for k in picks),
                             "--lights", lights, "--sphere", "245.0,145.0,108.2",
                             "-o", results)
    assert status == 3, err
    records = _records(results)
    assert len(records) == 3
    for record, k in zip(records, picks):
        assert record["reason"] == "not_identifiable"
        assert not record["identifiable"]
        given = np.array(lines[k].split(), float)
        np.testing.assert_allclose(record["light"], given / np.linalg.norm(given),
                                   atol=1e-6)
