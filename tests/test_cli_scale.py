"""The command at scale: folders and lists of files, input order, a bad file among
good ones, batched fits equal to single ones, photo-sized images fitted binned.

Fits run in this process on one small image shape (one compilation for the
module), apart from the binned image and its full-resolution reference.
"""

import contextlib
import io
import json
import threading
import time

import numpy as np
import pytest
from helpers import run_cli, same_fit

import data_synth as ds
from fitshade.cli import inputs, pipeline, progress, reduce
from fitshade.cli.errors import Failure
from fitshade.images import LoadedImage

SIZE = 64
SPHERE = (32.0, 32.0, 27.0)
LIGHT = (-0.3, 0.4, 1.0)
GIVEN = ["--sphere", ",".join(map(str, SPHERE)), "--light", ",".join(map(str, LIGHT))]
ALPHAS = (12.0, 25.0, 50.0, 100.0, 18.0)


@pytest.fixture(autouse=True)
def _no_cache(monkeypatch):
    monkeypatch.setenv("FITSHADE_NO_CACHE", "1")


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    """A folder of point-sampled 16-bit balls (names not in alpha order), with a
    text file and a subfolder that are not images."""
    folder = tmp_path_factory.mktemp("shots")
    for k, alpha in enumerate(ALPHAS):
        case = ds.make_case(f"ball{k}", size=SIZE, alpha=alpha, sphere=SPHERE,
                            light=LIGHT, ambient=0.02, supersample=1, noise=0.003,
                            seed=k, bits=16)
        ds.write_png(folder / f"ball{k}.png", case.codes)
    (folder / "notes.txt").write_text("not an image")
    (folder / "sub.png").mkdir()
    return folder


def _paths(folder):
    return [str(folder / f"ball{k}.png") for k in range(len(ALPHAS))]


def _records(out):
    return [json.loads(line) for line in out.splitlines()]


# ------------------------------------------------------------------ the inputs


def test_a_folder_is_its_images_sorted(shots):
    assert inputs.image_paths([str(shots)], None) == _paths(shots)


def test_a_list_skips_blank_lines_and_keeps_order(shots, tmp_path):
    listed = list(reversed(_paths(shots)))
    listing = tmp_path / "list.txt"
    listing.write_text("\n" + "\n\n".join(listed) + "\n  \n")
    first = _paths(shots)[0]
    assert inputs.image_paths([first], str(listing)) == [first, *listed]


def test_inputs_that_name_nothing_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    results = tmp_path / "r.jsonl"
    for argv, words in (
        (["fit", str(tmp_path / "empty"), "-o", str(results)],
         ["empty", "folder with no images"]),
        (["fit", "--files-from", str(tmp_path / "missing.txt")],
         ["missing.txt", "cannot read"]),
        (["fit"], ["IMAGE", "required"]),
    ):
        status, out, err = run_cli(capsys, *argv)
        assert status == 2 and out == ""
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err
        assert all(word in lines[0] for word in words), lines[0]
    assert results.read_text() == ""  # the folder was this run's only input


def test_prepared_comes_back_in_input_order():
    """Threads that finish out of order still hand the results back in order,
    and a Failure is that path's result."""
    def prepare(delay):
        time.sleep(delay)
        if delay == 0.0:
            raise Failure("x", "bad")
        return threading.get_ident()

    delays = [0.03, 0.0, 0.02, 0.01, 0.0, 0.005]
    with pipeline.Prepared(delays, prepare, workers=3) as prepared:
        results = list(prepared)
    assert [path for path, _ in results] == delays
    assert [isinstance(r, Failure) for _, r in results] == [d == 0 for d in delays]


# ---------------------------------------------------------- the fits, in order


@pytest.fixture(scope="module")
def one_by_one(shots):
    """Each image fitted in a run of its own (no batch)."""
    from fitshade import cli

    records = []
    for path in _paths(shots):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert cli.main(["fit", path, *GIVEN, "--json"]) == 0
        records.extend(_records(out.getvalue()))
    return records


def test_folder_and_list_give_the_batched_fits_in_input_order(
        shots, one_by_one, tmp_path, capsys, monkeypatch):
    # Eight images: the group size of the bad-file test's batch, compiled once.
    listed = list(reversed(_paths(shots)))[:3]
    monkeypatch.setattr("sys.stdin", io.StringIO("\n".join(listed) + "\n"))
    results = tmp_path / "r.jsonl"
    status, out, err = run_cli(capsys, "fit", shots, "--files-from", "-", *GIVEN,
                               "--json", "-o", results)
    assert status == 0, err
    records = _records(out)
    expected = one_by_one + list(reversed(one_by_one))[:3]
    assert [r["image"] for r in records] == [r["image"] for r in expected]
    assert _records(results.read_text()) == records
    for batched, single in zip(records, expected):
        assert same_fit(batched["alpha"], single["alpha"], single["alpha_stderr"])
        for field in ("alpha_stderr", "rms", "noise"):
            assert batched[field] == pytest.approx(single[field], rel=1e-4), field
        for field in ("specular", "diffuse", "ambient"):
            # float32 rounding differs between a vmapped and a single solve: the
            # colours agree to a hundredth of their standard error.
            gap = np.abs(np.subtract(batched[field], single[field]))
            assert np.all(gap <= 0.01 * np.asarray(single[field + "_stderr"])), field
        # (Not `steps`: a last step within float32 rounding may or may not be taken.)
        for field in ("converged", "identifiable", "supersample", "pixels"):
            assert batched[field] == single[field], field
    for record, alpha in zip(records, ALPHAS):
        assert abs(record["alpha"] - alpha) < 4 * record["alpha_stderr"] + 0.01 * alpha


