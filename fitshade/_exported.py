"""Traced fits kept on disk with `jax.export`, so that a new process skips tracing.

JAX's persistent compilation cache skips XLA's compilation on a second run, but not
JAX's tracing of the fit (about a second and a half of Python here). The command line,
which owns its process and its cache folder, turns this on: a fit's traced program is
serialised once per configuration (image shape, model, `Free`, solver, step limit,
and the versions of fitshade's source and of JAX) and later runs load it and call it.
Library users are unaffected unless they call `enable`.
"""

import hashlib
import os
import pathlib
import tempfile

import equinox as eqx
import jax
import optimistix as optx

from ._pixels import on_device
from .rendering import Material

_FOLDER: str | None = None
_LOADED: dict = {}
_SOURCE_HASH: str | None = None


def enable(folder: str | None) -> None:
    """Keep traced fits in `folder` (None turns it off)."""
    global _FOLDER
    _FOLDER = folder


def enabled() -> bool:
    return _FOLDER is not None


def _source_hash() -> str:
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        digest = hashlib.sha256()
        for path in sorted(pathlib.Path(__file__).parent.glob("*.py")):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
        _SOURCE_HASH = digest.hexdigest()
    return _SOURCE_HASH


def _pack(result) -> tuple:
    m, se = result.material, result.stderr
    return (m.alpha, m.specular, m.diffuse, m.ambient, se.alpha, se.specular,
            se.diffuse, se.ambient, result.light, result.rms, result.pixels,
            result.steps, result.result._value, result.identifiable,
            result.converged)


def _unpack(leaves, result_type):
    (alpha, specular, diffuse, ambient, se_alpha, se_specular, se_diffuse,
     se_ambient, light, rms, pixels, steps, code, identifiable, converged) = leaves
    code = eqx._enum.EnumerationItem(code, optx.RESULTS)
    return result_type(
        Material(alpha, specular, diffuse, ambient),
        Material(se_alpha, se_specular, se_diffuse, se_ambient),
        light, rms, pixels, steps, code, identifiable, converged,
    )


def solve(solve_function, result_type, arrays: tuple, static: tuple,
          compiler_options: dict):
    """`solve_function(*arrays, *static)` through a saved (or newly saved) trace.

    `arrays` is a pytree of arrays (and Nones); `static` holds everything else and
    is part of the key, by its `repr`. `compiler_options` go to XLA.
    """
    leaves, treedef = jax.tree_util.tree_flatten(arrays)
    leaves = [on_device(leaf) for leaf in leaves]
    signature = [(leaf.shape, str(leaf.dtype)) for leaf in leaves]
    key_text = repr((treedef, signature, static, jax.__version__,
                     jax.default_backend(), _source_hash()))
    key = hashlib.sha256(key_text.encode()).hexdigest()[:32]
    call = _LOADED.get(key)
    if call is not None:
        return _unpack(call(*leaves), result_type)

    def flat(*leaves):
        unflat = jax.tree_util.tree_unflatten(treedef, leaves)
        return _pack(solve_function(*unflat, *static))

    exported = _load(key)
    if exported is None:
        specs = [jax.ShapeDtypeStruct(leaf.shape, leaf.dtype) for leaf in leaves]
        try:
            exported = jax.export.export(jax.jit(flat))(*specs)
        except ValueError:
            # A solver whose trace cannot be kept (e.g. a LAPACK call without
            # jax.export's compatibility guarantee): fit it in this process only.
            exported = None
        else:
            _save(key, exported)
    function = flat if exported is None else exported.call
    _LOADED[key] = call = jax.jit(function, compiler_options=compiler_options)
    return _unpack(call(*leaves), result_type)


def _path(key: str) -> str:
    return os.path.join(_FOLDER, f"fit-{key}.jaxexport")


def _load(key: str):
    try:
        with open(_path(key), "rb") as file:
            return jax.export.deserialize(bytearray(file.read()))
    except (OSError, ValueError):
        return None  # missing or unreadable: trace again


def _save(key: str, exported) -> None:
    try:
        os.makedirs(_FOLDER, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=_FOLDER, suffix=".tmp")
        with os.fdopen(handle, "wb") as file:
            file.write(exported.serialize())
        os.replace(temporary, _path(key))
    except OSError:
        pass  # an unwritable cache only costs time
