"""The images a `fit` run reads: files, folders and lists of paths.

`fitshade fit a.png shots/ --files-from more.txt` fits `a.png`, then the images in
`shots/` (sorted by name), then those listed in `more.txt`, in that order. A
folder contributes its files with a readable image extension; a list gives one path
per line (blank lines skipped, `-` reads the list from stdin), for sets larger than
the command line can hold; a list that holds a NUL byte is split on NUL bytes
instead (`find -print0`, `xargs -0`), since no path holds one. A path that does
not exist, or a folder without images, stays in the list: it is that input's
error when it is read, like a bad file.
"""

import os
import sys

from .errors import Failure

READABLE_EXTENSIONS = (".png", ".exr", ".jpg", ".jpeg", ".tif", ".tiff", ".webp",
                       ".bmp")
"""The file name endings (any case) that a folder's images are picked by."""


def image_paths(paths, files_from) -> list[str]:
    """The images to fit, in order: `paths` with each folder replaced by its
    images, then those listed in the file `files_from` (None: none; `"-"`: stdin).

    **Raises:**

    `Failure` when nothing is given or the list cannot be read.
    """
    images = []
    for path in paths:
        images.extend((folder_images(path) or [path]) if os.path.isdir(path)
                      else [path])
    if files_from is not None:
        images.extend(listed_paths(files_from))
    if not images:
        where = "--files-from" if files_from is not None else "IMAGE"
        problem = ("lists no images" if files_from is not None
                   else "is required (an image, a folder or --files-from FILE)")
        raise Failure(where, problem)
    return images


def folder_images(folder: str) -> list[str]:
    """The files in `folder` (not its subfolders) with a readable image extension,
    sorted by name; none for a folder that cannot be listed."""
    try:
        names = sorted(entry.name for entry in os.scandir(folder)
                       if entry.name.lower().endswith(READABLE_EXTENSIONS)
                       and entry.is_file())
    except OSError:
        return []
    return [os.path.join(folder, name) for name in names]


def folder_failure(folder: str) -> Failure:
    """The error of a folder given as an input that holds no image."""
    endings = ", ".join(READABLE_EXTENSIONS)
    return Failure(folder, f"is a folder with no images (looked for {endings})")


def listed_paths(source: str) -> list[str]:
    """The paths in the list file `source` (`"-"`: stdin), one a line, or, in a
    list that holds a NUL byte, one per NUL-terminated entry; blank entries are
    skipped and an entry's own spaces are kept (a name may hold them)."""
    try:
        if source == "-":
            if sys.stdin is None:
                raise Failure("--files-from", "-: stdin is closed")
            stdin = getattr(sys.stdin, "buffer", sys.stdin)
            text = stdin.read()
            if isinstance(text, bytes):
                text = text.decode("utf-8", errors="surrogateescape")
        else:
            with open(source, encoding="utf-8", errors="surrogateescape") as file:
                text = file.read()
    except OSError as exc:
        raise Failure(source, f"cannot read the list of files "
                      f"({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise Failure(source, "the list of files is not text") from None
    if "\0" in text:
        return [entry for entry in text.split("\0") if entry.strip()]
    return [line.rstrip("\r") for line in text.split("\n") if line.strip()]
