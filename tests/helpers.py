"""Shared cases for the tests: models and the scenes compared with data_synth."""

import pathlib

import fitshade as fs
from fitshade.images import LoadedImage, read_image, write_image

MODELS = (fs.Phong(), fs.Blinn())
MODEL_NAMES = ("phong", "blinn")

# Scenes for comparing the JAX renderer with data_synth's reference: keyword
# arguments for both (fitshade objects are built from them by `scene_from`).
RENDER_CASES = (
    dict(size=(48, 48), sphere=(24.0, 24.0, 20.0), light=(0.0, 0.0, 1.0), alpha=8.0),
    dict(size=(64, 40), sphere=(30.3, 21.7, 17.2), light=(-0.4, 0.5, 1.0), alpha=20.0),
    dict(size=(40, 56), sphere=(18.0, 30.0, 15.5), light=(0.8, -0.2, 0.6), alpha=3.0),
    dict(size=(48, 48), sphere=(24.0, 24.0, 21.0), light=(0.0, 0.9, 0.45), alpha=1.5),
    dict(size=(48, 48), sphere=(24.5, 23.5, 19.0), light_position=(2.0, 1.5, 3.0),
         alpha=12.0),
    dict(size=(48, 48), sphere=(24.0, 24.0, 16.0), light=(0.3, 0.3, 1.0),
         camera_distance=4.0, alpha=10.0),
    dict(size=(48, 48), sphere=(24.0, 24.0, 16.0), light_position=(-1.5, 2.0, 4.0),
         camera_distance=3.0, alpha=6.0),
    dict(size=(64, 64), sphere=(32.0, 32.0, 29.0), light=(0.2, 0.1, 1.0), alpha=300.0),
)
MATERIAL = dict(specular=(0.5, 0.4, 0.3), diffuse=(0.3, 0.2, 0.35),
                ambient=(0.02, 0.03, 0.01))


def scene_from(case: dict) -> fs.Scene:
    width, height = case["size"]
    light = (
        fs.Point(case["light_position"])
        if "light_position" in case
        else fs.Directional(case["light"])
    )
    camera = (
        fs.Perspective(case["camera_distance"])
        if "camera_distance" in case
        else fs.Orthographic()
    )
    return fs.Scene(width, height, fs.Sphere(*case["sphere"]), light=light,
                    camera=camera)


def reference_kwargs(case: dict, model: str) -> dict:
    """The same scene, as data_synth.render_sphere's keyword arguments."""
    width, height = case["size"]
    kwargs = dict(width=width, height=height, sphere=case["sphere"], model=model,
                  alpha=case["alpha"], **MATERIAL)
    if "light_position" in case:
        kwargs["light_position"] = case["light_position"]
    else:
        kwargs["light"] = case["light"]
    if "camera_distance" in case:
        kwargs["camera"] = "perspective"
        kwargs["camera_distance"] = case["camera_distance"]
    return kwargs


class CompileCounter:
    """Counts XLA compilations while active (`with CompileCounter() as c: ...;
    c.count`), through JAX's public monitoring events; `c.fits` counts the fits'
    own programs among them (`fit`, `fit_batch`, `select`)."""

    _EVENT = "/jax/core/compile/backend_compile_duration"
    _FIT = "jit(fit_program)"

    def __init__(self):
        self.count = 0
        self.fits = 0
        self._active = False

    def _listen(self, event, duration, **kwargs):
        if self._active and event == self._EVENT:
            self.count += 1
            self.fits += kwargs.get("fun_name") == self._FIT

    def __enter__(self):
        import jax.monitoring

        if not getattr(CompileCounter, "_registered", False):
            jax.monitoring.register_event_duration_secs_listener(
                CompileCounter._dispatch)
            CompileCounter._registered = True
            CompileCounter._listeners = []
        CompileCounter._listeners.append(self)
        self._active = True
        return self

    def __exit__(self, *exc):
        self._active = False
        CompileCounter._listeners.remove(self)

    @staticmethod
    def _dispatch(event, duration, **kwargs):
        for listener in CompileCounter._listeners:
            listener._listen(event, duration, **kwargs)


def png_round_trip(folder, linear, *, bits=8, colorspace="srgb") -> LoadedImage:
    """`linear` as a fit of a saved file sees it: written with `write_image` to a PNG
    in `folder` (a pytest `tmp_path`) and read back with `read_image`."""
    path = pathlib.Path(folder) / f"round-trip-{bits}-{colorspace}.png"
    write_image(path, linear, bits=bits, colorspace=colorspace)
    return read_image(path)


