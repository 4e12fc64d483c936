"""The command line with the pinhole camera: render -> fit round trips, --sphere
auto with --fov, and the bad combinations of camera, sphere and light options.

Fits are few (each compiles): one point-lit image, fitted with its sphere given and
found, and one under a directional light fitted with everything found.
"""

import json

import numpy as np
import pytest
from helpers import run_cli

import data_synth as ds
from fitshade.images import read_image

FOV = 40.0
CENTRE = (0.9, -0.5, -7.0)  # off the axis: the outline is an ellipse
LIGHT_POSITION = (3.0, 4.0, 2.0)
SIZE = (128, 96)
ALPHA = 30.0


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A point-sampled 16-bit linear pinhole render with a point light, written by
    `fitshade render`."""
    from fitshade import cli

    path = tmp_path_factory.mktemp("pinhole") / "pinhole.png"

    status = cli.main([
        "render", "-o", str(path), "--fov", str(FOV),
        "--sphere-centre", ",".join(map(str, CENTRE)),
        "--light-position", ",".join(map(str, LIGHT_POSITION)),
        "--size", f"{SIZE[0]}x{SIZE[1]}", "--bits", "16", "--colorspace", "linear",
        "--supersample", "1", "--alpha", str(ALPHA), "--specular", "0.5",
        "--diffuse", "0.5,0.3,0.2", "--ambient", "0.05",
    ])
    assert status == 0
    return path


def test_render_matches_the_reference(rendered):
    kd = np.array([0.5, 0.3, 0.2])
    reference = ds.render_sphere(
        *SIZE, camera="pinhole", fov=FOV, sphere_centre=CENTRE,
        light_position=LIGHT_POSITION, alpha=ALPHA, specular=0.5, diffuse=kd,
        ambient=0.05 * kd, supersample=1,
    )
    image = read_image(rendered).linear
    # 16-bit codes: half a step is 7.6e-6; float32 shading adds a little.
    assert np.max(np.abs(image - reference)) < 1e-4


@pytest.mark.parametrize("sphere", ["given", "auto"])
def test_fit_round_trip(capsys, tmp_path, rendered, sphere):
    extra = (("--sphere-centre", ",".join(map(str, CENTRE))) if sphere == "given"
             else ("--sphere", "auto"))
    results = tmp_path / "results.jsonl"
    status, out, err = run_cli(capsys, "fit", rendered, "--fov", FOV, "-o", results,
                               "--light-position", ",".join(map(str, LIGHT_POSITION)),
                               *extra)
    assert status == 0, err
    # The summary names the camera and the light; -o has the JSON record.
    assert "pinhole camera fov 40 deg" in out
    assert "point light at 3.00,4.00,2.00" in out
    (record,) = [json.loads(line) for line in results.read_text().splitlines()]
    assert record["converged"] and record["identifiable"]
    assert abs(record["alpha"] - ALPHA) < 0.005 * ALPHA
    assert record["camera"] == {"kind": "pinhole", "fov": FOV}
    assert record["light_position"] == list(LIGHT_POSITION)
    assert record["supersample"] == 1
    assert record["sphere_auto"] is (sphere == "auto")
    np.testing.assert_allclose(record["sphere_centre"], CENTRE, atol=0.02)
    # `light`: the unit direction from the sphere's centre towards the light.
    towards = np.subtract(LIGHT_POSITION, CENTRE)
    np.testing.assert_allclose(record["light"], towards / np.linalg.norm(towards),
                               atol=1e-3)
    # `sphere`: the smallest circle around the outline, in pixels.
    cover = ds.coverage(*SIZE, supersample=1, camera="pinhole", fov=FOV,
                        sphere_centre=CENTRE)
    rows, cols = np.nonzero(cover > 0)
    cx, cy, r = record["sphere"]
    assert np.all(np.hypot(cols + 0.5 - cx, rows + 0.5 - cy) < r + 0.1)
    assert r < 0.5 * (cols.max() - cols.min() + 2)


def test_fit_finds_a_directional_light_and_the_sampling(capsys, tmp_path):
    # --light auto with --fov: a directional light, estimated and then fitted;
    # --supersample auto reads the 3x3 sampling off the elliptical outline.
    light = np.array([-0.3, 0.4, 1.0])
    path = tmp_path / "directional.png"
    status, _, err = run_cli(
        capsys, "render", "-o", path, "--fov", 50, "--sphere-centre", "-0.8,0.4,-6",
        "--light", ",".join(map(str, light)), "--size", f"{SIZE[0]}x{SIZE[1]}",
        "--bits", 16, "--colorspace", "linear", "--supersample", 3, "--alpha", 40)
    assert status == 0, err
    status, out, err = run_cli(capsys, "fit", path, "--fov", 50, "--json")
    assert status == 0, err
    record = json.loads(out)
    assert record["converged"] and record["light_auto"] and record["sphere_auto"]
    assert record["light_position"] is None and record["supersample"] == 3
    assert abs(record["alpha"] - 40) < 0.005 * 40
    cosine = np.dot(record["light"], light / np.linalg.norm(light))
    assert np.degrees(np.arccos(min(cosine, 1.0))) < 0.5
    np.testing.assert_allclose(record["sphere_centre"], (-0.8, 0.4, -6), atol=0.02)


def test_a_given_sphere_outside_the_image_is_an_error(capsys, rendered):
    # Found while preparing the image, before any fit.
    status, _, err = run_cli(capsys, "fit", rendered, "--fov", FOV,
                             "--sphere-centre", "5,0,-6", "--light", "0,0,1")
    assert status == 2
    assert "outside" in err and "\n" not in err.strip()


def _usage(capsys, *argv):
    status, out, err = run_cli(capsys, *argv)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("command", ["render", "fit"])
@pytest.mark.parametrize(
    "options, words",
    [
        (("--fov", "0"), "--fov: must be from 0.5 to 179 degrees"),
        (("--fov", "180"), "--fov: must be from 0.5 to 179 degrees"),
        (("--fov", "-20"), "--fov: must be from 0.5 to 179 degrees"),
        (("--fov", "40", "--sphere-centre", "0,0,3"), "behind the camera"),
        (("--fov", "40", "--sphere-centre", "0,0,-0.5"), "inside the sphere"),
        (("--light", "0,0,1", "--light-position", "1,2,3"), "not both"),
        (("--sphere-centre", "0,0,-5"), "--sphere-centre: needs --fov"),
        (("--fov", "40", "--sphere", "10,10,5"), "--sphere: CX,CY,R is the"),
        (("--fov", "40", "--sphere-centre", "0,0,-5", "--light-position",
          "0.2,0,-5.5"), "--light-position: 0.200,0.000,-5.500 lies inside the"),
        (("--light-position", "0.2,0.3,0.1"), "lies inside the sphere"),
    ],
    ids=["fov0", "fov180", "fov-neg", "behind", "camera-inside", "two-lights",
         "centre-no-fov", "circle-with-fov", "light-inside-pinhole",
         "light-inside-ortho"],
)
def test_bad_camera_options(capsys, tmp_path, command, options, words):
    target = (["-o", str(tmp_path / "x.png")] if command == "render"
              else [str(tmp_path / "missing.png")])
    assert words in _usage(capsys, command, *target, *options)


def test_light_inside_a_found_sphere_names_the_file(capsys, rendered):
    line = _usage(capsys, "fit", rendered, "--fov", FOV, "--light-position",
                  ",".join(map(str, CENTRE)))
    assert str(rendered) in line and "inside the sphere" in line


@pytest.mark.parametrize("command", ["render", "fit"])
def test_help_explains_the_pinhole_camera(capsys, command):
    status, out, _ = run_cli(capsys, command, "--help")
    assert status == 0
    text = " ".join(out.split())
    for words in ("--fov DEG", "--sphere-centre X,Y,Z", "--light-position X,Y,Z",
                  "looking along -z", "f = (W/2)/tan(DEG/2)", "relative to the camera"):
        assert words in text, words
    if command == "fit":
        assert "--light auto estimates a directional light" in text
        assert "sphere_centre" in text and "light_position" in text


def test_convert_help_states_its_assumptions(capsys):
    status, out, _ = run_cli(capsys, "convert", "--help")
    assert status == 0
    text = " ".join(out.split())
    assert "directional light" in text and "distant (orthographic) viewer" in text
