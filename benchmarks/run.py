"""Benchmarks: hipjax against the ways people compute this today, in one run.

    python benchmarks/run.py [--quick] [--full] [--out benchmarks/RESULTS.md]

Everything is measured in this process, so ratios compare like with like.
Timings are medians of --repeats runs after a warm-up (compile) run; compile
time is reported separately. --quick uses tiny sizes (the smoke test runs it);
--full adds N = 1,000,000.
"""

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import hipjax  # noqa: E402,F401  (float64 on)
import baselines  # noqa: E402
import reference  # noqa: E402
from hipjax import model  # noqa: E402
from hipjax.newmark import ModelInputs  # noqa: E402


def cohort(n, seed=0, rigid_only=False):
    """n subjects across the input range (BMI 17-38, all floors)."""
    rng = np.random.default_rng(seed)
    sex = rng.integers(0, 2, n)
    bmi = rng.uniform(17, 38, n)
    k = np.where(sex == 1, 395.6e3 * bmi**-0.755, 1935.6e3 * bmi**-1.4)
    stt = np.where(sex == 1, 3.8429 * bmi - 45.254, 2.4991 * bmi - 14.189) * 1e-3
    height = rng.uniform(1.5, 1.9, n)
    m = 0.35 * bmi * height**2
    v = 2.72 * np.sqrt(height)
    c = rng.uniform(150, 1100, n)
    floors = np.array([(1.0, 1.0), (263e3, 0.015), (95e3, 0.045), (67e3, 0.075), (59e3, 0.105)])
    pick = np.zeros(n, int) if rigid_only else rng.integers(0, 5, n)
    rigid = pick == 0
    kf = floors[pick, 0]
    mf = np.where(rigid, 1.0, 0.04 * 46.6 * floors[pick, 1])
    zeta = np.where(rigid, 0.0, 0.1)
    ones = np.ones(n)
    return ModelInputs(m, v, k, stt, c, 0.1865 * ones, 0.373 * ones, 2.24 * ones, 2.74 * ones,
                       mf, kf, zeta, rigid, 9.81 * ones)


def timed(fn, repeats):
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return out, first, statistics.median(times)


