import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

# JAX's persistent compilation cache, shared by both pytest-xdist workers and by
# every process a test starts (the CLI, notebook kernels, sampler workers): a
# function compiled once in the run is read back instead of compiled again. The
# cached executables are XLA's own output for the same program, keyed by the
# program and the compile options, so the tests check the same code. A clean
# clone starts with an empty cache; set JAX_COMPILATION_CACHE_DIR to move it.
# Every program is cached, however quick to compile: a process that starts
# (a sampler worker, a notebook kernel) otherwise compiles again each of the
# ~150 single operations numpyro's model initialisation runs eagerly (about
# 40 ms each; a two-worker sampling run 17.6 s -> 11.0 s with them cached).
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".pytest_cache", "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import hipjax  # noqa: E402,F401  (switches on float64 before any test builds arrays)


@pytest.fixture
def subject():
    """A Case 1 male (CDC means, Lau et al. 2022 Table 3) with explicit damping."""
    return {"sex": "M", "height_m": 1.757, "mass_kg": 88.8,
            "tissue_damping_N_s_per_m": 700.0}


# pytest-xdist (loadfile) sends whole files to the two workers, by default in
# order of their number of tests, most first (--loadscope-reorder); this hook
# orders the collection, which decides among files with equal counts. Sending
# the longest files first instead (--no-loadscope-reorder, the files in order
# of their measured time) was slower from a clean clone on 2026-12-21: 9 min
# 22 s of pytest and 17.7 CPU-minutes against 6 min 49 s and 12.5, one run
# each (not explained; perhaps the many short files that go first by default
# fill the compilation cache that the long ones then read). The order of tests
# within a file is unchanged.
LONG_FIRST = ("test_cli.py", "test_notebooks.py", "test_integrator.py", "test_reproduce.py",
              "test_fitting.py", "test_bayes.py", "test_protector.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))
