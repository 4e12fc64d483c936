"""The specular lobes: analytic cases, and finite values and gradients everywhere."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import MODELS
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import fitshade as fs
from fitshade.models import halfway

Z = (0.0, 0.0, 1.0)


def lobe(model, normal, light, view, alpha, ks=1.0):
    return ks * model.specular(jnp.asarray(normal), jnp.asarray(light),
                               jnp.asarray(view), jnp.asarray(alpha))


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("alpha", [0.1, 1.0, 37.0, 1e4])
def test_mirror_geometry_gives_exactly_ks(model, alpha):
    assert lobe(model, Z, Z, Z, alpha, ks=0.625) == 0.625


@pytest.mark.parametrize("model", MODELS)
def test_off_axis_mirror_gives_ks(model):
    # L and V mirrored about N: R = V for Phong, H = N for Blinn.
    theta = 0.7
    light = (math.sin(theta), 0.0, math.cos(theta))
    view = (-math.sin(theta), 0.0, math.cos(theta))
    assert lobe(model, Z, light, view, 50.0, ks=0.5) == pytest.approx(0.5, rel=1e-5)


@pytest.mark.parametrize("model", MODELS)
def test_light_below_the_horizon_gives_zero(model):
    assert lobe(model, Z, (0.3, 0.0, -0.2), Z, 2.0) == 0.0
    assert lobe(model, Z, (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 2.0) == 0.0


@pytest.mark.parametrize("model", MODELS)
def test_viewer_below_the_horizon_gives_zero(model):
    # Phong's R·V is positive here (0.72), but the point faces away from the viewer.
    light, view = (0.9, 0.0, 0.436), (-0.95, 0.0, -0.3)
    assert float(fs.Phong().cosine(jnp.asarray(Z), jnp.asarray(light) /
                                   np.linalg.norm(light), jnp.asarray(view) /
                                   np.linalg.norm(view))) > 0.5
    assert lobe(model, Z, light, view, 3.0) == 0.0


@pytest.mark.parametrize("theta", [0.1, 0.5, 1.2])
@pytest.mark.parametrize("alpha", [0.5, 4.0, 60.0])
def test_phong_known_angle(theta, alpha):
    # L = N, so R = N and R·V = cos(theta) for a viewer theta from the normal.
    view = (math.sin(theta), 0.0, math.cos(theta))
    expected = math.cos(theta) ** alpha
    assert lobe(fs.Phong(), Z, Z, view, alpha) == pytest.approx(expected, rel=2e-5)


@pytest.mark.parametrize("theta", [0.1, 0.5, 1.2])
@pytest.mark.parametrize("alpha", [0.5, 4.0, 60.0])
def test_blinn_known_angle(theta, alpha):
    # L = V theta from the normal, so H = L and N·H = cos(theta).
    direction = (math.sin(theta), 0.0, math.cos(theta))
    expected = math.cos(theta) ** alpha
    got = lobe(fs.Blinn(), Z, direction, direction, alpha)
    assert got == pytest.approx(expected, rel=2e-5)


def test_blinn_opposite_light_and_viewer_is_defined():
    # L = −V: H is undefined; the documented limit is a zero lobe, finite gradients.
    n = jnp.asarray([0.6, 0.0, 0.8])
    light, view = jnp.asarray([1.0, 0.0, 0.0]), jnp.asarray([-1.0, 0.0, 0.0])
    grads = jax.grad(lambda lt, vw: fs.Blinn().specular(n, lt, vw, 2.0), (0, 1))(light,
                                                                          view)
    assert fs.Blinn().specular(n, light, view, 2.0) == 0.0
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
    assert jnp.all(halfway(light, view) == 0)


# --------------------------------------------------------------- property tests

BATCH = 64


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular(v, r):
    w = np.cross(v, r)
    return _unit(w)


@st.composite
def geometries(draw):
    """A batch of random geometries, a quarter of them on an exact boundary."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    normal = _unit(rng.normal(size=(BATCH, 3)))
    light = rng.normal(size=(BATCH, 3)) * rng.uniform(0.1, 3.0, (BATCH, 1))
    view = rng.normal(size=(BATCH, 3))
    alpha = np.exp(rng.uniform(np.log(0.1), np.log(1e4), BATCH))
    kind = draw(hnp.arrays(np.int64, BATCH, elements=st.integers(0, 7)))
    r = _unit(rng.normal(size=(BATCH, 3)))
    # N·L = 0
    light = np.where((kind == 1)[:, None], _perpendicular(normal, r), light)
    # R·V = 0 (R computed from the unit light)
    unit_l = _unit(light)
    mirror = 2 * np.sum(unit_l * normal, -1, keepdims=True) * normal - unit_l
    view = np.where((kind == 2)[:, None], _perpendicular(mirror, r), view)
    # N·H = 0: L and V symmetric about an H perpendicular to N
    h = _perpendicular(normal, r)
    t = _perpendicular(h, rng.normal(size=(BATCH, 3))) * 0.5
    light = np.where((kind == 3)[:, None], h + t, light)
    view = np.where((kind == 3)[:, None], h - t, view)
    # L = −V
    view = np.where((kind == 4)[:, None], -light, view)
    # L = V = N (the mirror peak) and grazing light
    light = np.where((kind == 5)[:, None], normal, light)
    view = np.where((kind == 5)[:, None], normal, view)
    grazing = normal * 1e-7 + _perpendicular(normal, r)
    light = np.where((kind == 6)[:, None], grazing, light)
    return normal, light, view, alpha, rng.uniform(0.0, 2.0, BATCH)


