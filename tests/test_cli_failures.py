"""The command line when things go wrong: outputs that name inputs, closed pipes,
numbers float32 cannot hold, renders too large for memory, odd file names, files
too large or out of memory, damaged caches, two spheres in one image.

Fits run in this process where they can (one image shape for the whole module, so
JAX compiles the fit once); the broken pipe, the signals and the caches need a
process of their own. Those processes share the suite's compilation cache (the
tests' environment), except where the command's own caches are tested.
"""

import concurrent.futures
import errno
import io
import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from helpers import run_cli

import data_synth as ds
import fitshade
from fitshade.cli import interrupts, parser, prepare, progress
from fitshade.cli.errors import Interrupted
from fitshade.detect import find_sphere
from fitshade.images import read_image
from fitshade.models import MODEL_NAMES as MODELS
from fitshade.solvers import BENCH_SOLVER_NAMES, SOLVER_NAMES, solver_named

SIZE = 96  # the shape of every fitted image here
# data_synth's default sphere and test_cli's light.
SPHERE = (48.0, 48.0, 38.4)
LIGHT = (-0.3, 0.4, 1.0)
# What the command is told of the balls: their sphere, light and pixel response
# (point-sampled renders, without a lens). The failures tested here are the
# command's, not the detection's: a fit with nothing to find is the quickest.
GIVEN = ["--sphere", ",".join(map(str, SPHERE)), "--light", ",".join(map(str, LIGHT)),
         "--supersample", "1", "--blur", "0"]


def one_line(err, *words):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fitshade: ") and "Traceback" not in err
    for word in words:
        assert word in lines[0], (word, lines[0])


def _ball(folder, name, alpha=30.0, **params):
    """A point-sampled render (a hard outline: where the sphere is found, so is
    its sampling, at once)."""
    case = ds.make_case(name.removesuffix(".png"), size=SIZE, alpha=alpha,
                        sphere=SPHERE, light=LIGHT, ambient=0.02, supersample=1,
                        **params)
    path = os.path.join(folder, name)
    ds.write_png(path, case.codes)
    return path


@pytest.fixture(scope="module")
def balls(tmp_path_factory):
    folder = tmp_path_factory.mktemp("balls")
    return [_ball(folder, f"ball{k}.png", alpha=a)
            for k, a in enumerate((20.0, 40.0, 80.0))]


def _console(*argv, env=None, **kwargs):
    return subprocess.run([sys.executable, "-m", "fitshade", *map(str, argv)],
                          capture_output=True, text=True, timeout=300, env=env,
                          **kwargs)


# ------------------------------------------------------------ -o and the inputs


def test_output_that_names_an_input_is_refused(balls, tmp_path, capsys, monkeypatch):
    with open(balls[0], "rb") as f:
        original = f.read()
    link = tmp_path / "link.png"
    link.symlink_to(balls[0])
    monkeypatch.chdir(os.path.dirname(balls[0]))
    for output in (balls[0], "./" + os.path.basename(balls[0]), link):
        status, out, err = run_cli(capsys, "fit", balls[1], balls[0], "-o", output)
        assert status == 2 and out == ""
        one_line(err, "-o", "input")
    with open(balls[0], "rb") as f:
        assert f.read() == original


def test_fit_batch_gets_every_image_of_the_scene_at_once(balls, tmp_path, capsys,
                                                        monkeypatch):
    calls = []
    real = fitshade.fit_batch

    def counting(images, *args, **kwargs):
        calls.append(len(images))
        return real(images, *args, **kwargs)

    monkeypatch.setattr(fitshade, "fit_batch", counting)
    results = tmp_path / "r.jsonl"
    status, out, err = run_cli(capsys, "fit", *balls, *GIVEN, "--json", "-o", results)
    assert status == 0, err
    assert calls == [len(balls)]
    records = [json.loads(line) for line in out.splitlines()]
    assert [r["image"] for r in records] == balls
    for record, alpha in zip(records, (20.0, 40.0, 80.0)):
        assert abs(record["alpha"] / alpha - 1) < 0.03
    assert [json.loads(line) for line in results.read_text().splitlines()] == records


