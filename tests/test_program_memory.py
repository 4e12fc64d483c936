"""`fitshade.program_memory`: a process near its limit of memory maps drops its
compiled programs before the next fit, and fits on as before."""

import jax
import numpy as np
import pytest

import data_synth as ds
import fitshade as fs
from fitshade import program_memory

pytestmark = pytest.mark.skipif(program_memory.limit() == 0,
                                reason="no limit of memory maps to count against")

SIZE, SPHERE, LIGHT = 48, (24.0, 24.0, 20.0), (0.3, 0.2, 1.0)


def _fit(size: int = SIZE):
    image = ds.render_sphere(size, size, sphere=SPHERE, alpha=30.0, specular=0.5,
                             diffuse=0.3, ambient=0.02, light=LIGHT)
    scene = fs.Scene(size, size, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    return fs.fit(image.astype(np.float32), scene, fs.Phong(), supersample=1)


def test_a_crowded_process_drops_its_programs_and_fits_alike(monkeypatch):
    before = _fit(SIZE)
    # Any compilation now leaves the process "crowded": the next fit first drops
    # every compiled program, so the mappings fall, and it compiles again.
    monkeypatch.setattr(program_memory, "SHARE", 0.0)
    jax.jit(lambda x: x * 3.0 + 1.0)(np.float32(2.0))  # any compilation
    held = program_memory.mappings()
    monkeypatch.setattr(program_memory, "SHARE", 1.0)
    program_memory.release_if_crowded()
    assert program_memory.mappings() < held - 200
    after = _fit(SIZE)
    assert float(after.material.alpha) == pytest.approx(
        float(before.material.alpha), rel=1e-5)
    assert bool(after.converged)


def test_the_share_is_of_the_process_limit():
    held = program_memory.mappings()
    assert 0 < held < program_memory.limit()
    assert program_memory.crowded(share=0.0)
    assert not program_memory.crowded(share=1.0)
