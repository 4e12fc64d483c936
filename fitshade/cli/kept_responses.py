"""Pixel responses found from outlines, kept between runs of the command.

Reading the sampling and the lens blur off a sphere's outline costs a second or
more per image, and gives the same answer every time for the same pixels: a
second `fitshade fit` of an image (another model, another `--free`) takes the
response the first one found. Each entry is keyed by the SHA-256 of everything
the answer depends on: the linear pixels, the scene's values, the options that
ask for it and the source of the code that finds it, so that changing any of
them finds the response again.

An entry is a small JSON file, written atomically (a temporary file, then a
rename). Anything unreadable, or not a valid response, counts as absent and is
replaced; a cache folder that cannot be written only costs the time.
"""

import hashlib
import json
import os

import numpy as np

_FOLDER: str | None = None
_FIELDS = ("supersample", "known", "blur", "blur_stderr")


def enable(folder: str | None) -> None:
    """Keep found responses in `folder` (None turns it off)."""
    global _FOLDER
    _FOLDER = folder


def found(images: np.ndarray, scene, options: tuple, find):
    """`find()` (a `PixelResponse` of `images` and `scene`), kept under a key of
    `images`, `scene`'s values and `options` (hashable values that change what
    `find` returns)."""
    if _FOLDER is None:
        return find()
    path = os.path.join(_FOLDER, _key(images, scene, options) + ".json")
    kept = _read(path)
    if kept is not None:
        return kept
    response = find()
    _write(path, response)
    return response


def _key(images: np.ndarray, scene, options: tuple) -> str:
    import jax

    digest = hashlib.sha256()
    pixels = np.ascontiguousarray(images)
    digest.update(repr((pixels.shape, str(pixels.dtype), options,
                        jax.tree_util.tree_structure(scene),
                        _source_hash())).encode())
    for leaf in jax.tree_util.tree_leaves(scene):
        value = np.asarray(leaf)
        digest.update(repr((value.shape, str(value.dtype))).encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    digest.update(memoryview(pixels).cast("B"))
    return digest.hexdigest()[:40]


def _source_hash() -> str:
    """The code a found response depends on: detection, the response, the scene
    and the image readers' conventions."""
    from ..kept_traces import source_hash

    return source_hash(("", "detect", "_fit"))


def _read(path: str):
    """The response kept at `path`, or None (absent, damaged or invalid)."""
    from ..response import PixelResponse

    try:
        with open(path, encoding="utf-8") as file:
            values = json.load(file)
        if sorted(values) != sorted(_FIELDS):
            raise ValueError("fields")
        k, known, blur, blur_stderr = (values[name] for name in _FIELDS)
        if not (isinstance(known, bool) and all(
                isinstance(v, float | int) and not isinstance(v, bool)
                and np.isfinite(v) and v >= 0 for v in (blur, blur_stderr))):
            raise ValueError("values")
        return PixelResponse(k, known=known, blur=float(blur),
                             blur_stderr=float(blur_stderr))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError):
        # Damaged (or written by other code): found again and replaced.
        return None


def _write(path: str, response) -> None:
    from ..kept_traces import write_atomic

    values = {name: getattr(response, name) for name in _FIELDS}
    values["supersample"] = int(values["supersample"])
    values["known"] = bool(values["known"])
    values = {k: (float(v) if isinstance(v, np.floating) else v)
              for k, v in values.items()}
    write_atomic(_FOLDER, path, json.dumps(values).encode())
