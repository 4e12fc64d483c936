import os

# Tests run on the CPU; a GPU, if any, is not needed and must not change results.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