def test_out_of_memory_is_that_files_error(balls, tmp_path, capsys, monkeypatch):
    """A MemoryError reading one file, and one fitting another (the batch then
    fits image by image): those two are errors, the third is fitted and written."""
    read = prepare.read_image

    def reading(path, *args, **kwargs):
        if path == balls[0]:
            raise MemoryError
        return read(path, *args, **kwargs)

    def batch_out_of_memory(*args, **kwargs):
        raise MemoryError

    single = fitshade.fit
    calls = []

    def first_out_of_memory(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise MemoryError
        return single(*args, **kwargs)

    monkeypatch.setattr(prepare, "read_image", reading)
    monkeypatch.setattr(fitshade, "fit_batch", batch_out_of_memory)
    monkeypatch.setattr(fitshade, "fit", first_out_of_memory)
    results = tmp_path / "r.jsonl"
    status, out, err = run_cli(capsys, "fit", *balls, *GIVEN, "--json", "-o", results)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in err
    assert balls[0] in lines[0] and "out of memory while reading" in lines[0]
    assert balls[1] in lines[1] and "out of memory while fitting" in lines[1]
    written = [json.loads(line) for line in results.read_text().splitlines()]
    assert [r["image"] for r in written] == [balls[2]]
    assert [json.loads(line) for line in out.splitlines()] == written


def test_closed_stdout_still_writes_the_results(balls, tmp_path):
    """`fitshade fit ... --json -o r.jsonl | head -1`: the reader leaves after one
    line; -o still gets every record, and the exit is the quiet broken-pipe one."""
    results = tmp_path / "r.jsonl"
    # Found spheres: the images are fitted one by one, so the reader leaves while
    # the run is under way.
    with subprocess.Popen(
        [sys.executable, "-m", "fitshade", "fit", *balls, "--json", "-o", results],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    ) as process:
        first = json.loads(process.stdout.readline())
        process.stdout.close()
        err = process.stderr.read()
        assert process.wait(timeout=300) == 141, err
    assert err == ""
    written = [json.loads(line) for line in results.read_text().splitlines()]
    assert [r["image"] for r in written] == balls and written[0] == first


def _records(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_output_through_a_link_or_onto_a_fifo(balls, tmp_path, capsys):
    """-o through a symbolic link writes its target and keeps the link; -o onto a
    FIFO (as onto /dev/null or /dev/stdout) writes to it, as a shell's > would."""
    target = tmp_path / "target.jsonl"
    target.write_text("old\n")
    link = tmp_path / "link.jsonl"
    link.symlink_to(target.name)
    status, out, err = run_cli(capsys, "fit", balls[0], *GIVEN, "--json", "-o", link)
    assert status == 0, err
    assert link.is_symlink() and os.readlink(link) == target.name
    assert _records(target) == [json.loads(out)]
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_text()))
    reader.start()
    status, out, err = run_cli(capsys, "fit", balls[0], *GIVEN, "--json", "-o", fifo)
    reader.join(timeout=60)
    assert status == 0, err
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert [json.loads(line) for line in received[0].splitlines()] == [json.loads(out)]
    picture = tmp_path / "picture.png"
    picture.symlink_to(target.name)
    status, _, err = run_cli(capsys, "render", "-o", picture, "--size", "16")
    assert status == 0, err
    assert picture.is_symlink() and read_image(target).shape == (16, 16)
    if os.geteuid() == 0:  # only root could replace the device
        status, _, err = run_cli(capsys, "fit", balls[0], *GIVEN, "-o", os.devnull)
        assert status == 0, err
        assert stat.S_ISCHR(os.lstat(os.devnull).st_mode)


def test_output_that_names_the_list_is_refused(balls, tmp_path, capsys):
    listing = tmp_path / "list.txt"
    listing.write_text(balls[0] + "\n")
    status, out, err = run_cli(capsys, "fit", "--files-from", listing, "-o", listing)
    assert status == 2 and out == ""
    one_line(err, "-o", "input")
    assert listing.read_text() == balls[0] + "\n"


def test_nul_separated_list_and_a_surprise_in_one_file(balls, tmp_path, capsys,
                                                       monkeypatch):
    """`find -print0 | fitshade fit --files-from -`: the list is split on NUL
    bytes; an unexpected error in one file is that file's error, not the run's."""
    read = prepare.read_image

    def reading(path, *args, **kwargs):
        if path == balls[1]:
            raise KeyError("surprise")
        return read(path, *args, **kwargs)

    monkeypatch.setattr(prepare, "read_image", reading)
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(
        "\0".join(balls).encode() + b"\0")))
    results = tmp_path / "r.jsonl"
    status, out, err = run_cli(capsys, "fit", "--files-from", "-", *GIVEN, "--json",
                               "-o", results)
    assert status == 2
    one_line(err, balls[1], "KeyError")
    written = _records(results)
    assert [r["image"] for r in written] == [balls[0], balls[2]]
    assert [json.loads(line) for line in out.splitlines()] == written


