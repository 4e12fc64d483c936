import os
import tempfile

import pytest
from hypothesis import settings

# Tests run on the CPU; a GPU, if any, is not needed and must not change results.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# `fitshade.cli.main` run in this process must not turn on the persistent caches of
# `$XDG_CACHE_HOME/fitshade` for the whole session (the modules' autouse fixtures
# come too late for their module-scoped ones): the suite would write to the user's
# cache and later tests would compile or not depending on what it holds. Tests of
# the caches set their own folder and take this out of their processes' environment.
os.environ["FITSHADE_NO_CACHE"] = "1"
# The suite's programs are compiled without XLA's backend (LLVM) optimisation, as a
# debug build is: they compute the same operations, compile faster and run slower
# (the headline fit's program: 1.0-1.3 s to compile against 2.0-2.4 s, 27-30 ms a
# fit against 2.3-4.3 ms), and the suite is mostly compiling. The library, the
# command and the benchmarks run the optimised programs. Set before JAX starts, and
# inherited by the commands the tests run in processes of their own. An `XLA_FLAGS`
# that names an optimisation level keeps it (`--xla_backend_optimization_level=2`
# tests the optimised programs). The notebooks' kernels, which run far more than
# they compile, get the flags as they were (`helpers.NotebookRun`): the two
# notebooks' tests take 32 s so, against 64 s unoptimised.
_FLAGS = os.environ.get("XLA_FLAGS", "")
os.environ.setdefault("FITSHADE_TESTS_OPTIMISED_XLA_FLAGS", _FLAGS)
if "xla_backend_optimization_level" not in _FLAGS:
    os.environ["XLA_FLAGS"] = f"{_FLAGS} --xla_backend_optimization_level=0".strip()
# One JAX compilation cache for the session, in a folder of its own: the test
# processes (pytest-xdist's workers, the notebooks' kernels, the commands the tests
# run in a process of their own) then compile each program once between them, not
# once each, and a process that dropped its programs (below) loads them again
# rather than compiling. Set before the workers start, which inherit it; removed at
# the end. A compilation that hits the cache is still one to `CompileCounter`.
if "PYTEST_XDIST_WORKER" not in os.environ:
    _SESSION_CACHE = tempfile.TemporaryDirectory(prefix="fitshade-tests-jax-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _SESSION_CACHE.name
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.2"
    # A size limit turns on the cache's file lock (`filelock`), so that no process
    # reads an entry another is still writing; nothing is evicted below it.
    os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] = str(64 << 30)

# Property tests draw the same examples on every run and every machine, so a failure
# is reproducible and the suite's time is steady. No deadline: the first example of
# a test compiles. `HYPOTHESIS_PROFILE=explore` draws fresh, more examples locally.
settings.register_profile("ci", derandomize=True, deadline=None, max_examples=20,
                          database=None, print_blob=True)
settings.register_profile("explore", deadline=None, max_examples=200)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

_NOTEBOOK_RUNS = pytest.StashKey()  # {notebook: (NotebookRun, its folder)}


def pytest_collection_finish(session):
    # A notebook runs in a kernel of its own for about a minute, compiling on one
    # core: started as soon as its tests are known to run, it runs beside the other
    # tests instead of after them.
    # Under pytest-xdist every worker collects every test, and which one runs a
    # notebook's is decided later: a worker starts it when its tests first ask.
    if hasattr(session.config, "workerinput"):
        return
    from helpers import NOTEBOOK_TESTS

    names = {item.path.name for item in session.items}
    for test_file, notebook in NOTEBOOK_TESTS.items():
        if test_file in names:
            _start_notebook(session.config, notebook)


def _start_notebook(config, notebook):
    from helpers import NotebookRun

    runs = config.stash.setdefault(_NOTEBOOK_RUNS, {})
    folder = tempfile.TemporaryDirectory(prefix="fitshade-notebook-")
    runs[notebook] = NotebookRun(notebook, folder.name), folder
    return runs[notebook][0]


def pytest_runtest_teardown(item, nextitem):
    # Compiled programs hold memory maps, of which a process may hold only so many
    # (`fitshade.program_memory`); a test process compiles a few hundred. So
    # between test files, where no test counts compilations, a process past 40 %
    # of its limit drops its compiled programs (the library does so at 75 %, before a
    # fit: a file of tests compiles far fewer than the 35 % between).
    if nextitem is None or nextitem.path != item.path:
        import jax

        from fitshade import program_memory

        if program_memory.crowded(share=0.4):
            jax.clear_caches()


def pytest_unconfigure(config):
    for run, folder in config.stash.get(_NOTEBOOK_RUNS, {}).values():
        run.stop()
        folder.cleanup()


def _notebook_run(config, notebook):
    run = config.stash.get(_NOTEBOOK_RUNS, {}).get(notebook)
    return _start_notebook(config, notebook) if run is None else run[0]


@pytest.fixture(scope="session")
def notebook_run(request):
    """`alpha_equivalence.ipynb`'s execution (`helpers.NotebookRun`), started at
    collection."""
    from helpers import NOTEBOOK

    return _notebook_run(request.config, NOTEBOOK)


@pytest.fixture(scope="session")
def microfacet_notebook_run(request):
    """`microfacet_equivalence.ipynb`'s execution, started at collection."""
    from helpers import MICROFACET_NOTEBOOK

    return _notebook_run(request.config, MICROFACET_NOTEBOOK)