# `../shared/` beside the project: foreign renders and real photographs, which
# the tests that read them skip without.
SHARED = pathlib.Path(__file__).resolve().parents[2] / "shared"
NOTEBOOK = pathlib.Path(__file__).resolve().parents[1] / "notebooks" / (
    "alpha_equivalence.ipynb")
MICROFACET_NOTEBOOK = NOTEBOOK.with_name("microfacet_equivalence.ipynb")
# Each notebook and the test file that checks its execution.
NOTEBOOK_TESTS = {"test_notebook.py": NOTEBOOK,
                  "test_microfacet_notebook.py": MICROFACET_NOTEBOOK}

# Executes a notebook with nbclient (kernel "python3", which ipykernel provides for
# this interpreter) and writes the executed copy, even when a cell fails.
_NOTEBOOK_RUNNER = """
import os, sys
import nbformat
from nbclient import NotebookClient
path, folder = sys.argv[1:]
notebook = nbformat.read(path, as_version=4)
client = NotebookClient(notebook, kernel_name="python3", timeout=300,
                        resources={"metadata": {"path": os.path.dirname(path)}})
env = dict(os.environ, FITSHADE_NOTEBOOK_RESULTS=os.path.join(folder, "results.json"))
if "FITSHADE_TESTS_OPTIMISED_XLA_FLAGS" in env:  # `conftest.py`: optimised programs
    env["XLA_FLAGS"] = env.pop("FITSHADE_TESTS_OPTIMISED_XLA_FLAGS")
env.setdefault("JAX_PLATFORMS", "cpu")
try:
    client.execute(env=env)  # raises CellExecutionError on any error in a cell
finally:
    nbformat.write(notebook, os.path.join(folder, "executed.ipynb"))
"""


class NotebookRun:
    """An execution of `notebook` in a process of its own, started at once.

    Its outputs go to `folder`: `executed.ipynb`, `results.json` (the key results the
    notebook writes to `FITSHADE_NOTEBOOK_RESULTS`) and `log.txt`.
    """

    def __init__(self, notebook, folder):
        import subprocess
        import sys

        self.folder = pathlib.Path(folder)
        self._log = open(self.folder / "log.txt", "w")
        self._process = subprocess.Popen(
            [sys.executable, "-c", _NOTEBOOK_RUNNER, str(notebook), str(folder)],
            stdout=self._log, stderr=subprocess.STDOUT)

    def wait(self, timeout: float):
        """`(executed notebook, results)`; raises `RuntimeError` with the log's end
        if the execution failed."""
        import json
        import subprocess

        import nbformat

        try:
            returncode = self._process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise RuntimeError(f"the notebook ran past {timeout} s") from None
        self._log.close()
        if returncode != 0:
            log = (self.folder / "log.txt").read_text()
            raise RuntimeError(f"the notebook failed (exit {returncode}):\n"
                               f"{log[-4000:]}")
        notebook = nbformat.read(self.folder / "executed.ipynb", as_version=4)
        return notebook, json.loads((self.folder / "results.json").read_text())

    def stop(self):
        """Ends the execution if it still runs."""
        if self._process.poll() is None:
            self._process.kill()
            self._process.wait()
        self._log.close()


def run_cli(capsys, *argv):
    """`(status, stdout, stderr)` of `fitshade ARGV`, run in this process (a
    subprocess would import JAX again, seconds each)."""
    from fitshade import cli

    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def same_fit(alpha, other, stderr) -> bool:
    """Whether two fits of one image by different compiled programs (batched and
    single, padded and not, traced and direct) agree: within a tenth of alpha's
    standard error, or 2e-4 of alpha (twice
    the default solver's rtol). Not bit for bit: another program may sum in
    another order, and the solver stop one step earlier or later, in float32."""
    import numpy as np

    alpha, other, stderr = (np.asarray(x, dtype=float) for x in (alpha, other, stderr))
    return bool(np.all(np.abs(alpha - other) <= 0.1 * stderr + 2e-4 * np.abs(other)))


def lights_round_the_view(count: int, seed: int = 3) -> list[tuple]:
    """`count` unit light directions between 5 and 50 degrees off the view, all
    round it (a photometric-stereo set's), drawn with `seed`."""
    import numpy as np

    rng = np.random.default_rng(seed)
    lights = []
    for _ in range(count):
        tilt, turn = np.radians(rng.uniform(5, 50)), rng.uniform(0, 2 * np.pi)
        lights.append((np.sin(tilt) * np.cos(turn), np.sin(tilt) * np.sin(turn),
                       np.cos(tilt)))
    return lights
