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


# The files with the longest tests run first, longest first (each file's test
# time summed from `pytest --durations` on a clean clone, on the project's
# 2-core machine, 2026-12-21), so that pytest-xdist's loadfile scheduling
# does not leave one long file running alone at the end. pyproject's addopts
# pass --no-loadscope-reorder: without it xdist orders the files by their
# number of tests instead (the notebooks' 6 tests, 115 s, then came last).
# The order of tests within a file is unchanged.
LONG_FIRST = ("test_cli.py", "test_notebooks.py", "test_integrator.py", "test_studies.py",
              "test_fitting.py", "test_laws.py", "test_bayes.py", "test_protector.py",
              "test_api.py", "test_reproduce.py", "test_accuracy_wide.py", "test_risk.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))
