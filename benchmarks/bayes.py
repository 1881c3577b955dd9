"""Cost of the Bayesian calibration (fitting.bayes) on data/calibration_targets.csv.

    python benchmarks/bayes.py            # forward vs gradient, time-step check
    python benchmarks/bayes.py --sample   # and the full posterior: 4 x 1000 draws

Rows (all in one run, so the ratios compare like with like):
  - one forward evaluation of every target's prediction;
  - one gradient of a scalar of them through the forward-mode rule
    (fitting.bayes._responses: two stacked tangents per subject) and through
    plain reverse mode;
  - the same for four chains vectorised into one batch (the sampler's shape),
    through the predictor's vmap rule (the chains' subjects as one batch) and
    without it (the simulation's loops mapped over the chains), and the four
    one after another (lax.map);
  - --law NAME: the same rows under another tissue law (centred on theta = 0;
    the time-step check below is the nested law's and is then skipped);
  - the targets at the calibration's time steps against four times finer ones,
    over the shipped posterior's range and the prior's;
  - with --sample: the sampling time of 4 chains x 1,000 draws after 300 warm-up,
    the chains split over one process per core (bayes.sample's default).
Times are the median of --repeats calls after one compiling call.
"""

import argparse
import itertools
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from hipjax import data
from fitting import bayes


