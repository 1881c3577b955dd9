"""Shared test inputs: the generators live in hipjax.synthetic (shared with
the benchmarks); these are the names the tests use."""

from hipjax.synthetic import AREA, FLOORS, RHO, ZETA, floor_tuple  # noqa: F401
from hipjax.synthetic import one as inputs  # noqa: F401
from hipjax.synthetic import past_range as random_batch  # noqa: F401
from hipjax.synthetic import wide as wide_batch  # noqa: F401
