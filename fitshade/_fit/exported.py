"""Fits kept on disk, compiled and traced, so that a new process neither traces nor
compiles them.

JAX's persistent compilation cache skips XLA's compilation on a second run, but not
JAX's tracing of the fit, its lowering, nor the cache's own look-up. The command
line, which owns its process and its cache folder, turns this store on: per
configuration (image shape, model, `Free`, solver, step limit, and the versions of
fitshade's source and of JAX) it keeps

- the compiled executable (`*.executable`), which a later run loads and calls
  directly. It is specific to the machine: it is kept per jax/jaxlib version,
  backend, device kind and count, XLA flags and options, and host CPU features, so
  that a folder shared by other machines never runs code built for another CPU;
- the traced program (`*.jaxexport`, `jax.export`), from which an executable is
  compiled where none fits (another machine, a damaged file), or which is called
  through `jax.jit` where an executable cannot be kept at all.

Every entry is written atomically and checked on load (magic line, SHA-256); a
damaged one is removed, said once on stderr, and made again. Library users are
unaffected unless they call `enable`. Like JAX's own compilation cache, the folder
is trusted: loading an executable runs the code in it.
"""

import functools
import hashlib
import importlib.machinery
import importlib.util
import json
import os
import pathlib
import platform
import sys
import tempfile
import threading

import jax
import jaxlib

from .cache import BoundedCache

_FOLDER: str | None = None
_LOADED = BoundedCache(32)  # the programs this process has loaded or made
_SOURCE_HASH: str | None = None
_MACHINE: list = []  # [description or None] once asked
# Each file is its magic line, the payload's SHA-256, then the payload.
_TRACE_MAGIC = b"fitshade-trace-1\n"
_EXECUTABLE_MAGIC = b"fitshade-executable-1\n"
_WARNED = False


def enable(folder: str | None) -> None:
    """Keep compiled and traced fits in `folder` (None turns it off)."""
    global _FOLDER
    _FOLDER = folder
    _LOADED.clear()
    _MACHINE.clear()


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
    from .pixels import on_device  # pixels, which calls this module, imports it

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


def _prepare(key, solve_function, treedef, leaves, static, compiler_options):
    """The callable for `key`: a kept executable, else one compiled (and kept) from
    the kept or a new trace, else the function compiled in this process only."""
    specs = [jax.ShapeDtypeStruct(leaf.shape, leaf.dtype) for leaf in leaves]
    machine = _machine()
    executable = None
    if machine is not None:
        executable = _path(key, _executable_suffix(machine, compiler_options))
        compiled = _load_executable(executable, machine, specs)
        if compiled is not None:
            return compiled

    def flat(*leaves):
        unflat = jax.tree_util.tree_unflatten(treedef, leaves)
        return jax.tree_util.tree_leaves(solve_function(*unflat, *static))

    exported = _load_trace(key, specs)
    if exported is None:
        exported = _make_trace(key, flat, specs)
    if exported is None:
        return jax.jit(flat, compiler_options=compiler_options)
    if executable is None:
        return jax.jit(exported.call, compiler_options=compiler_options)
    return _compile_and_keep(executable, machine, exported, specs, compiler_options)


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


def _machine() -> str | None:
    """What an executable compiled here is compiled for, or None where that cannot
    be told (then no executable is kept or loaded)."""
    if not _MACHINE:
        _MACHINE.append(_describe_machine())
    return _MACHINE[0]


def _describe_machine() -> str | None:
    features = _cpu_features()
    if features is None:
        return None
    backend = jax.default_backend()
    # A loaded executable's LAPACK calls need this; where it cannot be done, none
    # is loaded.
    if backend == "cpu" and not _initialise_lapack():
        return None
    devices = jax.devices()
    return json.dumps({
        "jax": jax.__version__, "jaxlib": jaxlib.__version__, "backend": backend,
        "platform": devices[0].client.platform_version,
        "device": devices[0].device_kind, "devices": len(devices),
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "arch": platform.machine(),
        "cpu": hashlib.sha256(features.encode()).hexdigest()}, sort_keys=True)


def _cpu_features() -> str | None:
    """The host CPU's feature flags (Linux's `/proc/cpuinfo`), for which XLA
    compiles by default: code built for features this CPU lacks dies of SIGILL."""
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                name, _, value = line.partition(":")
                if name.strip() in ("flags", "Features"):
                    return " ".join(sorted(value.split()))
    except OSError:
        pass
    return None


