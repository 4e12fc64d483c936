"""Compiled programs hold memory maps, and a process may hold only so many.

XLA on the CPU maps each compiled kernel's code into memory of its own: a fit
program takes about 500 of the mappings Linux allows a process
(`vm.max_map_count`, 65530 by default). A process that compiles a hundred-odd
programs (images of many shapes; a test suite) would then see LLVM fail with
"Cannot allocate memory" and the process abort. So after each compilation the
process's mappings are counted (`/proc/self/maps`; nowhere else is there such a
limit to count against), and once they pass `SHARE` of the limit, the next fit
first drops every compiled program (`jax.clear_caches()`): later fits compile
again, which costs time, not results.
"""

import jax.monitoring

SHARE = 0.75  # of the limit, above which the compiled programs are dropped
_COMPILED = "/jax/core/compile/backend_compile_duration"
_crowded = False
_limit: int | None = None


def mappings() -> int:
    """How many memory mappings this process holds (0 where it cannot be read)."""
    try:
        with open("/proc/self/maps", "rb") as file:
            return file.read().count(b"\n")
    except OSError:
        return 0


def limit() -> int:
    """The most memory mappings a process may hold (0: no limit known)."""
    global _limit
    if _limit is None:
        try:
            with open("/proc/sys/vm/max_map_count") as file:
                _limit = int(file.read())
        except (OSError, ValueError):
            _limit = 0
    return _limit


def crowded(share: float | None = None) -> bool:
    """Whether the mappings held pass `share` (None: `SHARE`) of the limit."""
    share = SHARE if share is None else share
    return limit() > 0 and mappings() > share * limit()


def _listen(event: str, duration: float, **kwargs) -> None:
    global _crowded
    if event == _COMPILED and not _crowded:
        _crowded = crowded()


def release_if_crowded() -> None:
    """Drop every compiled program if a compilation since the last call left the
    process near its limit (a flag: it costs nothing otherwise). Called before a
    fit runs its program, never while one compiles."""
    global _crowded
    if _crowded:
        _crowded = False
        jax.clear_caches()


jax.monitoring.register_event_duration_secs_listener(_listen)
