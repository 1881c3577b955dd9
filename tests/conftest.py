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