def test_a_bad_file_among_good_ones_is_its_own_error(shots, one_by_one, tmp_path,
                                                     capsys):
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    good = _paths(shots)
    results = tmp_path / "r.jsonl"
    status, out, err = run_cli(capsys, "fit", good[0], broken, tmp_path / "gone.png",
                               *good[1:], *GIVEN, "--json", "-o", results)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in err
    assert str(broken) in lines[0] and "gone.png" in lines[1]
    records = _records(out)
    assert [r["image"] for r in records] == good
    assert _records(results.read_text()) == records
    assert same_fit([r["alpha"] for r in records], [r["alpha"] for r in one_by_one],
                    [r["alpha_stderr"] for r in one_by_one])


def test_progress_shows_rate_and_eta_and_is_redrawn_sparingly(capsys):
    bar = progress.Progress(40, enabled=True)
    bar.show("")
    assert "0/40" in capsys.readouterr().err
    bar.advance(10)
    bar.show("")  # within INTERVAL of the last drawing: not drawn
    assert capsys.readouterr().err == ""
    bar.drawn -= bar.INTERVAL
    bar.show("")
    err = capsys.readouterr().err
    assert "10/40" in err and "images/s" in err and "ETA" in err
    bar.advance(30)
    bar.show("")  # the last one is always drawn
    assert "40/40" in capsys.readouterr().err
    bar.clear()
    assert progress.wanted(True, False, True) is False  # --json to a pipe


# ------------------------------------------------------------ binned images


@pytest.mark.parametrize("sampling, k", [(1, 3), (2, 2)])
def test_binning_is_exact_in_the_model(sampling, k):
    """A K-sampled render binned by k is the render of the binned size with K·k
    samples per side (data_synth, float64, on its own sample grid)."""
    width, height, sphere = 48, 36, (23.0, 17.5, 15.0)
    params = dict(alpha=20.0, specular=0.5, diffuse=(0.5, 0.3, 0.2), ambient=0.02,
                  light=LIGHT)
    fine = ds.render_sphere(width, height, sphere=sphere, supersample=sampling,
                            **params)
    loaded = LoadedImage(fine.astype(np.float32), np.zeros((height, width), bool),
                         None, 16, "linear", "x")
    binned = reduce.bin_image(loaded, k)
    coarse = ds.render_sphere(width // k, height // k,
                              sphere=tuple(v / k for v in sphere),
                              supersample=sampling * k, **params)
    assert np.allclose(binned.linear, coarse, atol=2e-6)


def test_sampling_is_capped_and_then_assumed():
    assert reduce.binned_sampling(None, None, 2, 1) == (2, True)
    assert reduce.binned_sampling(None, None, 3, 2) == (
        reduce.MOST_SAMPLES_PER_SIDE, False)


def test_a_binned_large_image_gives_alpha_within_its_stderr(tmp_path, capsys):
    """1000x800, radius 400: fitted on 2x2 bins by default, alpha within the
    standard error of the fit of every pixel (--bin 1); the sphere is found on the
    binned image, and the record says so. Nothing is clipped (a binned pixel with
    one clipped pixel is left out whole, so the two fits would see other data)."""
    width, height, sphere = 1000, 800, (500.0, 400.0, 400.0)
    case = ds.make_case("large", size=(width, height), alpha=40.0, sphere=sphere,
                        light=LIGHT, specular=0.3, diffuse=(0.4, 0.25, 0.15),
                        ambient=0.02, supersample=1, noise=0.01, seed=3)
    path = tmp_path / "large.png"
    ds.write_png(path, case.codes)
    light = ["--light", ",".join(map(str, LIGHT))]
    status, out, err = run_cli(capsys, "fit", path, *light, "--json")
    assert status == 0, err
    (binned,) = _records(out)
    status, out, err = run_cli(capsys, "fit", path, *light, "--bin", "1", "--json")
    assert status == 0, err
    (full,) = _records(out)
    assert binned["binned"] == 2 and "binned" not in full
    assert binned["clipped"] == full["clipped"] == 0
    assert binned["supersample"] == 2 and full["supersample"] == 1
    assert np.allclose(binned["sphere"], sphere, atol=0.3)
    assert abs(binned["alpha"] - full["alpha"]) < full["alpha_stderr"]
    assert binned["alpha_stderr"] == pytest.approx(full["alpha_stderr"], rel=0.3)
    assert abs(full["alpha"] - 40.0) < 4 * full["alpha_stderr"]