def _one(model, n, lt, v, a, ks):
    return ks * model.specular(n, lt, v, a)


@functools.cache
def _value_and_grads(model):
    grad = jax.grad(functools.partial(_one, model), argnums=(0, 1, 2, 3, 4))
    return jax.jit(jax.vmap(lambda *x: (_one(model, *x), grad(*x))))


@functools.cache
def _batched(model):
    return jax.jit(jax.vmap(functools.partial(_one, model)))


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@given(geometry=geometries())
def test_values_and_gradients_are_finite(model, dtype, geometry):
    with jax.enable_x64(dtype == np.float64):
        args = [jnp.asarray(x, dtype) for x in geometry]
        value, grads = _value_and_grads(model)(*args)
        assert value.dtype == dtype
        assert bool(jnp.all(jnp.isfinite(value)))
        for g in grads:
            assert bool(jnp.all(jnp.isfinite(g)))
        assert bool(jnp.all(value >= 0))


@pytest.mark.parametrize("model", MODELS)
@given(geometry=geometries())
def test_gradients_match_finite_differences(model, geometry):
    with jax.enable_x64(True):
        args = [jnp.asarray(x, np.float64) for x in geometry]
        n, lt, v, alpha, _ = args
        _, grads = _value_and_grads(model)(*args)
        unit_l = lt / jnp.linalg.norm(lt, axis=-1, keepdims=True)
        unit_v = v / jnp.linalg.norm(v, axis=-1, keepdims=True)
        cosine = model.cosine(n, unit_l, unit_v)
        # Smooth where no condition is near its switch.
        smooth = (
            (jnp.abs(jnp.sum(n * unit_l, -1)) > 1e-3)
            & (jnp.abs(jnp.sum(n * unit_v, -1)) > 1e-3)
            & (jnp.abs(cosine) > 1e-3)
            & (jnp.linalg.norm(unit_l + unit_v, axis=-1) > 1e-2)
        )
        rng = np.random.default_rng(0)
        for index in range(4):
            shape = (len(alpha), 3) if index < 3 else (len(alpha),)
            tangent = jnp.asarray(rng.normal(size=shape))

            def along(x, index=index):
                return _batched(model)(*args[:index], x, *args[index + 1 :])

            # Relative steps keep alpha's direction resolvable up to 1e4.
            step = 1e-7 if index < 3 else 1e-7 * alpha
            numeric = (along(args[index] + step * tangent)
                       - along(args[index] - step * tangent)) / (2 * step)
            g = grads[index]
            analytic = jnp.sum(g * tangent, -1) if index < 3 else g * tangent
            value = _batched(model)(*args)
            # Rounding in the difference quotient is ~1e-9 of the value.
            tolerance = 1e-4 * jnp.abs(analytic) + 1e-8 * (1 + value * alpha)
            bad = smooth & (jnp.abs(numeric - analytic) > tolerance)
            assert not bool(jnp.any(bad)), "normal light view alpha".split()[index]
