"""Fits kept on disk as traced programs (`jax.export`), so that a new process does
not trace and lower them again: `enable(folder)` turns it on for the process.

JAX's persistent compilation cache skips XLA's compilation on a second run, but not
JAX's tracing of the fit and its lowering. The command line, which owns its process
and its cache folder, turns this store on: per configuration (image shape, model,
`Free`, solver, step limit, and the versions of fitshade's source and of JAX) it
keeps the traced program (`*.jaxexport`), which a later run deserialises and calls
through `jax.jit`; its compilation is then what JAX's persistent cache holds.

Only public JAX APIs are used (`jax.export`, `jax.jit`). Every entry is written
atomically and checked on load (magic line, SHA-256, the signature); a damaged one
is removed, said once on stderr, and made again. Library users are unaffected
unless they call `enable`.
"""

import functools
import hashlib
import os
import pathlib
import sys
import tempfile

import jax

from . import program_memory
from ._fit.cache import BoundedCache
from ._fit.device import on_device

_FOLDER: str | None = None
_LOADED = BoundedCache(32)  # the programs this process has loaded or made
# Each file is its magic line, the payload's SHA-256, then the payload.
_TRACE_MAGIC = b"fitshade-trace-1\n"
_WARNED = False


def enable(folder: str | None) -> None:
    """Keep traced fits in `folder` (None turns it off). A damaged entry found
    after this is said once on stderr."""
    global _FOLDER, _WARNED
    _FOLDER = folder
    _WARNED = False
    _LOADED.clear()


def enabled() -> bool:
    return _FOLDER is not None


def solve(solve_function, template, arrays: tuple, static: tuple,
          compiler_options: dict, kind: str = "fit"):
    """`solve_function(*arrays, *static)` through a kept (or newly kept) program.

    `template` has the structure of the result (the program returns its leaves);
    `arrays` is a pytree of arrays (and Nones); `static` holds everything else and
    is part of the key, by its `repr`. `compiler_options` go to XLA. `kind` names
    the files (`fit-…`), one prefix per function.
    """
    program_memory.release_if_crowded()
    leaves, treedef = jax.tree_util.tree_flatten(arrays)
    leaves = [on_device(leaf) for leaf in leaves]
    signature = [(leaf.shape, str(leaf.dtype)) for leaf in leaves]
    key_text = repr((kind, treedef, signature, static, jax.__version__,
                     jax.default_backend(), jax.config.jax_enable_x64,
                     _source_hash()))
    key = f"{kind}-{hashlib.sha256(key_text.encode()).hexdigest()[:32]}"
    program = _LOADED.get(key, lambda: _prepare(
        key, solve_function, treedef, leaves, static, compiler_options))
    out_tree = jax.tree_util.tree_structure(template)
    return jax.tree_util.tree_unflatten(out_tree, program(*leaves))


def _source_hash() -> str:
    # What a trace depends on: the engine and the modules it is built from (not
    # the command line, the readers or the bench).
    return source_hash(("", "_fit"))


@functools.cache
def source_hash(folders: tuple) -> str:
    """The SHA-256 of fitshade's `*.py` files in `folders` (relative to the
    package, "" for its own), for keys of what that code computes."""
    digest = hashlib.sha256()
    root = pathlib.Path(__file__).parent
    for path in sorted(p for folder in folders for p in (root / folder).glob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _prepare(key, solve_function, treedef, leaves, static, compiler_options):
    """The callable for `key`: the kept (or a newly kept) trace, compiled by
    `jax.jit`, else the function compiled in this process only."""
    specs = [jax.ShapeDtypeStruct(leaf.shape, leaf.dtype) for leaf in leaves]

    def flat(*leaves):
        unflat = jax.tree_util.tree_unflatten(treedef, leaves)
        return jax.tree_util.tree_leaves(solve_function(*unflat, *static))

    exported = _load_trace(key, specs)
    if exported is None:
        exported = _make_trace(key, flat, specs)
    if exported is None:
        return jax.jit(flat, compiler_options=compiler_options)
    return jax.jit(exported.call, compiler_options=compiler_options)


def _path(key: str, suffix: str) -> str:
    return os.path.join(_FOLDER, f"{key}.{suffix}")


def _load_trace(key: str, specs):
    """The kept trace for `key`, or None when there is none or it is damaged."""
    path = _path(key, "jaxexport")
    payload = _read(path, _TRACE_MAGIC)
    if payload is None:
        return None
    try:
        exported = jax.export.deserialize(bytearray(payload))
        _check_signature(exported.in_avals, specs)
    except Exception:  # noqa: BLE001 - any damage means: make it again
        _drop(path)
        return None
    return exported


def _check_signature(avals, specs) -> None:
    """A ValueError unless a kept program takes the shapes and dtypes of `specs`."""
    if [(a.shape, a.dtype) for a in avals] != [(s.shape, s.dtype) for s in specs]:
        raise ValueError("signature")


def _make_trace(key: str, flat, specs):
    """`flat` traced for `specs` and kept, or None where its trace cannot be kept
    (e.g. a LAPACK call without jax.export's compatibility guarantee)."""
    try:
        exported = jax.export.export(jax.jit(flat))(*specs)
    except ValueError:
        return None
    _save(_path(key, "jaxexport"), _TRACE_MAGIC, bytes(exported.serialize()))
    return exported


def _read(path: str, magic: bytes) -> bytes | None:
    """The payload of the entry at `path`; None when there is none, or when it is
    damaged (then it is removed, said once)."""
    try:
        with open(path, "rb") as file:
            data = file.read()
    except OSError:
        return None
    head = len(magic)
    payload = data[head + 32:]
    if data[:head] != magic or hashlib.sha256(payload).digest() != data[
            head:head + 32]:
        _drop(path)
        return None
    return payload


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


def _save(path: str, magic: bytes, payload: bytes) -> None:
    write_atomic(_FOLDER, path,
                 magic + hashlib.sha256(payload).digest() + payload)


def write_atomic(folder: str, path: str, data: bytes) -> None:
    """Write `data` to `path` in `folder` atomically: a temporary file in the
    same folder, then a rename, so a killed process never leaves half an entry
    under the final name. A cache that cannot be written only costs time:
    nothing is raised."""
    try:
        os.makedirs(folder, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as file:
                file.write(data)
            os.replace(temporary, path)
        except BaseException:
            os.remove(temporary)
            raise
    except OSError:
        pass
