"""JAX for the command line: its persistent compilation cache, set up quietly.

The cache lives in `$XDG_CACHE_HOME/fitshade/jax` (default `~/.cache/...`); a second
run then loads compiled code instead of compiling it again, and the fits' traces
kept in `.../fitshade/traced` (`jax.export`) let it skip tracing and lowering too.
This is set here, never at library import. A cache is only a saving of time: a
folder that cannot be used turns it off for the run with one line on stderr, and a
damaged entry (which JAX reports with a warning per entry and per run, and never
replaces) is removed and compiled again without a word.
"""

import glob
import logging
import os
import re
import tempfile
import warnings

from .errors import report


def cache_base() -> str:
    """`$XDG_CACHE_HOME/fitshade`, or `~/.cache/fitshade`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return os.path.join(base, "fitshade")


def cache_disabled(no_cache: bool) -> bool:
    """`--no-cache` or `FITSHADE_NO_CACHE` set (to anything but 0)."""
    return no_cache or os.environ.get("FITSHADE_NO_CACHE", "") not in ("", "0")


def configure_jax(no_cache: bool):
    """Import JAX, with its persistent compilation cache unless turned off."""
    import jax

    if cache_disabled(no_cache):
        return jax
    base = cache_base()
    folder = os.path.join(base, "jax")
    problem = unusable(folder)
    if problem is not None:
        report(f"cache {folder}: {problem}; running without it")
        return jax
    _quieten_cache(folder)
    jax.config.update("jax_compilation_cache_dir", folder)
    # Cache even quick compilations: every one of them repeats on each run.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from .. import kept_traces

    traced = os.path.join(base, "traced")
    if unusable(traced) is None:
        kept_traces.enable(traced)
    return jax


def unusable(folder: str) -> str | None:
    """Why `folder` cannot hold a cache (made if missing), or None if it can: it
    must be a folder we can list, and create and remove files in."""
    try:
        os.makedirs(folder, exist_ok=True)
        os.listdir(folder)
        handle, probe = tempfile.mkstemp(dir=folder, prefix=".probe-")
        os.close(handle)
        os.unlink(probe)
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


# JAX's words for an entry it could not use; it then compiles again, but never
# replaces the entry (it writes only where no file is), so it is removed here.
_DAMAGED = re.compile(r"Error reading persistent compilation cache entry for "
                      r"'([^']+)'")
_QUIET = re.compile(r"Error writing persistent compilation cache entry|"
                    r"Cache value for key .* exceeds")


def _quieten_cache(folder: str) -> None:
    """No warnings from JAX's cache; a damaged entry is removed, so that this
    run's compilation writes it anew."""
    # Every one of them reaches `show` below, none is turned into an error.
    warnings.filterwarnings(
        "always", message="Error (reading|writing) persistent compilation cache")
    warnings.filterwarnings("always", message="Cache value for key")
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        damaged = _DAMAGED.match(text)
        if damaged:
            _remove_entries(folder, damaged.group(1))
        elif not _QUIET.match(text):
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    # JAX logs a warning per cache entry it cannot read or write, from loggers
    # under its package's public name: the command keeps only errors of them.
    jax_logger = logging.getLogger("jax")
    if jax_logger.getEffectiveLevel() < logging.ERROR:
        jax_logger.setLevel(logging.ERROR)


def _remove_entries(folder: str, name: str) -> None:
    """Remove the cache's entries for the computation called `name` (the damaged
    one among them; the others are compiled again when next needed)."""
    for path in glob.glob(os.path.join(glob.escape(folder),
                                       f"{glob.escape(name)}-*")):
        try:
            os.unlink(path)
        except OSError:
            pass