@functools.cache
def _initialise_lapack() -> bool:
    """Fill in the LAPACK routines that XLA:CPU's linear algebra calls, which JAX
    does when it first lowers such a call: a loaded executable is never lowered,
    and would crash without them. False where this JAX has no way to."""
    try:
        from jax._src.lax.linalg import initialize_lapack
    except ImportError:
        return False
    loaded = _load_lapack_tables()
    try:
        initialize_lapack()
    finally:
        # Gone from `sys.modules` again, so that a later `import scipy.linalg` binds
        # them to the package (it gets these very modules: Cython keeps them).
        for name in loaded:
            sys.modules.pop(name, None)
    return True


_LAPACK_TABLES = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def _load_lapack_tables() -> list[str]:
    """SciPy's tables of BLAS and LAPACK routines, which JAX reads LAPACK's
    addresses from, loaded from their files and named in `sys.modules`: imported
    the usual way they first import all of `scipy.linalg`, a large part of a
    cached run. The names put there, none where this fails (JAX then imports
    them itself)."""
    if "scipy.linalg" in sys.modules:
        return []
    loaded = []
    try:
        import scipy

        for name in _LAPACK_TABLES:
            stem = os.path.join(scipy.__path__[0], *name.split(".")[1:])
            path = next(stem + suffix for suffix in importlib.machinery.
                        EXTENSION_SUFFIXES if os.path.exists(stem + suffix))
            spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            loaded.append(name)
            spec.loader.exec_module(module)
    except Exception:  # noqa: BLE001 - any surprise: leave it to JAX
        for name in loaded:
            sys.modules.pop(name, None)
        return []
    return loaded


def _executable_suffix(machine: str, compiler_options: dict) -> str:
    options = repr(sorted(compiler_options.items()))
    return hashlib.sha256((machine + options).encode()).hexdigest()[:16] + (
        ".executable")


def _load_executable(path: str, machine: str, specs):
    """The kept executable at `path`, loaded, or None when there is none, it was
    compiled for another machine, or it is damaged (then it is removed)."""
    payload = _read(path, _EXECUTABLE_MAGIC)
    if payload is None:
        return None
    from jax.experimental import serialize_executable

    try:
        head, _, serialized = payload.partition(b"\n")
        header = json.loads(head)
        if header["machine"] != machine:
            return None  # another machine's: never run it, make ours in its place
        # The executable takes and returns flat lists of leaves.
        in_tree = jax.tree_util.tree_structure((tuple(range(header["inputs"])), {}))
        out_tree = jax.tree_util.tree_structure(list(range(header["outputs"])))
        compiled = serialize_executable.deserialize_and_load(
            serialized, in_tree, out_tree, execution_devices=jax.devices()[:1])
        _check_signature(compiled.in_avals[0], specs)
    except Exception:  # noqa: BLE001 - any damage means: make it again
        _drop(path)
        return None
    return compiled


def _compile_and_keep(path: str, machine: str, exported, specs, compiler_options):
    """`exported` compiled for this machine and, where it can be, kept at `path`."""
    compiled, afresh = _compile_afresh(exported.call, specs, compiler_options)
    if afresh:
        from jax.experimental import serialize_executable

        try:
            serialized, _, _ = serialize_executable.serialize(compiled)
        except Exception:  # noqa: BLE001 - not kept; it still runs here
            return compiled
        header = json.dumps({"machine": machine, "inputs": len(specs),
                             "outputs": len(exported.out_avals)}).encode()
        _save(path, _EXECUTABLE_MAGIC, header + b"\n" + serialized)
    return compiled


_CACHE_HIT = "/jax/compilation_cache/cache_hits"


def _compile_afresh(function, specs, compiler_options):
    """`function` compiled, and whether XLA compiled it here: on XLA:CPU an
    executable that JAX's persistent compilation cache supplied serialises without
    its kernels, so only a fresh one may be kept. This compilation is named apart
    and not written to that cache, so that a rebuilt entry is compiled afresh too.
    """
    def kept_program(*leaves):
        return function(*leaves)

    hits = []
    thread = threading.get_ident()

    def listen(event, **_):
        # Only this thread's: another may load its own programs meanwhile.
        if event == _CACHE_HIT and threading.get_ident() == thread:
            hits.append(event)

    least = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.monitoring.register_event_listener(listen)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float("inf"))
    try:
        compiled = jax.jit(kept_program, compiler_options=compiler_options).lower(
            *specs).compile()
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", least)
        jax.monitoring.unregister_event_listener(listen)
    return compiled, not hits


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
    """Write atomically: a temporary file in the same folder, then a rename, so a
    killed process never leaves half an entry under the final name."""
    try:
        os.makedirs(_FOLDER, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=_FOLDER, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as file:
                file.write(magic + hashlib.sha256(payload).digest() + payload)
            os.replace(temporary, path)
        except BaseException:
            os.remove(temporary)
            raise
    except OSError:
        pass  # an unwritable cache only costs time
