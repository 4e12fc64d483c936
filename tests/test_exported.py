"""Traced fits kept on disk (what the command line turns on) give the same fits."""

import numpy as np
import pytest

import data_synth
import fitshade as fs
from fitshade._fit import exported as _exported

SIZE = 64
SPHERE = (32.0, 32.0, 28.0)
LIGHT = (0.3, 0.4, 1.0)


@pytest.fixture
def store(tmp_path):
    _exported.enable(str(tmp_path))
    yield tmp_path
    _exported.enable(None)


def test_a_stored_fit_matches_the_direct_one(store):
    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="blinn", alpha=40.0,
        specular=(0.6, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), light=LIGHT)
    image = data_synth.add_noise(linear, 0.01, seed=2).astype(np.float32)
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    stored = fs.fit(image, scene, fs.Blinn())
    assert len(list(store.glob("fit-*.jaxexport"))) == 1
    _exported.enable(str(store))  # as a new process: load from the file
    loaded = fs.fit(image, scene, fs.Blinn())
    _exported.enable(None)
    direct = fs.fit(image, scene, fs.Blinn())
    assert abs(float(direct.material.alpha) / 40.0 - 1) < 0.05
    for result in (stored, loaded):
        assert float(result.material.alpha) == pytest.approx(
            float(direct.material.alpha), rel=1e-6)
        assert np.allclose(result.material.specular, direct.material.specular,
                           rtol=1e-6)
        assert bool(result.converged) == bool(direct.converged)
        assert result.result == direct.result
        assert int(result.steps) == int(direct.steps)


def test_a_solver_whose_trace_cannot_be_stored_still_fits(store):
    # GaussNewton's automatic linear solver (QR) calls LAPACK's ormqr, which
    # jax.export does not keep: the fit runs in the process and stores nothing.
    import optimistix as optx

    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="phong", alpha=20.0,
        specular=(0.6, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), light=LIGHT)
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    solver = optx.GaussNewton(rtol=1e-4, atol=1e-5)
    result = fs.fit(linear.astype(np.float32), scene, fs.Phong(), solver=solver)
    assert not list(store.glob("fit-*.jaxexport"))
    assert bool(result.converged)
    assert float(result.material.alpha) == pytest.approx(20.0, rel=1e-4)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_damaged_entry_is_rebuilt(store, damage, capsys):
    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="blinn", alpha=40.0,
        specular=(0.6, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), light=LIGHT)
    image = linear.astype(np.float32)
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    first = fs.fit(image, scene, fs.Blinn())
    (entry,) = store.glob("fit-*.jaxexport")
    data = entry.read_bytes()
    entry.write_bytes({"truncate": data[: len(data) // 2],
                       "garbage": bytes(range(256)) * 64, "empty": b""}[damage])
    capsys.readouterr()
    _exported.enable(str(store))  # a new process finds the damaged entry
    again = fs.fit(image, scene, fs.Blinn())
    assert float(again.material.alpha) == pytest.approx(
        float(first.material.alpha), rel=1e-6)
    assert len(capsys.readouterr().err.strip().splitlines()) <= 1
    # Rebuilt: the entry is whole again and loads without a word.
    assert entry.read_bytes() == data or len(entry.read_bytes()) > 1000
    _exported.enable(str(store))
    fs.fit(image, scene, fs.Blinn())
    assert capsys.readouterr().err == ""
