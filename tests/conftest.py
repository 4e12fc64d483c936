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
# One JAX compilation cache for the session, in a folder of its own: the test
# processes (pytest-xdist's workers, the notebook's kernel, the commands the tests
# run in a process of their own) then compile each program once between them,
# not once each. Set before the workers start, which inherit it; removed at the end.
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

_NOTEBOOK_RUN = pytest.StashKey()


def pytest_collection_finish(session):
    # The notebook runs in a kernel of its own for about a minute, compiling on one
    # core: started as soon as its tests are known to run, it runs beside the other
    # tests instead of after them.
    # Under pytest-xdist every worker collects every test, and which one runs the
    # notebook's is decided later: a worker starts it when its tests first ask.
    if hasattr(session.config, "workerinput"):
        return
    if any(item.path.name == "test_notebook.py" for item in session.items):
        _start_notebook(session.config)


def _start_notebook(config):
    from helpers import NOTEBOOK, NotebookRun

    folder = tempfile.TemporaryDirectory(prefix="fitshade-notebook-")
    config.stash[_NOTEBOOK_RUN] = NotebookRun(NOTEBOOK, folder.name), folder
    return config.stash[_NOTEBOOK_RUN][0]


def pytest_unconfigure(config):
    run = config.stash.get(_NOTEBOOK_RUN, None)
    if run is not None:
        run[0].stop()
        run[1].cleanup()


@pytest.fixture(scope="session")
def notebook_run(request):
    """The notebook's execution (`helpers.NotebookRun`), started at collection."""
    run = request.config.stash.get(_NOTEBOOK_RUN, None)
    return _start_notebook(request.config) if run is None else run[0]
