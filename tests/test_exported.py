"""Fits kept on disk (what the command line turns on): compiled executables, loaded
without tracing, give the same numbers; damaged or foreign entries are never run."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import data_synth
import fitshade as fs
from fitshade._fit import exported as _exported
from fitshade._fit import pixels as _pixels

SIZE = 64
SPHERE = (32.0, 32.0, 28.0)
LIGHT = (0.3, 0.4, 1.0)
SCENE = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))


@pytest.fixture
def store(tmp_path):
    _exported.enable(str(tmp_path))
    yield tmp_path
    _exported.enable(None)


def _blinn_image():
    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="blinn", alpha=40.0,
        specular=(0.6, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), light=LIGHT)
    return data_synth.add_noise(linear, 0.01, seed=2).astype(np.float32)


def _bits(tree) -> list:
    """Every leaf's bytes, for bitwise comparison."""
    return [np.asarray(leaf).tobytes() for leaf in jax.tree_util.tree_leaves(tree)]


def _cannot_trace(*args, **kwargs):
    raise AssertionError("traced or loaded a trace where the executable was kept")


def test_a_kept_executable_fits_bitwise_as_the_process_does_without_tracing(
        store, monkeypatch):
    image = _blinn_image()
    _pixels._GEOMETRY.clear()  # the lobes are kept too
    made = fs.fit(image, SCENE, fs.Blinn())  # traced and compiled here, then kept
    assert len(list(store.glob("fit-*.executable"))) == 1
    assert len(list(store.glob("fit-*.jaxexport"))) == 1
    _exported.enable(str(store))  # as a new process
    _pixels._GEOMETRY.clear()
    with monkeypatch.context() as patch:
        patch.setattr(jax.export, "export", _cannot_trace)
        patch.setattr(jax.export, "deserialize", _cannot_trace)
        loaded = fs.fit(image, SCENE, fs.Blinn())
    assert _bits(loaded) == _bits(made)
    _exported.enable(None)
    direct = fs.fit(image, SCENE, fs.Blinn())
    assert abs(float(direct.material.alpha) / 40.0 - 1) < 0.05
    assert _bits(loaded) == _bits(direct)


def test_the_kept_lobes_are_bitwise_those_of_the_process(store):
    _pixels._GEOMETRY.clear()
    kept = _pixels.geometry(SCENE, fs.Phong(), 2, np.float32)
    assert len(list(store.glob("lobes-*.executable"))) == 1
    _exported.enable(str(store))
    _pixels._GEOMETRY.clear()
    loaded = _pixels.geometry(SCENE, fs.Phong(), 2, np.float32)
    _exported.enable(None)
    _pixels._GEOMETRY.clear()
    direct = _pixels.geometry(SCENE, fs.Phong(), 2, np.float32)
    _pixels._GEOMETRY.clear()
    for geometry in (kept, loaded):
        assert geometry.lobe.log_cosine.dtype == np.float32
        assert _bits((geometry.lobe, geometry.other_lobe)) == _bits(
            (direct.lobe, direct.other_lobe))


def test_a_solver_whose_trace_cannot_be_stored_still_fits(store):
    # GaussNewton's automatic linear solver (QR) calls LAPACK's ormqr, which
    # jax.export does not keep: the fit runs in the process and stores nothing.
    import optimistix as optx

    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="phong", alpha=20.0,
        specular=(0.6, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), light=LIGHT)
    solver = optx.GaussNewton(rtol=1e-4, atol=1e-5)
    result = fs.fit(linear.astype(np.float32), SCENE, fs.Phong(), solver=solver)
    assert not list(store.glob("fit-*"))
    assert bool(result.converged)
    assert float(result.material.alpha) == pytest.approx(20.0, rel=1e-4)


# A small program with a LAPACK call (as the fit has), for the store's mechanics.
def _spd_solve(matrix, vector):
    return {"x": jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(matrix),
                                            vector)}


MATRIX = (np.eye(4) * 4 + np.full((4, 4), 0.5)).astype(np.float32)
VECTOR = np.arange(4, dtype=np.float32)
TEMPLATE = {"x": 0}


def _small(kind="small"):
    return _exported.solve(_spd_solve, TEMPLATE, (MATRIX, VECTOR), (), {}, kind=kind)


