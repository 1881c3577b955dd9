"""The papers behind the numbers a run uses."""

from hipjax import params as _params

PAPER = ("Lau, Kok, Chen & Tso (2022). Modelling Human-Structure Interaction in Sideways "
         "Fall for Hip Impact Force Estimation. International Journal of Technology "
         "13(5):1149-1158. doi 10.14716/ijtech.v13i5.5824")


def citations(parameter_set=None):
    """Sources of every constant in a parameter set (default: lau2022)."""
    p = parameter_set if isinstance(parameter_set, _params.ParameterSet) else \
        _params.load(parameter_set or _params.DEFAULT_SET)
    return (PAPER,) + tuple(c for c in p.citations if c)