@pytest.fixture(scope="module")
def three_balls():
    """`(images, scene, fit_batch's direct result)` for three noiseless balls."""
    import fitshade as fs

    images = np.stack([
        ds.render_sphere(SIZE, SIZE, sphere=SPHERE, alpha=alpha, specular=0.5,
                         diffuse=(0.5, 0.3, 0.2), ambient=0.02, light=LIGHT)
        for alpha in ALPHAS[:3]]).astype(np.float32)
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    return images, scene, fs.fit_batch(images, scene, fs.Phong())


def test_a_stored_batched_fit_matches_the_direct_one(tmp_path, three_balls):
    """fit_batch keeps its traced program on disk as fit does: a new process
    loads it (here: the store opened again) and fits as the direct path does."""
    import fitshade as fs
    from fitshade import kept_traces as exported

    images, scene, direct = three_balls
    try:
        exported.enable(str(tmp_path))
        stored = fs.fit_batch(images, scene, fs.Phong())
        assert len(list(tmp_path.glob("fit-*.jaxexport"))) == 1
        exported.enable(str(tmp_path))  # as a new process: load it from the file
        loaded = fs.fit_batch(images, scene, fs.Phong())
    finally:
        exported.enable(None)
    assert np.allclose(direct.material.alpha, ALPHAS[:3], rtol=1e-3)
    # Another compiled program may sum in another order and take another step
    # count: each must find the truth, and agree with the direct fit to within a
    # small part of alpha's standard error.
    for result in (stored, loaded):
        assert result.material.alpha.shape == (3,)
        assert np.allclose(result.material.alpha, ALPHAS[:3], rtol=1e-3)
        assert same_fit(result.material.alpha, direct.material.alpha,
                        direct.stderr.alpha)
        assert np.array_equal(result.converged, direct.converged)


def test_pad_to_runs_a_larger_program_and_drops_its_padding(three_balls):
    """Stacks padded to one size share its compiled program and give each image's
    own fit."""
    import fitshade as fs

    images, scene, direct = three_balls
    padded = fs.fit_batch(images, scene, fs.Phong(), pad_to=12)
    assert padded.material.alpha.shape == (3,)
    assert np.allclose(padded.material.alpha, ALPHAS[:3], rtol=1e-3)
    # A larger program: within a small part of the standard error of the direct
    # fit, not bit for bit (its reductions may run in another order).
    assert same_fit(padded.material.alpha, direct.material.alpha, direct.stderr.alpha)
    assert np.array_equal(padded.converged, direct.converged)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="pad_to"):
            fs.fit_batch(images, scene, fs.Phong(), pad_to=bad)


def test_native_output_is_discarded_while_python_output_goes_through():
    """The command discards what native code writes to descriptors 1 and 2 (a
    decoder's warnings), keeps its own output in order, and puts the descriptors
    back afterwards."""
    import subprocess
    import sys

    script = (
        "import os, sys\n"
        "from fitshade.images.native_output import native_output_discarded\n"
        "print('before', flush=True)\n"
        "with native_output_discarded():\n"
        "    os.write(1, b'native out\\n'); os.write(2, b'native err\\n')\n"
        "    print('record'); sys.stderr.write('message\\n')\n"
        "os.write(1, b'after\\n')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True,
                          text=True, check=True)
    assert done.stdout == "before\nrecord\nafter\n"
    assert done.stderr == "message\n"


def test_the_note_on_other_spheres_gives_a_binned_sphere_in_file_pixels(capsys):
    """Detection runs on the binned copy; the note names the sphere where the
    user finds it, in the file's pixels."""
    from fitshade.cli import prepare

    big = ds.render_sphere(SIZE, SIZE, sphere=(20.0, 32.0, 15.0), alpha=30.0,
                           specular=0.5, diffuse=(0.5, 0.3, 0.2), ambient=0.02,
                           light=LIGHT, supersample=1)
    small = ds.render_sphere(SIZE, SIZE, sphere=(50.0, 32.0, 11.0), alpha=30.0,
                             specular=0.5, diffuse=(0.5, 0.3, 0.2), ambient=0.02,
                             light=LIGHT, supersample=1)
    image = np.maximum(big, small).astype(np.float32)
    sphere, _ = prepare.locate_sphere("two.png", image, None, factor=4)
    err = capsys.readouterr().err
    assert "2 separate spheres" in err
    assert np.allclose(sphere, (20, 32, 15), atol=0.5)
    noted = [float(v) for v in err.rsplit("largest, ", 1)[1].split(",")]
    assert np.allclose(noted, [4 * v for v in sphere], atol=0.06)