def timed(fn, *args, repeats=7):
    jax.block_until_ready(fn(*args))
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--sample", action="store_true", help="also time the full posterior")
    ap.add_argument("--workers", type=int, default=None,
                    help="processes for --sample (default: one per CPU core)")
    ap.add_argument("--law", default="nested", help="the tissue law (default: nested)")
    args = ap.parse_args(argv)
    targets = data.load_calibration_targets()
    box = pd.read_csv(data.data_dir() / "calibration_posterior.csv").set_index("parameter")
    # The sampler's plan: centred on the shipped posterior's mean (sample()
    # centres it on the MAP, a few hundredths away).
    start = bayes.prepare(targets, law=args.law)
    if args.law == "nested":
        cal = bayes.centred(start, box.loc[list(bayes.PHYSICAL), "mean"].to_numpy(float))
        theta = jnp.asarray([-0.1, -0.4, 0.3, 0.0, -0.9])
    else:
        theta = jnp.zeros(len(start.names))
        cal = bayes.centred(start, theta)
    f = bayes.predictor(cal)
    # The same predictor without the vmap rule (bayes._stacked_under_vmap):
    # under vmap the simulation's loops are mapped over the chains.
    rule, bayes._stacked_under_vmap = bayes._stacked_under_vmap, lambda fn: fn
    f_mapped = bayes.predictor(cal)
    bayes._stacked_under_vmap = rule
    weights = jnp.linspace(0.5, 1.5, cal.n_targets)

    def loss(t):
        return jnp.sum(weights * jnp.log(jnp.abs(f(t))))

    def plain(t):
        return jnp.sum(weights * jnp.log(jnp.abs(bayes.predict(cal, t))))
    rows = []
    fwd = timed(jax.jit(f), theta, repeats=args.repeats)
    rows.append(("forward, 1 chain", fwd, 1.0))
    rows.append(("gradient, forward-mode rule, 1 chain",
                 timed(jax.jit(jax.grad(loss)), theta, repeats=args.repeats), None))
    rows.append(("gradient, plain forward mode, 1 chain",
                 timed(jax.jit(jax.jacfwd(plain)), theta, repeats=args.repeats), None))
    four = jnp.stack([theta + 0.01 * i for i in range(4)])
    fwd4 = timed(jax.jit(jax.vmap(f)), four, repeats=args.repeats)
    rows.append(("forward, 4 chains vectorised", fwd4, None))
    rows.append(("gradient, forward-mode rule, 4 chains",
                 timed(jax.jit(jax.vmap(jax.grad(loss))), four, repeats=args.repeats), None))

    def loss_mapped(t):
        return jnp.sum(weights * jnp.log(jnp.abs(f_mapped(t))))
    rows.append(("forward, 4 chains, loops mapped (no vmap rule)",
                 timed(jax.jit(jax.vmap(f_mapped)), four, repeats=args.repeats), None))
    rows.append(("gradient, 4 chains, loops mapped (no vmap rule)",
                 timed(jax.jit(jax.vmap(jax.grad(loss_mapped))), four, repeats=args.repeats),
                 None))
    rows.append(("gradient, 4 chains one after another (lax.map)",
                 timed(jax.jit(lambda x: jax.lax.map(jax.grad(loss), x)), four,
                       repeats=args.repeats), None))
    steps = sum(g.cfg.n_steps * len(g.index) for g in cal.plan.groups)
    print(f"{cal.n_targets} targets, {len(cal.sex)} simulated subjects, groups "
          f"{[(len(g.index), g.cfg.dt, g.cfg.n_steps) for g in cal.plan.groups]} "
          f"(at most {steps} subject-steps; the early exit stops sooner)")
    print("| evaluation | ms | vs forward (same chains) |")
    print("|---|---|---|")
    for name, t, _ in rows:
        base = fwd4 if "4 chains" in name else fwd
        print(f"| {name} | {1e3 * t:.1f} | {t / base:.2f}x |")
    if args.law != "nested":
        print("(the time-step check and --sample are the nested law's: run without --law)")
        return
    # The time steps, against steps four times finer with no relaxation of the
    # light floors' step: the sampler's plan at the 32 corners of the shipped
    # posterior's 95 % box (data/calibration_posterior.csv), the MAP fit's plan
    # (centred on the base set) at four points across the prior.
    fine = bayes.prepare(targets, dt=bayes.CALIBRATION_DT_S / 4, fine_relax=0, body_relax=0)
    corners = np.array(list(itertools.product(*[box.loc[n, ["2.5%", "97.5%"]].to_numpy(float)
                                                for n in bayes.PHYSICAL])))
    prior = np.array([[0.0] * 5, [-0.8, -1.0, 1.0, 1.0, -1.4], [0.5, 0.5, -0.5, -0.5, 0.7],
                      [-1.0, 0.5, 0.0, 0.0, 1.0]])
    finer = jax.jit(jax.vmap(lambda t: bayes.predict(fine, t)))
    print(f"time steps against {sorted({g.cfg.dt for g in fine.plan.groups})} s "
          "(no relaxation):")
    for name, plan, thetas in (("sampler's plan, posterior 95 % box (32 corners)", cal, corners),
                               ("MAP fit's plan, 4 points within 2 prior SD", start, prior)):
        a = np.asarray(jax.jit(jax.vmap(lambda t, c=plan: bayes.predict(c, t)))(thetas))
        b = np.asarray(finer(thetas))
        rel = np.abs(a[:, cal.log_target] / b[:, cal.log_target] - 1)
        pp = np.abs(a - b)[:, ~cal.log_target]
        print(f"  {name}, steps {sorted({g.cfg.dt for g in plan.plan.groups})} s: forces and "
              "stiffnesses max "
              f"{rel.max():.1e} relative, attenuations max {pp.max() if pp.size else 0:.1e} pp")
    if args.sample:
        post = bayes.sample(start, chains=4, draws=1000, warmup=300, workers=args.workers)
        print(f"posterior 4 x 1000 draws (300 warm-up, {args.workers or 'one per core'} "
              f"workers): sampling {post.sampling_time_s:.0f} s, "
              f"total {post.wall_time_s:.0f} s with the MAP start and compilation; "
              f"{post.divergences} divergences; mean {post.mean_leapfrog_steps:.1f} leapfrog "
              f"steps per draw; max R-hat {post.summary['r_hat'].max():.3f}, min ESS "
              f"{post.summary['ess'].min():.0f}")


if __name__ == "__main__":
    main()
