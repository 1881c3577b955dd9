"""The calibration's relaxed steps for the body's mode, against the general
criterion's, and what they save.

    python benchmarks/bayes_laws.py
    python benchmarks/bayes_laws.py --models series bottoming+inputs

For each model (a law, "+inputs" with the input sub-models calibrated; default
nested, series, bottoming+inputs, power+inputs): the targets of
data/calibration_targets.csv at theta = 0 and at four draws from half the
prior SDs, planned with the body's mode held to the general criterion
(body_relax = 0) and as the calibration plans it (fitting.bayes.BODY_RELAX);
the largest relative difference of the forces, stiffnesses and inputs, the
largest difference of the attenuations (pp), and the cost of one gradient of
the predictions at each plan (median of 5, after compilation).
"""

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from hipjax import data
from fitting import bayes

ROUNDS = 10


def gradient(cal, chains=1):
    """(compiled gradient of the predictions, its argument); with chains > 1,
    that many chains vectorised as the sampler runs them."""
    f = bayes.predictor(cal)
    g = jax.grad(lambda x: jnp.sum(jnp.log(jnp.abs(f(x)) + 1.0)))
    x = jnp.zeros(len(cal.names))
    if chains > 1:
        g, x = jax.vmap(g), x + 0.01 * jnp.arange(chains)[:, None]
    g = jax.jit(g)
    g(x).block_until_ready()
    return g, x


def interleaved_ms(calls, rounds=ROUNDS, per_round=10):
    """Per (g, x): the median over `rounds` of the fastest of `per_round`
    calls, the calls' rounds alternating, so that the host's slow spells
    fall on every plan alike."""
    best = [[] for _ in calls]
    for _ in range(rounds):
        for out, (g, x) in zip(best, calls):
            times = []
            for _ in range(per_round):
                t0 = time.perf_counter()
                g(x).block_until_ready()
                times.append(time.perf_counter() - t0)
            out.append(min(times))
    return [1e3 * statistics.median(b) for b in best]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+",
                    default=["nested", "series", "bottoming+inputs", "power+inputs"])
    args = ap.parse_args(argv)
    targets = data.load_calibration_targets()
    relaxed_levels = bayes.BODY_RELAX
    print("| model | body_relax | steps (s) x rows | max relative | max pp | gradient (ms) "
          "| two chains (ms) |")
    print("|---|---|---|---|---|---|---|")
    for model in args.models:
        law, _, inputs = model.partition("+")
        rng = np.random.default_rng(0)
        values, thetas, rows, calls = {}, None, [], []
        for relax in (0, relaxed_levels):
            cal = bayes.prepare(targets, law=law, inputs=inputs == "inputs", body_relax=relax)
            if thetas is None:
                sd = np.array([bayes.PRIOR_SD[n] for n in cal.names])
                thetas = [np.zeros(len(sd))] + [0.5 * sd * rng.standard_normal(len(sd))
                                                for _ in range(4)]
            f = jax.jit(lambda th, cal=cal: bayes.predict(cal, th))
            values[relax] = np.array([np.asarray(f(jnp.asarray(t))) for t in thetas])
            groups = ", ".join(f"{g.cfg.dt:.3g} x {len(g.index)}" for g in cal.plan.groups)
            if relax == 0:
                rows.append(f"| {model} | 0 | {groups} | | ")
            else:
                a, b = values[0], values[relax]
                rel = np.abs(b / a - 1)[:, cal.log_target].max()
                pp = np.abs(b - a)[:, ~cal.log_target].max()
                rows.append(f"| {model} | {relax} | {groups} | {rel:.2g} | {pp:.2g} ")
            calls += [gradient(cal), gradient(cal, 2)]
        ms = interleaved_ms(calls)
        for k, row in enumerate(rows):
            print(f"{row}| {ms[2 * k]:.2f} | {ms[2 * k + 1]:.2f} |", flush=True)

if __name__ == "__main__":
    main()
