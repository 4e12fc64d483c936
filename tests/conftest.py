import os

from hypothesis import settings

# Tests run on the CPU; a GPU, if any, is not needed and must not change results.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Property tests draw the same examples on every run and every machine, so a failure
# is reproducible and the suite's time is steady. No deadline: the first example of
# a test compiles. `HYPOTHESIS_PROFILE=explore` draws fresh, more examples locally.
settings.register_profile("ci", derandomize=True, deadline=None, max_examples=20,
                          database=None, print_blob=True)
settings.register_profile("explore", deadline=None, max_examples=200)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
