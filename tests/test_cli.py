"""Tests for the `fitshade` command line.

Most tests call `fitshade.cli.main(argv)` in the test process: a subprocess would
import JAX again (seconds each). Fits share one image shape, model and set of free
parameters wherever they can, so that JAX compiles the fit once for the module.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import OpenEXR
import pytest
from helpers import CompileCounter, run_cli

import data_synth as ds
from fitshade.cli import demo
from fitshade.images import read_image

SIZE = 96  # every fitted image has this shape: one compilation serves them all
FIELDS = (
    "image", "model", "alpha", "alpha_stderr", "specular", "diffuse", "ambient",
    "light", "sphere", "colorspace", "rms", "converged", "identifiable", "solver",
    "steps", "seconds", "supersample", "blur", "noise", "misfit", "adequate",
    "reason",
)


def _angle(a, b) -> float:
    a = np.asarray(a) / np.linalg.norm(a)
    b = np.asarray(b) / np.linalg.norm(b)
    return math.degrees(math.acos(np.clip(a @ b, -1, 1)))


def _write(folder, name, **params):
    case = ds.make_case(name, size=SIZE, **params)
    return str(ds.write_case(folder, case)), case.truth


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """data_synth PNGs of one shape, with their ground truth."""
    folder = tmp_path_factory.mktemp("synth")
    # Radii of 37.5 to 38.5 px keep the fit's padded pixel count, hence its
    # compilation, the same. Ambient light keeps colours off their bound of 0.
    srgb8 = dict(alpha=30, specular=(0.5, 0.4, 0.3), diffuse=(0.3, 0.2, 0.35),
                 ambient=0.02, light=(-0.3, 0.4, 1))
    return {
        "srgb8": _write(folder, "srgb8", **srgb8),
        "linear16": _write(folder, "linear16", alpha=60, specular=0.5,
                           diffuse=(0.2, 0.3, 0.2), ambient=0.01,
                           light=(0.5, -0.2, 1), sphere=(50.3, 45.8, 38.2), bits=16,
                           colorspace="linear"),
        # Point-sampled, for the tests that run many fits: one sample a pixel to
        # fit, not sixteen.
        "matte": _write(folder, "matte", specular=0.0, ambient=0.02,
                        light=(0.3, 0.2, 1), supersample=1),
        "point": _write(folder, "point", **srgb8, supersample=1),
    }


# ------------------------------------------------------------------ fitting files


def test_fit_recovers_alpha_light_and_sphere(files, capsys):
    path, truth = files["srgb8"]
    status, out, err = run_cli(capsys, "fit", path, "--json")
    assert status == 0, err
    record = json.loads(out)
    assert set(FIELDS) <= set(record)
    assert record["image"] == path and record["colorspace"] == "srgb"
    assert record["converged"] and record["identifiable"]
    assert record["reason"] == "converged"
    assert abs(record["alpha"] / truth["alpha"] - 1) < 0.03
    np.testing.assert_allclose(record["specular"], truth["specular"], atol=0.02)
    np.testing.assert_allclose(record["diffuse"], truth["diffuse"], atol=0.02)
    assert _angle(record["light"], truth["light"]) < 1.0
    assert abs(np.linalg.norm(record["light"]) - 1) < 1e-5
    assert np.all(np.abs(np.subtract(record["sphere"], truth["sphere"])) < 0.5)


def test_fit_16_bit_linear_and_summary(files, capsys):
    path, truth = files["linear16"]
    status, out, err = run_cli(capsys, "fit", path)
    assert status == 0, err
    assert path in out and "converged" in out and "linear" in out
    status, out, _ = run_cli(capsys, "fit", path, "--json")
    record = json.loads(out)
    assert record["colorspace"] == "linear"
    assert abs(record["alpha"] / truth["alpha"] - 1) < 0.03
    assert _angle(record["light"], truth["light"]) < 1.0


def test_model_auto_reports_its_selection(files, capsys):
    path, truth = files["point"]
    with CompileCounter() as compiled:
        status, out, err = run_cli(capsys, "fit", path, "--model", "auto", "--free",
                                   "auto", "--json")
    assert status == 0, err
    # Sixteen candidates, at most two fit programs: one for Phong and Blinn, one
    # for GGX and Beckmann.
    assert compiled.fits <= 2
    record = json.loads(out)
    selection = record["selection"]
    assert record["model"] == selection["choice"]["model"] == truth["model"]
    # Four models (Phong, Blinn, GGX, Beckmann) by four freedoms.
    assert len(selection["candidates"]) == 16
    assert sum(c["chosen"] for c in selection["candidates"]) == 1
    assert abs(record["alpha"] / truth["alpha"] - 1) < 0.03
    # The record is its chosen candidate's fit: the same alpha and flags.
    chosen = next(c for c in selection["candidates"] if c["chosen"])
    assert chosen["alpha"] == pytest.approx(record["alpha"], rel=1e-3)
    for flag in ("converged", "identifiable"):
        assert chosen[flag] == record[flag]


def test_no_highlight_exits_3_with_the_result(files, capsys):
    path, _ = files["matte"]
    for model in ("phong", "blinn", "auto"):
        status, out, _ = run_cli(capsys, "fit", path, "--json", "--model", model)
        assert status == 3, model
        record = json.loads(out)
        assert record["identifiable"] is False and record["converged"] is False
        assert record["reason"] == "not_identifiable"
        if model == "auto":
            # Phong and Blinn find no highlight. (A microfacet candidate, whose
            # diffuse term is a plastic's, may take a broad lobe for the
            # difference between that and this Lambertian sphere; it is not
            # chosen.)
            assert not any(c["identifiable"]
                           for c in record["selection"]["candidates"]
                           if c["model"] in ("phong", "blinn"))
            assert record["model"] in ("phong", "blinn")


def test_clipped_pixels_are_left_out(tmp_path, capsys):
    path, truth = _write(tmp_path, "bright", alpha=40, specular=1.5, ambient=0.02,
                         light=(0.4, 0.4, 1))
    status, out, err = run_cli(capsys, "fit", path, "--json")
    assert status == 0, err
    record = json.loads(out)
    assert record["clipped"] > 10
    assert abs(record["alpha"] / 40 - 1) < 0.03
    assert _angle(record["light"], truth["light"]) < 1.0


def test_many_files_one_bad_one_results_file(files, tmp_path, capsys):
    good, truth = files["srgb8"]
    other, _ = files["linear16"]
    missing = str(tmp_path / "missing.png")
    results = tmp_path / "results.jsonl"
    status, out, err = run_cli(capsys, "fit", good, missing, other, "--json",
                           "-o", results)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and missing in lines[0] and "no such file" in lines[0]
    printed = [json.loads(line) for line in out.splitlines()]
    assert [r["image"] for r in printed] == [good, other]
    written = [json.loads(line) for line in results.read_text().splitlines()]
    assert written == printed


def test_given_sphere_and_light_fit_together(files, capsys):
    path, truth = files["srgb8"]
    sphere = ",".join(str(v) for v in truth["sphere"])
    light = ",".join(str(v) for v in truth["light"])
    status, out, err = run_cli(capsys, "fit", path, path, "--sphere", sphere,
                           "--light", light, "--json")
    assert status == 0, err
    records = [json.loads(line) for line in out.splitlines()]
    assert len(records) == 2 and not records[0]["light_auto"]
    for record in records:
        assert abs(record["alpha"] / truth["alpha"] - 1) < 0.03
        assert _angle(record["light"], truth["light"]) < 1e-4


def test_render_then_fit_round_trip(tmp_path, capsys):
    out = tmp_path / "ball.png"
    # The files' radius (render's default is larger): the fit's compiled code is
    # theirs.
    status, text, err = run_cli(capsys, "render", "-o", out, "--size", SIZE,
                            "--sphere", f"{SIZE / 2},{SIZE / 2},{0.4 * SIZE}",
                            "--alpha", 50, "--light", "-0.3,0.4,1",
                            "--specular", "0.6,0.5,0.4")
    assert status == 0, err
    assert "wrote" in text and out.exists()
    status, text, err = run_cli(capsys, "fit", out, "--json")
    assert status == 0, err
    record = json.loads(text)
    assert abs(record["alpha"] / 50 - 1) < 0.03
    np.testing.assert_allclose(record["specular"], (0.6, 0.5, 0.4), atol=0.02)
    assert _angle(record["light"], (-0.3, 0.4, 1)) < 1.0


def test_rgba_alpha_is_a_coverage_mask(tmp_path, capsys):
    import png

    case = ds.make_case("rgba", size=SIZE, alpha=30, light=(0.2, 0.3, 1),
                        ambient=0.02)
    coverage = ds.coverage(SIZE, SIZE, case.truth["sphere"], 4)
    alpha = np.rint(coverage * 255).astype(np.uint8)
    rgba = np.concatenate([case.codes, alpha[..., None]], axis=-1)
    path = tmp_path / "rgba.png"
    with open(path, "wb") as f:
        png.Writer(SIZE, SIZE, alpha=True, greyscale=False).write(
            f, rgba.reshape(SIZE, -1)
        )
    status, out, err = run_cli(capsys, "fit", path, "--json")
    assert status == 0, err
    record = json.loads(out)
    assert abs(record["alpha"] / 30 - 1) < 0.03
    assert record["pixels"] <= np.count_nonzero(alpha == 255)


def test_greyscale_is_grey_rgb(tmp_path, capsys):
    case = ds.make_case("grey", size=SIZE, alpha=40, specular=0.5, diffuse=0.4,
                        ambient=0.02, light=(0.3, -0.2, 1))
    path = tmp_path / "grey.png"
    ds.write_png(path, case.codes[..., 0])
    status, out, err = run_cli(capsys, "fit", path, "--json")
    assert status == 0, err
    record = json.loads(out)
    assert abs(record["alpha"] / 40 - 1) < 0.03
    assert np.ptp(record["specular"]) < 1e-3 and np.ptp(record["diffuse"]) < 1e-3


def test_render_bits_colorspace_and_exr(tmp_path, capsys):
    png16 = tmp_path / "b.png"
    status, _, err = run_cli(capsys, "render", "-o", png16, "--size", "40x24", "--bits",
                         16, "--colorspace", "linear", "--model", "blinn")
    assert status == 0, err
    loaded = read_image(png16)
    assert loaded.bits == 16 and loaded.colorspace == "linear"
    assert loaded.shape == (24, 40)
    exr = tmp_path / "b.exr"
    status, _, err = run_cli(capsys, "render", "-o", exr, "--size", "40x24",
                         "--model", "blinn", "--supersample", 4)
    assert status == 0, err
    # Same scene: the linear 16-bit PNG matches the float file to a code step.
    np.testing.assert_allclose(read_image(exr).linear, loaded.linear, atol=2e-5)


# ---------------------------------------------------------- vectors with a minus


@pytest.mark.parametrize("form", ["split", "joined"])
def test_vector_values_may_start_with_a_minus(tmp_path, capsys, form):
    out = tmp_path / "left.png"
    light = ["--light", "-1,0,0.2"] if form == "split" else ["--light=-1,0,0.2"]
    status, _, err = run_cli(capsys, "render", "-o", out, "--size", 32, *light,
                         "--ambient", 0)
    assert status == 0, err
    image = read_image(out).linear
    # Lit from the left: the left half is the bright one.
    assert image[:, :16].sum() > 10 * image[:, 16:].sum()


def test_minus_values_reach_the_checks(tmp_path, capsys):
    status, _, err = run_cli(capsys, "render", "-o", tmp_path / "x.png", "--alpha",
                         "-2")
    assert status == 2 and err.startswith("fitshade: --alpha: must be > 0")
    status, _, err = run_cli(capsys, "fit", tmp_path / "none.png", "--sphere",
                         "-10,5,3")
    # The vector parsed; the sphere lies outside the image (or the file is missing).
    assert status == 2 and "none.png" in err


# -------------------------------------------------------------------- bad input


def _bad_files(folder):
    """Files that must each be refused, by name."""
    folder.mkdir(exist_ok=True)
    (folder / "a-folder.png").mkdir(exist_ok=True)
    (folder / "empty.png").write_bytes(b"")
    good = ds.make_case("good", size=32, light=(0, 0, 1))
    ds.write_png(folder / "good.png", good.codes)
    data = (folder / "good.png").read_bytes()
    (folder / "truncated.png").write_bytes(data[: len(data) // 2])
    (folder / "text.png").write_text("this is not an image\n")
    ds.write_png(folder / "one.png", np.zeros((1, 1, 3), np.uint8))
    ds.write_png(folder / "black.png", np.zeros((32, 32, 3), np.uint8))
    ds.write_png(folder / "white.png", np.full((32, 32, 3), 255, np.uint8))
    noise = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    ds.write_png(folder / "noise.png", noise)
    ds.write_png(folder / "grey.png", np.full((32, 32, 3), 90, np.uint8))
    for name, value in (("nan.exr", np.nan), ("inf.exr", np.inf)):
        pixels = np.full((16, 16), 0.5, np.float32)
        pixels[3, 4] = value
        header = {"compression": OpenEXR.ZIP_COMPRESSION,
                  "type": OpenEXR.scanlineimage}
        with OpenEXR.File(header, {"R": pixels, "G": pixels, "B": pixels}) as exr:
            exr.write(str(folder / name))
    return folder


BAD_FILES = {
    "missing.png": "no such file",
    "a-folder.png": "folder",
    "empty.png": "empty",
    "truncated.png": "truncated",
    "text.png": "not a PNG",
    "one.png": "too small",
    "black.png": "all black",
    "white.png": "all white",
    "noise.png": "no sphere",
    "grey.png": "no sphere",
    "nan.exr": "NaN or inf",
    "inf.exr": "NaN or inf",
}


@pytest.fixture(scope="module")
def bad_folder(tmp_path_factory):
    return _bad_files(tmp_path_factory.mktemp("bad"))


def _one_line(err, *words):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fitshade: ") and "Traceback" not in err
    for word in words:
        assert word in lines[0], (word, lines[0])


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_file_is_one_line_exit_2(bad_folder, name, capsys):
    path = bad_folder / name
    results = bad_folder / f"{name}.jsonl"
    results.write_text("a stale result\n")
    status, out, err = run_cli(capsys, "fit", path, "-o", results)
    assert status == 2 and out == ""
    _one_line(err, str(path), BAD_FILES[name])
    # Exactly this run's results: none, replacing whatever the file held.
    assert results.read_text() == ""


@pytest.mark.parametrize(
    "sphere, words",
    [("40,16,10", "too little of the sphere"), ("100,100,5", "lies outside"),
     ("16,16,-4", "radius must be > 0"), ("16,16,1", "too small")],
)
def test_bad_given_sphere(bad_folder, sphere, words, capsys):
    status, out, err = run_cli(capsys, "fit", bad_folder / "good.png", "--sphere",
                           sphere)
    assert status == 2 and out == ""
    _one_line(err, words)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["fit", "x.png", "--light", "1,2"], ["--light", "X,Y,Z", "'1,2'"]),
        (["fit", "x.png", "--light", "0,0,0"], ["--light", "zero vector"]),
        (["fit", "x.png", "--light", "1,a,2"], ["--light", "numbers"]),
        (["fit", "x.png", "--light", "1,nan,2"], ["--light", "finite"]),
        (["fit", "x.png", "--sphere", "1,2"], ["--sphere", "CX,CY,R"]),
        (["fit", "x.png", "--model", "cook"], ["--model", "'cook'", "phong"]),
        (["fit", "x.png", "--free", "rgbx"], ["--free", "'rgbx'"]),
        (["fit", "x.png", "--solver", "adam"], ["--solver", "'adam'", "dogleg"]),
        (["fit", "x.png", "--colorspace", "xyz"], ["--colorspace", "'xyz'"]),
        (["fit"], ["IMAGE", "required"]),
        (["fit", "x.png", "--bogus"], ["--bogus", "unknown option"]),
        (["fit", "x.png", "-o", "/no/such/folder/r.jsonl"], ["-o", "does not exist"]),
        (["render", "-o", "OUT.png", "--alpha", "0"], ["--alpha", "> 0"]),
        (["render", "-o", "OUT.png", "--alpha", "-1"], ["--alpha", "> 0"]),
        (["render", "-o", "OUT.png", "--alpha", "nan"], ["--alpha", "finite"]),
        (["render", "-o", "OUT.png", "--alpha", "inf"], ["--alpha", "finite"]),
        (["render", "-o", "OUT.png", "--specular", "1,2"], ["--specular"]),
        (["render", "-o", "OUT.png", "--diffuse", "-0.1"], ["--diffuse", ">= 0"]),
        (["render", "-o", "OUT.png", "--size", "0"], ["--size"]),
        (["render", "-o", "OUT.png", "--bits", "12"], ["--bits"]),
        (["render", "-o", "OUT.tif"], ["-o", ".tif"]),
        (["render"], ["--out", "required"]),
        (["convert", "--alpha", "0"], ["--alpha", "> 0"]),
        (["convert", "--alpha", "-3"], ["--alpha", "> 0"]),
        (["convert", "--alpha", "nan"], ["--alpha", "finite"]),
        (["convert", "--alpha", "inf"], ["--alpha", "finite"]),
        (["convert", "--alpha", "10", "--light-angle", "95"], ["--light-angle"]),
        (["convert", "--alpha", "10", "--to", "ward"], ["--to", "'ward'"]),
        (["frobnicate"], ["unknown command", "'frobnicate'"]),
        ([], ["no command"]),
    ],
)
def test_bad_usage_is_one_line_exit_2(tmp_path, capsys, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    status, out, err = run_cli(capsys, *argv)
    assert status == 2 and out == ""
    _one_line(err, *words)
    assert os.listdir(tmp_path) == []


def test_bench_without_its_module_is_one_line(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "fitshade.bench", None)
    status, out, err = run_cli(capsys, "bench")
    assert status == 2
    _one_line(err, "bench")


def test_bench_help_comes_from_its_module(capsys):
    pytest.importorskip("fitshade.bench")
    status, out, _ = run_cli(capsys, "bench", "--help")
    assert status == 0 and "--quick" in out


# --------------------------------------------------------------- convert, demo


def test_convert_phong_to_blinn(capsys):
    status, out, err = run_cli(capsys, "convert", "--alpha", 30, "--json")
    assert status == 0, err
    record = json.loads(out)
    assert record["folklore_alpha"] == 120 and record["half_angle_alpha"] == 120
    # Above the 4·cos(θ/2) law, by about 2 % at this exponent (DESIGN.md).
    assert 1.0 < record["equivalent_alpha"] / 120 < 1.05
    assert record["rms"] < 0.05 and record["converged"]
    status, out, _ = run_cli(capsys, "convert", "--alpha", 30)
    assert status == 0
    assert "folklore" in out and "4*cos(theta/2)" in out
    assert f"{record['equivalent_alpha']:.4g}" in out


def test_convert_to_the_same_model_is_the_identity(capsys):
    status, out, _ = run_cli(capsys, "convert", "--alpha", 7, "--from", "blinn",
                         "--to", "blinn", "--json")
    assert status == 0 and json.loads(out)["equivalent_alpha"] == 7


def test_demo_writes_its_picture(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(demo, "DEMO_SIZE", SIZE)  # the fits' shape: no new compile
    status, out, err = run_cli(capsys, "demo", "--out", tmp_path)
    assert status == 0, err
    picture = read_image(tmp_path / "fitshade-demo.png")
    assert picture.shape == (SIZE, 4 * SIZE + 3 * 4)
    assert "true  phong" in out and "fit   blinn" in out and "equivalent" in out
    fitted = float(out.split("fit   phong")[1].split()[0])
    assert abs(fitted / demo.DEMO_ALPHA - 1) < 0.03


# ---------------------------------------------------------------- end to end


def _console(*argv, env=None):
    script = os.path.join(os.path.dirname(sys.executable), "fitshade")
    return subprocess.run([script, *map(str, argv)], capture_output=True, text=True,
                          timeout=120, env=env)


def test_console_script_help_is_fast_and_does_not_import_jax():
    code = ("import sys; from fitshade.cli import main; status = main(['fit', "
            "'--help']); print(status, 'jax' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True,
                            text=True, timeout=60)
    assert result.stdout.strip().endswith("0 False"), result.stderr
    for word in ("--light", "auto", "alpha < 1", "JSON Lines", "exit status"):
        assert word in result.stdout


def test_console_script_end_to_end(bad_folder, tmp_path):
    # A bad file through the real entry point: one line, no traceback.
    result = _console("fit", bad_folder / "text.png")
    assert result.returncode == 2 and result.stdout == ""
    _one_line(result.stderr, "text.png")
    # A render through `python -m fitshade` fills the compilation cache.
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    env.pop("FITSHADE_NO_CACHE", None)
    out = tmp_path / "small.png"
    result = subprocess.run(
        [sys.executable, "-m", "fitshade", "render", "-o", str(out), "--size", "16"],
        capture_output=True, text=True, timeout=120, env=env,
    )
    assert result.returncode == 0, result.stderr
    assert out.exists() and result.stderr == ""
    assert os.listdir(tmp_path / "cache" / "fitshade" / "jax")
