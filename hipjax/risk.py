"""Fracture risk from a peak force: the factor of risk and a fracture probability.

The factor of risk is "the ratio of force on the hip in a fall, to femoral
strength" (Dufour et al. 2012, Osteoporos Int 23:513-520, doi
10.1007/s00198-011-1569-2). A subject's own strength is not known to hipjax, so

    factor_of_risk = peak force / mean failure load of the reference population,

and the fracture probability is P(S < F) for a failure load S drawn from that
population: the chance that a femur of the population breaks under that peak.

The population (data/femoral_strength.csv, row jbmr0301247-right): 54 pairs of
cadaver femora, donors 79.0 +- 10.6 years, tested to failure in a simulated
fall on the greater trochanter, failure load 3951 +- 1659 N (J Bone Miner Res,
doi 10.1359/JBMR.0301247). The abstract gives a mean and an SD only; hipjax
takes S log-normal with that mean and SD (an ASSUMPTION: a failure load is
positive, and a normal with a CV of 42 % would put 0.9 % of femora below 0 N).
No failure load by sex or age was found in the sources seen
(data/protectors.md), so one distribution serves every subject: the
probability is of the cadaver population's femora, not of the subject's own.
"""

import functools
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr

from hipjax import data

DEFAULT_STRENGTH_ROW = "jbmr0301247-right"


class Strength(NamedTuple):
    """A log-normal failure load with the given mean and SD (N)."""

    mean_N: float
    sd_N: float
    row_id: str = ""

    @property
    def log_sigma(self):
        return float(np.sqrt(np.log1p((self.sd_N / self.mean_N) ** 2)))

    @property
    def log_mu(self):
        return float(np.log(self.mean_N) - 0.5 * self.log_sigma**2)


def strength(row_id=DEFAULT_STRENGTH_ROW) -> Strength:
    """The failure-load distribution of a data/femoral_strength.csv row."""
    return _strength(row_id, str(data.data_dir()))


@functools.lru_cache(maxsize=16)
def _strength(row_id, folder):
    # Read and checked once per row and data folder: every predict call asks
    # for it (the CSV read and its checks took ~9 ms, a quarter of a small
    # batch's run). A refused row raises and is not cached.
    table = data.load_femoral_strength(Path(folder) / "femoral_strength.csv").set_index("row_id")
    if row_id not in table.index:
        raise ValueError(f"no femoral strength row '{row_id}'; rows are {list(table.index)}")
    row = table.loc[row_id]
    if row.quantity != "failure_load" or np.isnan(row.value_sd):
        raise ValueError(f"row '{row_id}' is not a failure load with a mean and an SD")
    return Strength(float(row.value_mean), float(row.value_sd), row_id)


def factor_of_risk(peak_force_N, s: Strength | None = None):
    s = s or strength()
    return peak_force_N / s.mean_N


def fracture_probability(peak_force_N, s: Strength | None = None):
    """P(S < F): the log-normal failure load's CDF at the peak (differentiable;
    0 at F = 0)."""
    s = s or strength()
    return _probability(jnp.asarray(peak_force_N), s.log_mu, s.log_sigma)


@jax.jit
def _probability(peak_force_N, log_mu, log_sigma):
    # one compiled program (op by op, a new cohort size compiled each of them)
    f = jnp.maximum(peak_force_N, 1e-300)
    return ndtr((jnp.log(f) - log_mu) / log_sigma)