def block(res):
    return jax.block_until_ready(res.peak_force_N)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    sizes = [1, 100] if args.quick else [1, 100, 10_000] + ([1_000_000] if args.full else [])
    dt = model.DEFAULT_DT_S
    t_end = 0.1
    n_steps = int(round(t_end / dt))
    lines = []

    def say(text=""):
        print(text, flush=True)
        lines.append(text)

    say(f"# hipjax benchmarks\n\nDate: {time.strftime('%Y-%m-%d')}; machine: "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        f"({_cpu_model()}); jax {jax.__version__}, {jax.device_count()} device(s); "
        f"dt = {dt:g} s, {n_steps} steps (t_end = {t_end} s) for every method.\n")

    # 1. hipjax predict path (simulate_batch) at several N, float64 and float32.
    say("## hipjax simulate_batch (the compiled core of predict)\n")
    say("| N | dtype | spring | compile+first run (s) | run (s) | subject-steps/s |")
    say("|---|---|---|---|---|---|")
    hip = {}
    for n in sizes:
        for dtype in ("float64", "float32"):
            for spring in ("smooth", "exact"):
                if dtype == "float32" and spring == "exact":
                    continue
                inputs = model.cast(cohort(n), jnp.float64 if dtype == "float64" else jnp.float32)
                cfg = model.config(inputs, dt=dt, t_end=t_end, spring=spring)
                cfg = cfg._replace(n_steps=n_steps)
                res, first, run = timed(lambda: block(model.simulate_batch(inputs, cfg)),
                                        args.repeats)
                hip[(n, dtype, spring)] = (run, np.asarray(res))
                rate = n * n_steps / run
                say(f"| {n} | {dtype} | {spring} | {first:.2f} | {run:.4f} | {rate:.3g} |")

    # 2. accuracy of each against the SciPy reference on a few rigid subjects.
    say("\n## Accuracy and speed against other methods (rigid floor subjects)\n")
    n_acc = 3 if args.quick else 8
    sub = cohort(n_acc, seed=1, rigid_only=True)
    refs = np.array([reference.peak_force(sub.effective_mass_kg[i], sub.velocity_m_s[i],
                                          sub.stiffness_N_per_m[i], sub.thickness_m[i],
                                          sub.damping_N_s_per_m[i], 2.74)[0]
                     for i in range(n_acc)])
    cfg = model.config(sub, dt=dt, t_end=t_end)._replace(n_steps=n_steps)
    res, _, t_hip = timed(lambda: block(model.simulate_batch(sub, cfg)), args.repeats)
    err_hip = np.max(np.abs(np.asarray(res) / refs - 1))
    say("| method | time per subject (s) | max rel. error vs reference | ratio to hipjax |")
    say("|---|---|---|---|")
    per_hip = t_hip / n_acc
    say(f"| hipjax (batch of {n_acc}) | {per_hip:.2e} | {err_hip:.1e} | 1 |")
    n_np = 100 if args.quick else 10_000
    big = cohort(n_np, seed=2)
    a = [np.asarray(x) for x in big]
    t0 = time.perf_counter()
    peaks_np = baselines.numpy_newmark(*a[:5], a[8], a[9], a[10], a[11], a[12], dt=dt,
                                       n_steps=n_steps)
    t_np = time.perf_counter() - t0
    cfg_big = model.config(big, dt=dt, t_end=t_end, spring="exact")._replace(n_steps=n_steps)
    peaks_j = np.asarray(block(model.simulate_batch(big, cfg_big)))
    t_j = hip.get((n_np, "float64", "exact"), (None,))[0]
    if t_j is None:
        _, _, t_j = timed(lambda: block(model.simulate_batch(big, cfg_big)), args.repeats)
    say(f"| NumPy vectorised, N={n_np} (same scheme, exact spring) | {t_np / n_np:.2e} | "
        f"agrees with hipjax exact to {np.max(np.abs(peaks_np / peaks_j - 1)):.1e} | "
        f"{t_np / t_j:.1f} (vs hipjax exact, same N) |")
    t0 = time.perf_counter()
    pk = [baselines.scalar_newmark(float(sub.effective_mass_kg[i]), float(sub.velocity_m_s[i]),
                                   float(sub.stiffness_N_per_m[i]), float(sub.thickness_m[i]),
                                   float(sub.damping_N_s_per_m[i]), 2.74, dt=dt,
                                   n_steps=n_steps) for i in range(n_acc)]
    t_sc = (time.perf_counter() - t0) / n_acc
    say(f"| Python scalar loop | {t_sc:.2e} | {np.max(np.abs(np.array(pk) / refs - 1)):.1e} | "
        f"{t_sc / per_hip:.0f} |")
    for method, tol in (("LSODA", 1e-6), ("RK45", 1e-6), ("LSODA", 1e-9)):
        t0 = time.perf_counter()
        pk = [baselines.scipy_peak(float(sub.effective_mass_kg[i]), float(sub.velocity_m_s[i]),
                                   float(sub.stiffness_N_per_m[i]), float(sub.thickness_m[i]),
                                   float(sub.damping_N_s_per_m[i]), 2.74, method=method,
                                   rtol=tol, atol=tol * 1e-3)[0] for i in range(n_acc)]
        t_sp = (time.perf_counter() - t0) / n_acc
        say(f"| SciPy solve_ivp {method} rtol {tol:g} | {t_sp:.2e} | "
            f"{np.max(np.abs(np.array(pk) / refs - 1)):.1e} | {t_sp / per_hip:.0f} |")
    say("\ndiffrax: not installed (optional extra), not measured.")

    # 3. gradients relative to one forward pass.
    say("\n## Gradients (per batch, relative to one forward pass)\n")
    n_g = 100 if args.quick else 10_000
    g_in = cohort(n_g, seed=3)
    cfg_g = model.config(g_in, dt=dt, t_end=t_end)._replace(n_steps=n_steps)
    _, _, t_fwd = timed(lambda: block(model.simulate_batch(g_in, cfg_g)), args.repeats)
    say(f"forward pass, N = {n_g}: {t_fwd:.3f} s\n")
    say("| gradient | parameters | time (s) | ratio to forward |")
    say("|---|---|---|---|")
    names = list(model.GRADIENT_FIELDS)
    for n_par in (4,) if args.quick else (4, 6):
        fields = names[:n_par]

        def peak_sum(theta):
            p = g_in._replace(**{f: theta[j] for j, f in enumerate(fields)})
            return jnp.sum(model.simulate_batch(p, cfg_g).peak_force_N)

        theta = jnp.stack([getattr(g_in, f) for f in fields])
        rev = jax.jit(jax.grad(peak_sum))
        _, _, t_rev = timed(lambda: jax.block_until_ready(rev(theta)), args.repeats)
        say(f"| reverse (grad of sum over subjects) | {n_par} | {t_rev:.3f} | "
            f"{t_rev / t_fwd:.1f} |")

        def basis(th, j):
            return jnp.zeros_like(th).at[j].set(1.0)
        fwd = jax.jit(lambda th: jnp.stack([jax.jvp(peak_sum, (th,), (basis(th, j),))[1]
                                            for j in range(n_par)]))
        _, _, t_f = timed(lambda: jax.block_until_ready(fwd(theta)), args.repeats)
        say(f"| forward (one JVP per parameter) | {n_par} | {t_f:.3f} | {t_f / t_fwd:.1f} |")
    text = "\n".join(lines) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    return 0


def _cpu_model():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


if __name__ == "__main__":
    sys.exit(main())
