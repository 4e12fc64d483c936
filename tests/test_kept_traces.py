"""Fits kept on disk as traces (what the command line turns on,
`fitshade.kept_traces`): a later process loads them without tracing and fits as
the direct program does; damaged entries are rebuilt, never run."""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from helpers import same_fit

import data_synth
import fitshade as fs
from fitshade import kept_traces
from fitshade.fitting import clear_geometry_cache

SIZE = 64
SPHERE = (32.0, 32.0, 28.0)
LIGHT = (0.3, 0.4, 1.0)
SCENE = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))


@pytest.fixture
def store(tmp_path):
    kept_traces.enable(str(tmp_path))
    yield tmp_path
    kept_traces.enable(None)


def _blinn_image():
    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="blinn", alpha=40.0,
        specular=(0.6, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), light=LIGHT)
    return data_synth.add_noise(linear, 0.01, seed=2).astype(np.float32)


def _cannot_trace(*args, **kwargs):
    raise AssertionError("traced where a kept trace should have been loaded")


def test_a_kept_trace_fits_as_the_direct_program_without_tracing(store, monkeypatch):
    image = _blinn_image()
    clear_geometry_cache()  # the lobes are kept too
    made = fs.fit(image, SCENE, fs.Blinn())  # traced here, then kept
    assert len(list(store.glob("fit-*.jaxexport"))) == 1
    assert len(list(store.glob("lobes-*.jaxexport"))) == 1
    kept_traces.enable(str(store))  # as a new process
    clear_geometry_cache()
    with monkeypatch.context() as patch:
        patch.setattr(jax.export, "export", _cannot_trace)
        loaded = fs.fit(image, SCENE, fs.Blinn())
    kept_traces.enable(None)
    direct = fs.fit(image, SCENE, fs.Blinn())
    assert abs(float(direct.material.alpha) / 40.0 - 1) < 0.05
    for result in (made, loaded):
        assert same_fit(result.material.alpha, direct.material.alpha,
                        direct.stderr.alpha)
        assert bool(result.converged) == bool(direct.converged)
        assert fs.reason_name(result.reason) == fs.reason_name(direct.reason)


def test_the_sphere_derivatives_are_kept_and_widen_the_errors_alike(store):
    # The sphere's uncertainty (a sphere found from the outline) enters the
    # errors through a second program, kept as its own trace.
    image = _blinn_image()
    sigma = (0.05, 0.05, 0.03)
    kept = fs.fit(image, SCENE, fs.Blinn(), sphere_uncertainty=sigma)
    assert len(list(store.glob("sphere-*.jaxexport"))) == 1
    kept_traces.enable(None)
    direct = fs.fit(image, SCENE, fs.Blinn(), sphere_uncertainty=sigma)
    plain = fs.fit(image, SCENE, fs.Blinn())
    assert float(direct.stderr.alpha) > float(plain.stderr.alpha)
    np.testing.assert_allclose(
        np.asarray(kept.stderr.alpha), np.asarray(direct.stderr.alpha), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(kept.stderr.specular),
                               np.asarray(direct.stderr.specular), rtol=1e-4)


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
    assert float(result.material.alpha) == pytest.approx(20.0, rel=1e-3)


# A small program with a LAPACK call (as the fit has), for the store's mechanics.
def _spd_solve(matrix, vector):
    return {"x": jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(matrix),
                                            vector)}


MATRIX = (np.eye(4) * 4 + np.full((4, 4), 0.5)).astype(np.float32)
VECTOR = np.arange(4, dtype=np.float32)
TEMPLATE = {"x": 0}
EXPECTED = np.linalg.solve(MATRIX.astype(np.float64), VECTOR)


def _small():
    return kept_traces.solve(_spd_solve, TEMPLATE, (MATRIX, VECTOR), (), {},
                             kind="small")


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_damaged_trace_is_removed_and_rebuilt(store, damage, capsys):
    assert np.allclose(_small()["x"], EXPECTED, rtol=1e-5)
    (trace,) = store.glob("small-*.jaxexport")
    data = trace.read_bytes()
    trace.write_bytes({"truncate": data[: len(data) // 2],
                       "garbage": bytes(range(256)) * 64, "empty": b""}[damage])
    capsys.readouterr()
    kept_traces.enable(str(store))  # a new process finds the damaged entry
    assert np.allclose(_small()["x"], EXPECTED, rtol=1e-5)
    assert "damaged cache entry" in capsys.readouterr().err
    # Rebuilt: whole again, and a new process loads it without a word.
    assert trace.exists() and len(trace.read_bytes()) > len(data) // 2
    kept_traces.enable(str(store))
    assert np.allclose(_small()["x"], EXPECTED, rtol=1e-5)
    assert capsys.readouterr().err == ""


# A new process loads the kept trace and must not trace the function again.
_CHILD = """
import sys
import numpy as np
from fitshade import kept_traces
def never(*args):
    raise AssertionError("traced")
kept_traces.enable(sys.argv[1])
matrix = (np.eye(4) * 4 + np.full((4, 4), 0.5)).astype(np.float32)
vector = np.arange(4, dtype=np.float32)
out = kept_traces.solve(never, {"x": 0}, (matrix, vector), (), {}, kind="small")
print(" ".join(repr(float(v)) for v in np.asarray(out["x"])))
"""


def test_a_new_process_runs_the_kept_trace(store):
    _small()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _CHILD, str(store)], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    values = [float(v) for v in out.stdout.split()[-4:]]
    assert np.allclose(values, EXPECTED, rtol=1e-5)