def _executables(folder) -> list:
    return sorted(folder.glob("small-*.executable"))


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
@pytest.mark.parametrize("entry", ["executable", "trace"])
def test_a_damaged_entry_is_removed_and_rebuilt(store, entry, damage, capsys,
                                               monkeypatch):
    monkeypatch.setattr(_exported, "_WARNED", False)  # said once per process
    first = _small()
    (executable,) = _executables(store)
    (trace,) = store.glob("small-*.jaxexport")
    damaged = executable if entry == "executable" else trace
    if entry == "trace":
        executable.unlink()  # a trace is read only where no executable fits
    data = damaged.read_bytes()
    damaged.write_bytes({"truncate": data[: len(data) // 2],
                         "garbage": bytes(range(256)) * 64, "empty": b""}[damage])
    capsys.readouterr()
    _exported.enable(str(store))  # a new process finds the damaged entry
    again = _small()
    assert _bits(again) == _bits(first)
    assert "damaged cache entry" in capsys.readouterr().err
    # Rebuilt: whole again, and a new process loads it without a word.
    assert _executables(store) and len(damaged.read_bytes()) > len(data) // 2
    _exported.enable(str(store))
    assert _bits(_small()) == _bits(first)
    assert capsys.readouterr().err == ""


def _foreign(monkeypatch, change):
    """Make this process look like another machine, by one of the key's inputs."""
    import jaxlib

    if change == "cpu":
        monkeypatch.setattr(_exported, "_cpu_features", lambda: "fpu sse2")
    elif change == "jaxlib":
        monkeypatch.setattr(jaxlib, "__version__", "0.0.1")
    elif change == "xla_flags":
        monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=true")
    elif change == "devices":
        monkeypatch.setattr(jax, "devices", lambda *a: [jax.local_devices()[0]] * 2)


@pytest.mark.parametrize("change", ["cpu", "jaxlib", "xla_flags", "devices"])
def test_an_executable_kept_for_another_machine_is_not_loaded(store, monkeypatch,
                                                             change):
    from jax.experimental import serialize_executable

    first = _small()
    (theirs,) = _executables(store)
    their_bytes = theirs.read_bytes()
    loads = []
    load = serialize_executable.deserialize_and_load
    monkeypatch.setattr(serialize_executable, "deserialize_and_load",
                        lambda *a, **k: loads.append(1) or load(*a, **k))
    _foreign(monkeypatch, change)
    _exported.enable(str(store))  # this machine's process
    assert _bits(_small()) == _bits(first)
    assert not loads
    ours = [path for path in _executables(store) if path != theirs]
    assert len(ours) == 1 and theirs.read_bytes() == their_bytes
    # Even under our name, an entry whose header names another machine is not run:
    # it is replaced by ours.
    ours[0].write_bytes(their_bytes)
    _exported.enable(str(store))
    assert _bits(_small()) == _bits(first)
    assert not loads
    header = ours[0].read_bytes()[len(_exported._EXECUTABLE_MAGIC) + 32:].split(
        b"\n", 1)[0]
    assert json.loads(header)["machine"] == _exported._machine()


def test_where_the_cpu_cannot_be_told_only_the_trace_is_kept(store, monkeypatch):
    monkeypatch.setattr(_exported, "_cpu_features", lambda: None)
    _exported.enable(str(store))
    result = _small()
    assert not _executables(store) and list(store.glob("small-*.jaxexport"))
    expected = np.linalg.solve(MATRIX.astype(np.float64), VECTOR)
    assert np.allclose(result["x"], expected, rtol=1e-5)


# A new process loads the kept executable (LAPACK's routines filled in first,
# without importing scipy.linalg) and prints its result's bits; it must not trace.
# SciPy's linear algebra is whole afterwards.
_CHILD = """
import sys
import numpy as np
from fitshade._fit import exported
def never(*args):
    raise AssertionError("traced")
exported.enable(sys.argv[1])
matrix = (np.eye(4) * 4 + np.full((4, 4), 0.5)).astype(np.float32)
vector = np.arange(4, dtype=np.float32)
out = exported.solve(never, {"x": 0}, (matrix, vector), (), {}, kind="small")
assert "scipy.linalg" not in sys.modules
import scipy.linalg
assert scipy.linalg.cython_blas and scipy.linalg.cython_lapack
assert np.allclose(scipy.linalg.solve(matrix, vector), out["x"], rtol=1e-5)
print(np.asarray(out["x"]).tobytes().hex())
"""


def test_a_new_process_runs_the_kept_executable(store):
    made = _small()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _CHILD, str(store)], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == np.asarray(made["x"]).tobytes().hex()
