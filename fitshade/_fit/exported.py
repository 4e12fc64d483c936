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
import sys
import tempfile

import jax

from .cache import BoundedCache
from .pixels import on_device

_FOLDER: str | None = None
_LOADED = BoundedCache(32)  # the traces this process has loaded or made
_SOURCE_HASH: str | None = None
_MAGIC = b"fitshade-trace-1\n"  # then the payload's SHA-256, then the payload
_WARNED = False


def enable(folder: str | None) -> None:
    """Keep traced fits in `folder` (None turns it off)."""
    global _FOLDER
    _FOLDER = folder
    _LOADED.clear()


def enabled() -> bool:
    return _FOLDER is not None


def _source_hash() -> str:
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        digest = hashlib.sha256()
        # What a trace depends on: the engine and the modules it is built from
        # (not the command line, the readers or the bench).
        root = pathlib.Path(__file__).parents[1]
        for path in sorted([*root.glob("*.py"), *root.glob("_fit/*.py")]):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
        _SOURCE_HASH = digest.hexdigest()
    return _SOURCE_HASH


def solve(solve_function, template, arrays: tuple, static: tuple,
          compiler_options: dict):
    """`solve_function(*arrays, *static)` through a saved (or newly saved) trace.

    `template` has the structure of the result (the trace returns its leaves);
    `arrays` is a pytree of arrays (and Nones); `static` holds everything else and
    is part of the key, by its `repr`. `compiler_options` go to XLA.
    """
    leaves, treedef = jax.tree_util.tree_flatten(arrays)
    leaves = [on_device(leaf) for leaf in leaves]
    signature = [(leaf.shape, str(leaf.dtype)) for leaf in leaves]
    key_text = repr((treedef, signature, static, jax.__version__,
                     jax.default_backend(), _source_hash()))
    key = hashlib.sha256(key_text.encode()).hexdigest()[:32]
    entry = _LOADED.get(key, lambda: _prepare(key, solve_function, treedef, leaves,
                                              static, compiler_options))
    out_tree = jax.tree_util.tree_structure(template)
    return jax.tree_util.tree_unflatten(out_tree, entry(*leaves))


def _prepare(key, solve_function, treedef, leaves, static, compiler_options):
    def flat(*leaves):
        unflat = jax.tree_util.tree_unflatten(treedef, leaves)
        return jax.tree_util.tree_leaves(solve_function(*unflat, *static))

    specs = [jax.ShapeDtypeStruct(leaf.shape, leaf.dtype) for leaf in leaves]
    exported = _load(key, specs)
    if exported is None:
        try:
            exported = jax.export.export(jax.jit(flat))(*specs)
        except ValueError:
            # A solver whose trace cannot be kept (e.g. a LAPACK call without
            # jax.export's compatibility guarantee): fit it in this process only.
            exported = None
        else:
            _save(key, exported)
    function = flat if exported is None else exported.call
    return jax.jit(function, compiler_options=compiler_options)


def _path(key: str) -> str:
    return os.path.join(_FOLDER, f"fit-{key}.jaxexport")


def _load(key: str, specs):
    """The saved trace for `key`, or None when there is none or it is damaged (a
    damaged one is removed, said once, and made again)."""
    try:
        with open(_path(key), "rb") as file:
            data = file.read()
    except OSError:
        return None
    head = len(_MAGIC)
    payload = data[head + 32:]
    try:
        if data[:head] != _MAGIC or hashlib.sha256(payload).digest() != data[
                head:head + 32]:
            raise ValueError("checksum")
        exported = jax.export.deserialize(bytearray(payload))
        if [(a.shape, a.dtype) for a in exported.in_avals] != [
                (s.shape, s.dtype) for s in specs]:
            raise ValueError("signature")
    except Exception:  # noqa: BLE001 - any damage means: make it again
        _drop(_path(key))
        return None
    return exported


def _drop(path: str) -> None:
    global _WARNED
    try:
        os.remove(path)
    except OSError:
        pass
    if not _WARNED:
        _WARNED = True
        print(f"fitshade: a damaged cache entry was removed and is being rebuilt "
              f"({os.path.basename(path)})", file=sys.stderr)


def _save(key: str, exported) -> None:
    """Write atomically: a temporary file in the same folder, then a rename, so a
    killed process never leaves half an entry under the final name."""
    try:
        os.makedirs(_FOLDER, exist_ok=True)
        payload = bytes(exported.serialize())
        handle, temporary = tempfile.mkstemp(dir=_FOLDER, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as file:
                file.write(_MAGIC + hashlib.sha256(payload).digest() + payload)
            os.replace(temporary, _path(key))
        except BaseException:
            os.remove(temporary)
            raise
    except OSError:
        pass  # an unwritable cache only costs time
