"""BMI class schemes for the damping table (the paper's classes are unprinted)."""

import numpy as np

# name -> (edges, labels); a class holds BMI in [edge_i, edge_i+1).
SCHEMES = {
    "who4": ((18.5, 25.0, 30.0), ("underweight", "normal", "overweight", "obese")),
    "who3": ((25.0, 30.0), ("lean", "overweight", "obese")),
    "sex": ((), ("all",)),
}


def with_scheme(params, scheme, initial=700.0):
    """A copy of params with a damping table of the scheme, all at `initial`."""
    if scheme not in SCHEMES:
        raise ValueError(f"BMI class scheme '{scheme}' must be one of {list(SCHEMES)}")
    edges, labels = SCHEMES[scheme]
    return params.with_damping(np.full((2, len(labels)), float(initial)), edges, labels)
