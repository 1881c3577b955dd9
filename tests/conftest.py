import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

import hipjax  # noqa: E402,F401  (switches on float64 before any test builds arrays)


@pytest.fixture
def subject():
    """A Case 1 male (CDC means, Lau et al. 2022 Table 3) with explicit damping."""
    return {"sex": "M", "height_m": 1.757, "mass_kg": 88.8,
            "tissue_damping_N_s_per_m": 700.0}


# The files with the longest tests (pytest --durations on the project's 2-core
# machine) run first, so that pytest-xdist's loadfile scheduling does not leave
# one long file running alone at the end. The order of tests within a file is
# unchanged.
LONG_FIRST = ("test_cli.py", "test_notebooks.py", "test_integrator.py", "test_reproduce.py",
              "test_fitting.py", "test_bayes.py", "test_protector.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))
