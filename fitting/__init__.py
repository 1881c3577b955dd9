"""Calibration on top of hipjax: parameter specs, losses, optax fits, intervals.

hipjax never imports this package; it imports hipjax. Its `hipjax fit`
command reaches hipjax's command line through an entry point
(fitting.cli.command). The names below load their modules on first use, so that
the command line can register `fit` without importing JAX.
"""

import importlib

_NAMES = {"BMI_CLASS_SCHEMES": ("fitting.classes", "SCHEMES"),
          "with_scheme": ("fitting.classes", "with_scheme"),
          "FitResult": ("fitting.optimize", "FitResult"),
          "fit": ("fitting.optimize", "fit"),
          "Problem": ("fitting.problem", "Problem"),
          "Targets": ("fitting.problem", "Targets"),
          "ParameterSpec": ("fitting.spec", "ParameterSpec"),
          "default_specs": ("fitting.spec", "default_specs"),
          "expand_groups": ("fitting.spec", "expand_groups"),
          "cross_validate": ("fitting.uncertainty", "cross_validate"),
          "intervals": ("fitting.uncertainty", "intervals")}

__all__ = list(_NAMES)


def __getattr__(name):
    if name not in _NAMES:
        raise AttributeError(f"module 'fitting' has no attribute '{name}'")
    module, attribute = _NAMES[name]
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
