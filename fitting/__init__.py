"""Calibration on top of hipjax: parameter specs, losses, optax fits, intervals.

hipjax never imports this package; it imports hipjax.
"""

from fitting.classes import SCHEMES as BMI_CLASS_SCHEMES
from fitting.classes import with_scheme
from fitting.optimize import FitResult, fit
from fitting.problem import Problem
from fitting.spec import ParameterSpec, default_specs, expand_groups
from fitting.uncertainty import cross_validate, intervals

__all__ = ["BMI_CLASS_SCHEMES", "with_scheme", "FitResult", "fit", "Problem",
           "ParameterSpec", "default_specs", "expand_groups", "cross_validate", "intervals"]