class _FullDisk(io.TextIOBase):
    """A stdout on a full disk, as `> /dev/full` is."""

    def write(self, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_stdout_on_a_full_disk_is_one_line(balls, tmp_path, capsys, monkeypatch):
    results = tmp_path / "r.jsonl"
    results.write_text("old\n")
    monkeypatch.setattr(sys, "stdout", _FullDisk())
    status, _, err = run_cli(capsys, "fit", *balls, *GIVEN, "--json", "-o", results)
    assert status == 2
    one_line(err, "stdout", "No space left")
    assert [r["image"] for r in _records(results)] == balls


def _closing(redirection, *argv):
    """`python -m fitshade ARGV` run by a shell with `redirection` (e.g. `>&-`)."""
    return ["sh", "-c", f'exec "$@" {redirection}', "sh", sys.executable, "-m",
            "fitshade", *map(str, argv)]


def test_closed_stdout_and_stderr_are_exit_2(balls, tmp_path):
    """`fitshade fit ... >&-` is one line and exit 2, with -o complete;
    `render` with stderr closed and stdout on /dev/full is exit 2 too."""
    results = tmp_path / "r.jsonl"
    result = subprocess.run(
        _closing(">&-", "fit", balls[0], *GIVEN, "--json", "-o", results),
        stderr=subprocess.PIPE, text=True, timeout=300)
    assert result.returncode == 2
    one_line(result.stderr, "stdout", "closed")
    assert [r["image"] for r in _records(results)] == [balls[0]]
    if os.path.exists("/dev/full"):
        result = subprocess.run(
            _closing("> /dev/full 2>&-", "render", "-o", tmp_path / "x.png",
                     "--size", "16"), timeout=300)
        assert result.returncode == 2


def test_a_signal_while_waiting_for_a_thread_leaves_its_lock_whole():
    """SIGTERM while the main thread waits for another thread's result: raised
    between the waits (`interrupts.wait_for`), so the future's lock is left as
    it was and the result can still be set and read."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers run in the main thread only")
    future = concurrent.futures.Future()
    previous = {each: signal.getsignal(each) for each in interrupts.SIGNALS}
    sender = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
    fallback = threading.Timer(60, future.set_result, (None,))  # no signal came
    try:
        with pytest.raises(Interrupted), interrupts.interruptible():
            sender.start()
            fallback.start()
            interrupts.wait_for(future)
    finally:
        fallback.cancel()
        sender.join()
        with interrupts.signals_held():  # the interruption's holding ends here
            for each, handler in previous.items():
                signal.signal(each, handler)
    future.set_result(7)
    assert interrupts.wait_for(future) == 7


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_keeps_the_finished_records(balls, tmp_path, signum):
    """SIGINT or SIGTERM after the first record: -o holds exactly the records
    printed before it (whole JSON Lines), the exit is 128 + the signal with one
    line; a second SIGINT 50 ms later ends the process as cleanly."""
    results = tmp_path / "r.jsonl"
    results.write_text("the previous run's\n")
    # Found spheres: the images are fitted one by one, so the run is under way
    # when the signal comes.
    images = [balls[k % len(balls)] for k in range(60)]
    with subprocess.Popen(
        [sys.executable, "-m", "fitshade", "fit", *images, "--json", "-o", results],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    ) as process:
        first = process.stdout.readline()
        process.send_signal(signum)
        if signum == signal.SIGINT:
            time.sleep(0.05)
            process.send_signal(signum)
        out = first + process.stdout.read()
        err = process.stderr.read()
        assert process.wait(timeout=300) == 128 + signum, err
    one_line(err, "interrupted")
    printed = [json.loads(line) for line in out.splitlines()]
    assert 1 <= len(printed) < len(images)
    assert _records(results) == printed


@pytest.mark.parametrize("scale", [1e-20, 1e30])
def test_any_scale_float32_holds_gives_the_same_alpha(tmp_path, capsys, scale):
    """An OpenEXR of the same sphere times 1e-20 or 1e30: the sphere is found
    and alpha is as at scale 1; the colours come in the file's units."""
    from fitshade.images import write_image

    case = ds.make_case("scaled", size=SIZE, alpha=30.0, sphere=SPHERE, light=LIGHT,
                        ambient=0.02)
    records = []
    for factor in (1.0, scale):
        path = tmp_path / f"x{factor:g}.exr"
        write_image(path, (case.linear * factor).astype(np.float32))
        status, out, err = run_cli(capsys, "fit", path, "--json")
        assert status == 0, err
        records.append(json.loads(out))
    plain, scaled = records
    assert abs(scaled["alpha"] / plain["alpha"] - 1) < 1e-3
    assert abs(plain["alpha"] / 30 - 1) < 0.03
    np.testing.assert_allclose(np.divide(scaled["specular"], scale),
                               case.truth["specular"], rtol=0.03)
    np.testing.assert_allclose(scaled["sphere"], plain["sphere"], atol=1e-3)


def test_non_utf8_names_and_notes_in_order(balls, tmp_path, capsys, monkeypatch):
    """A name that is not UTF-8 is escaped in the JSON as in the messages; the
    note about a second sphere comes out just before its image's record, in
    input order (the images are read ahead, in threads)."""
    from fitshade.cli import fit as fit_command
    from fitshade.cli import output

    two = _two_spheres(tmp_path)
    odd = os.fsdecode(os.path.join(os.fsencode(str(tmp_path)), b"caf\xe9.png"))
    with open(balls[0], "rb") as f:
        data = f.read()
    with open(odd, "wb") as f:
        f.write(data)
    said = []
    monkeypatch.setattr(output, "say", lambda text: said.append(("out", text)))
    monkeypatch.setattr(fit_command, "report", lambda text: said.append(("err", text)))
    # Renders, without a lens: their outlines' blur is not what is tested here.
    status, _, _ = run_cli(capsys, "fit", odd, balls[1], two, "--json", "--blur", "0")
    assert status == 0, said
    assert [kind for kind, _ in said] == ["out", "out", "err", "out"]
    first = json.loads(said[0][1])
    assert first["image"].endswith("caf\\udce9.png")
    said[0][1].encode("utf-8")  # no lone surrogates
    assert said[2][1].startswith(two) and "2 separate spheres" in said[2][1]
    assert json.loads(said[3][1])["image"] == two


def test_demo_out_naming_a_file(tmp_path, capsys):
    out = tmp_path / "picture.png"
    out.write_text("")
    status, _, err = run_cli(capsys, "demo", "--out", out)
    assert status == 2
    one_line(err, "--out", "is a file")


@pytest.mark.parametrize("radius, status", [(SPHERE[2], 0), (0.9 * SPHERE[2], 3),
                                            (1.1 * SPHERE[2], 3)])
def test_a_wrong_sphere_with_the_light_found_is_not_converged(balls, capsys, radius,
                                                             status):
    """--sphere given, --light auto: the light can absorb part of a wrong radius,
    so the outline in the image decides; the right sphere still converges."""
    sphere = f"{SPHERE[0]},{SPHERE[1]},{radius}"
    code, out, err = run_cli(capsys, "fit", balls[0], "--sphere", sphere, "--json")
    assert code == status, err
    record = json.loads(out)
    assert record["converged"] is (status == 0)
    if status:
        one_line(err, balls[0], "disagrees with the outline")
        assert "outline" in record["sphere_mismatch"]
    else:
        assert err == "" and "sphere_mismatch" not in record
        assert abs(record["alpha"] / 20 - 1) < 0.03


# ----------------------------------------------------------- numbers and sizes


@pytest.mark.parametrize(
    "argv, words",
    [
        (["render", "-o", "x.png", "--alpha", "1e308"], ["--alpha", "overflows"]),
        (["render", "-o", "x.png", "--alpha", "1e-300"], ["--alpha", "underflows"]),
        (["render", "-o", "x.png", "--alpha", "1e-40"], ["--alpha", "underflows"]),
        (["render", "-o", "x.png", "--light", "1e-300,0,1e-300"], ["--light"]),
        (["render", "-o", "x.png", "--light", "1e-30,0,1e-30"],
         ["--light", "zero length"]),
        (["render", "-o", "x.png", "--light", "1e-10,0,1e-10"],
         ["--light", "zero length"]),
        (["render", "-o", "x.png", "--light", "1e30,0,1"], ["--light", "too long"]),
        (["render", "-o", "x.png", "--specular", "1e39"], ["--specular", "overflows"]),
        (["render", "-o", "x.png", "--diffuse", "1,1e39,1"], ["--diffuse"]),
        (["render", "-o", "x.png", "--ambient", "1e-320"], ["--ambient"]),
        (["render", "-o", "x.png", "--sphere", "1e39,5,5"], ["--sphere"]),
        (["render", "-o", "x.png", "--background", "-1e-300"], ["--background"]),
        (["render", "-o", "x.png", "--light-colour", "1e40"], ["--light-colour"]),
        (["fit", "x.png", "--light", "1e-300,0,1e-300"], ["--light"]),
        (["fit", "x.png", "--sphere", "5,5,1e-39"], ["--sphere"]),
        (["convert", "--alpha", "1e39"], ["--alpha", "overflows"]),
        (["convert", "--alpha", "1e-39"], ["--alpha", "underflows"]),
        (["render", "-o", "x.png", "--size", "16384"], ["--size", "samples"]),
        (["render", "-o", "x.png", "--size", "4096", "--supersample", "4"],
         ["--size", "--supersample"]),
        (["render", "-o", "x.png", "--size", "8192", "--supersample", "1"],
         ["--size", "16,777,216 pixels"]),
        (["fit", "x.png", "--max-pixels", "0"], ["--max-pixels"]),
        (["render", "-o", "x.png", "--fov", "179.9999"], ["--fov", "0.5 to 179"]),
        (["render", "-o", "x.png", "--fov", "1e-30"], ["--fov", "0.5 to 179"]),
        (["fit", "x.png", "--fov", "0.1"], ["--fov", "0.5 to 179"]),
        (["fit", "x.png", "--max-pixels", "many"], ["--max-pixels", "whole number"]),
    ],
)
def test_what_float32_or_memory_cannot_hold_is_refused(tmp_path, capsys,
                                                       monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    status, out, err = run_cli(capsys, *argv)
    assert status == 2 and out == ""
    one_line(err, *words)
    assert os.listdir(tmp_path) == []


def test_render_limit_is_in_the_help(capsys):
    status, out, _ = run_cli(capsys, "render", "--help")
    assert status == 0
    text = " ".join(out.split())
    assert f"{parser.MAX_RENDER_SAMPLES:,}" in text
    assert f"{parser.MAX_RENDER_PIXELS:,}" in text and "2.5 GiB" in text


def test_max_pixels_is_parsed_documented_and_applied(balls, capsys):
    status, out, _ = run_cli(capsys, "fit", "--help")
    assert status == 0 and "--max-pixels N" in out and "50,000,000" in out
    status, out, err = run_cli(capsys, "fit", balls[0], "--max-pixels", SIZE * SIZE - 1)
    assert status == 2 and out == ""
    one_line(err, balls[0])


# ------------------------------------------------------------------ file names


def test_image_names_starting_with_a_minus(balls, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with open(balls[0], "rb") as f:
        (tmp_path / "-x.png").write_bytes(f.read())
    status, out, err = run_cli(capsys, "fit", "-x.png", "--json", *GIVEN)
    assert status == 0, err
    assert json.loads(out)["image"] == "-x.png"
    status, out, err = run_cli(capsys, "fit", "--json", *GIVEN, "--", "-x.png")
    assert status == 0, err
    assert json.loads(out)["image"] == "-x.png"
    # A missing one is still taken for an option; after -- it is a missing file.
    status, _, err = run_cli(capsys, "fit", "-y.png")
    assert status == 2
    one_line(err, "-y.png", "unknown option", "after --")
    status, _, err = run_cli(capsys, "fit", "--", "-y.png")
    assert status == 2
    one_line(err, "-y.png", "no such file")


def test_control_characters_in_a_name_stay_on_one_line(tmp_path, capsys):
    name = tmp_path / "two\nlines\x1b[31m.png"
    name.write_text("not an image")
    status, out, err = run_cli(capsys, "fit", name)
    assert status == 2 and out == ""
    one_line(err, "two\\nlines\\x1b[31m.png")


# ---------------------------------------------------------------------- caches


def test_an_unusable_cache_folder_is_one_line(tmp_path, capsys, monkeypatch):
    from fitshade.cli import jax_setup

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("FITSHADE_NO_CACHE")
    (tmp_path / "fitshade").mkdir()
    (tmp_path / "fitshade" / "jax").write_text("a file in the way")
    # The folder cannot be made: the cache is off and JAX's settings untouched.
    import jax

    before = jax.config.jax_compilation_cache_dir
    assert jax_setup.configure_jax(no_cache=False).config.jax_compilation_cache_dir \
        == before
    _, err = capsys.readouterr()
    one_line(err, "cache", "without it")


def test_damaged_caches_cost_at_most_one_line(balls, tmp_path):
    """Garbage files in the compilation cache, then its every entry damaged: each
    run exits 0 with at most one line on stderr."""
    # The command's own caches, in a folder of this test's.
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    env.pop("FITSHADE_NO_CACHE", None)
    folder = tmp_path / "fitshade" / "jax"
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(5):
        (folder / f"garbage-{k}").write_bytes(os.urandom(100 * k))
    damaged = b"\x00garbage" + os.urandom(64)
    for run_number in range(2):
        if run_number:
            for entry in folder.glob("jit_*"):
                entry.write_bytes(damaged)
        result = _console("fit", balls[0], *GIVEN, "--json", env=env)
        assert result.returncode == 0, result.stderr
        assert len(result.stderr.splitlines()) <= 1, result.stderr
        assert json.loads(result.stdout)["converged"]
        entries = list(folder.glob("jit_*"))
        # The damaged entries this run needed were written anew (the rest are
        # compiled again when next needed).
        assert any(e.read_bytes() != damaged for e in entries)


# --------------------------------------------------------------- two spheres


def _two_spheres(folder):
    big = ds.make_case("big", size=SIZE, sphere=(34, 48, 26), light=LIGHT,
                       alpha=30, ambient=0.02)
    small = ds.make_case("small", size=SIZE, sphere=(80, 48, 12), light=LIGHT,
                         alpha=30, ambient=0.02)
    path = os.path.join(folder, "two.png")
    ds.write_png(path, np.maximum(big.codes, small.codes))
    return path


def test_two_spheres_fit_the_largest_and_say_so(tmp_path, capsys):
    path = _two_spheres(tmp_path)
    image = read_image(path).linear
    sphere = find_sphere(image)
    assert np.allclose(sphere, (34, 48, 26), atol=0.5)
    assert prepare.count_other_spheres(image, None, sphere) == 1
    status, out, err = run_cli(capsys, "fit", path, "--json", "--blur", "0")
    assert status == 0, err
    one_line(err, "two.png", "2 separate spheres", "largest")
    assert np.allclose(json.loads(out)["sphere"], (34, 48, 26), atol=0.5)


def test_one_sphere_has_no_others(balls):
    image = read_image(balls[0]).linear
    sphere = find_sphere(image)
    assert prepare.count_other_spheres(image, None, sphere) == 0


# ------------------------------------------------------------ progress, names


def test_progress_shows_rate_and_eta(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    bar = progress.Progress(10, enabled=True)
    bar.advance(4)
    bar.show("dir/a.png")
    bar.clear()
    text = err.getvalue()
    assert "4/10" in text and "images/s" in text and "ETA" in text and "a.png" in text


@pytest.mark.parametrize(
    "json_output, stdout_tty, stderr_tty, shown",
    [(False, True, True, True), (True, True, True, True), (True, False, True, False),
     (False, False, True, True), (False, True, False, False)],
)
def test_progress_only_where_a_person_watches(json_output, stdout_tty, stderr_tty,
                                              shown):
    assert progress.wanted(json_output, stdout_tty, stderr_tty) is shown


def test_one_table_of_names():
    assert set(parser.MODEL_NAMES) == set(MODELS)
    fit_parser = parser.build_parser()._subparsers._group_actions[0].choices["fit"]
    solver = next(a for a in fit_parser._actions if "--solver" in a.option_strings)
    assert tuple(solver.choices) == SOLVER_NAMES
    from fitshade.bench.methods import METHODS

    used = {m.solver_name for m in METHODS if not m.is_peer}
    assert used <= set(BENCH_SOLVER_NAMES) and set(SOLVER_NAMES) <= used
    assert solver_named("bfgs") is solver_named("bfgs")
    assert (solver_named("bfgs").rtol, solver_named("bfgs").atol) == (1e-5, 1e-6)
