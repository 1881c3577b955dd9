"""Protector models fitted to published attenuations (Laing & Robinovitch 2008).

Data: data/protectors.csv, rows laing2008-*: force attenuation of Safehip Soft,
Safehip Classic (hard shell) and Hipsaver on a biofidelic surrogate pelvis,
averaged over impact velocities (27, 17, 19 %) and at 1 and 4 m/s (Classic 33 %
and 8 %; at 4 m/s Soft 19 %, Hipsaver 21 %): seven numbers.

Model (hipjax.protector, hipjax.rig), with these ASSUMPTIONS of hipjax, as the
abstract gives neither the rig nor the pads:
- Laing's rig is the consensus rig's midpoints (27.5 kg, 47 kN/m, no damping):
  the two authors are among the consensus authors, but their surrogate's own
  numbers are not in the text seen;
- "averaged over all impact velocities" is the mean over 1, 2, 3 and 4 m/s (the
  abstract names only 1 and 4 m/s);
- the three pads share one foam (one plateau force F_y, one crush depth D),
  with an initial stiffness of 1e6 N/m and a mass of 80 g (the Hipsaver pad's
  weight on its seller's page; taken for all three);
- each protector has its own load share (hipjax.protector: the fraction of the
  force diverted past the trochanter while the pad is uncrushed).
Five parameters for seven numbers. Fitted by least squares on the attenuation
in percentage points, optax L-BFGS; the held-out check is leave-one-out: each
number predicted by a fit to the other six.

    python -m fitting.jobs protectors --output data/protector_models.csv \
        --table data/protector_fit.csv
"""

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd

from hipjax import data, runner, protector, rig

PROTECTORS = ("Safehip Soft", "Safehip Classic", "Hipsaver")
TYPES = {"Safehip Soft": "soft", "Safehip Classic": "shell", "Hipsaver": "soft"}
AVERAGE_VELOCITIES = (1.0, 2.0, 3.0, 4.0)  # assumed (see the module docstring)
INITIAL_STIFFNESS_N_PER_M = 1e6  # assumed
PAD_MASS_KG = 0.08  # Hipsaver pad, seller's page; assumed for the other two
DENSIFICATION_STRAIN = 0.8  # assumed; the thickness is D / 0.8
SELLER_URL = "https://www.win-health.com/hipsaver-soft-hip-protector-styles.html"


COMMAND = ("python -m fitting.jobs protectors --output data/protector_models.csv "
           "--table data/protector_fit.csv")
LAING = ("Laing & Robinovitch 2008, J Biomech Eng 130(6):061005 (abstract), fitted with "
         "assumptions of hipjax (fitting/protectors.py)")


def targets():
    """The seven Laing 2008 numbers: DataFrame protector, kind ("average" or a
    velocity), velocity_m_s (NaN for averages), attenuation_percent, row_id."""
    table = data.load_protectors()
    rows = []
    for r in table[table.row_id.str.startswith("laing2008-")].itertuples():
        if r.protector not in PROTECTORS or r.quantity != "attenuation" or np.isnan(r.value_mean):
            continue
        v = r.impact_velocity_m_s
        rows.append({"row_id": r.row_id, "protector": r.protector,
                     "kind": "average" if np.isnan(v) else f"{v:g} m/s", "velocity_m_s": v,
                     "attenuation_percent": float(r.value_mean)})
    return pd.DataFrame(rows)


# Parameters: z = (logits of the three load shares / SHARE_MAX, of F_y and of D
# within their bounds). The bounds keep the search among pads that exist:
# plateaus of 200 N to 20 kN, crush depths of 4 to 40 mm.
SHARE_MAX = 0.9
PLATEAU_BOUNDS_N = (200.0, 2e4)
DEPTH_BOUNDS_M = (0.004, 0.04)


def _within(z, bounds):
    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    return jnp.exp(lo + (hi - lo) * jax.nn.sigmoid(z))


def _logit_within(x, bounds):
    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    u = (np.log(x) - lo) / (hi - lo)
    return float(np.log(u / (1 - u)))


def unpack(z):
    share = SHARE_MAX * jax.nn.sigmoid(z[:3])
    return share, _within(z[3], PLATEAU_BOUNDS_N), _within(z[4], DEPTH_BOUNDS_M)


def start():
    """Shares 0.24, a 2.5 kN plateau, a 16 mm crush depth."""
    return jnp.asarray([-1.0, -1.0, -1.0, _logit_within(2500.0, PLATEAU_BOUNDS_N),
                        _logit_within(0.016, DEPTH_BOUNDS_M)])


def pads(z, n_velocities):
    """ProtectorInputs of the three protectors at each velocity (protector-major)."""
    share, f_y, depth = unpack(z)
    return protector.rows(3 * n_velocities, thickness_m=depth / DENSIFICATION_STRAIN,
                          stiffness_N_per_m=INITIAL_STIFFNESS_N_PER_M, plateau_force_N=f_y,
                          densification_strain=DENSIFICATION_STRAIN, damping_N_s_per_m=0.0,
                          mass_kg=PAD_MASS_KG, load_share=jnp.repeat(share, n_velocities))


class Problem:
    """Attenuation of the three protectors at the velocities, as a function of z."""

    def __init__(self, the_rig=None, dt=None):
        self.rig = the_rig or rig.consensus()
        self.velocities = np.array(AVERAGE_VELOCITIES)
        nv = self.velocities.size
        self.inputs = rig.inputs(self.rig, 3 * nv, np.tile(self.velocities, 3))
        bare = rig.inputs(self.rig, nv, self.velocities)
        bare_cfg = runner.config(bare, spring="exact")
        self.bare_peak = jnp.asarray(runner.simulate_batch(bare, bare_cfg, progress=False)
                                     .peak_force_N)
        self.dt = dt

    def plan(self, z, *, finer=1):
        """The plan for pads at z: each row `finer` levels (factors of 2)
        finer than the step simulate_batch plans for it (which resolves each
        pad's mode up to the compression it reaches); reverse mode."""
        pp = pads(np.asarray(z), self.velocities.size)
        pp = protector.ProtectorInputs(*(np.asarray(x) for x in pp))
        cfg = runner.config(self.inputs, spring="exact", protector=pp)
        res = runner.simulate_batch(self.inputs, cfg, protector=pp, progress=False)
        return runner.plan(self.inputs, cfg, protector=pp, derivative="reverse",
                          levels=runner.levels_of(res.time_step_s, cfg.dt) + int(finer))

    def attenuation(self, z, plan):
        """(3, n_velocities) attenuation in percent."""
        nv = self.velocities.size
        out = runner.run(plan, self.inputs, pads(z, nv))
        peak = out.peak_force_N.reshape(3, nv)
        return 100.0 * (1.0 - peak / self.bare_peak[None, :])

    def compiled(self, plan, table):
        """(jitted L-BFGS step, jitted value and gradient) of the weighted
        squared error, per plan and table."""
        key = (plan, tuple(table.row_id))
        cache = self.__dict__.setdefault("_compiled", {})
        if key not in cache:
            solver = optax.lbfgs()

            def loss(z, w, observed):
                r = self.predictions(z, plan, table) - observed
                return jnp.sum(w * r * r)

            @jax.jit
            def step(z, state, w, observed):
                def fun(y):
                    return loss(y, w, observed)
                value, grad = optax.value_and_grad_from_state(fun)(z, state=state)
                updates, state = solver.update(grad, state, z, value=value, grad=grad,
                                               value_fn=fun)
                return optax.apply_updates(z, updates), state, value, grad

            cache[key] = (solver, step, jax.jit(jax.value_and_grad(loss)))
        return cache[key]

    def predictions(self, z, plan, table):
        att = self.attenuation(z, plan)
        out = []
        for r in table.itertuples():
            i = PROTECTORS.index(r.protector)
            if np.isnan(r.velocity_m_s):
                out.append(jnp.mean(att[i]))
            else:
                out.append(att[i, int(np.flatnonzero(self.velocities == r.velocity_m_s)[0])])
        return jnp.stack(out)


def fit(problem, table, plan, weights=None, z0=None, iterations=40):
    """Least squares on `table` (percentage points) with the plan, row i
    weighted by weights[i] (0 leaves it out): (z, loss, converged). The loss
    is compiled once per step and table, the weights an argument, so that the
    leave-one-out refits reuse it."""
    z = start() if z0 is None else z0
    observed = jnp.asarray(table.attenuation_percent.to_numpy(float))
    w = jnp.ones(len(table)) if weights is None else jnp.asarray(weights, float)
    solver, step, value_and_grad = problem.compiled(plan, table)
    state = solver.init(z)
    for _ in range(iterations):
        z_new, state, value, grad = step(z, state, w, observed)
        if float(jnp.linalg.norm(grad)) < 1e-6:
            break
        z = z_new
    value, grad = value_and_grad(z, w, observed)
    return z, float(value), bool(jnp.linalg.norm(grad) < 1e-3)


def planned_attenuation(z, table):
    """The fitted pads' attenuations through the planned path (rig.test, each
    row at the step simulate_batch chooses for it), for the check of the fit's
    fixed step."""
    share, f_y, depth = (np.asarray(x) for x in unpack(z))
    out = []
    for r in table.itertuples():
        i = PROTECTORS.index(r.protector)
        v = AVERAGE_VELOCITIES if np.isnan(r.velocity_m_s) else (r.velocity_m_s,)
        pads = protector.make(np.ones(len(v), bool), thickness_m=depth / DENSIFICATION_STRAIN,
                              stiffness_N_per_m=INITIAL_STIFFNESS_N_PER_M, plateau_force_N=f_y,
                              densification_strain=DENSIFICATION_STRAIN, mass_kg=PAD_MASS_KG,
                              load_share=share[i])
        att, _ = rig.test(pads, [r.protector] * len(v), velocity_m_s=np.array(v))
        out.append(float(att.attenuation_percent.mean()))
    return np.array(out)


def run(progress=True):
    """The full fit and the leave-one-out predictions: (models, table, info)."""
    say = (lambda *a: print(*a, file=sys.stderr, flush=True)) if progress else (lambda *a: None)
    t0 = time.perf_counter()
    table = targets()
    problem = Problem()
    # One plan for the whole fit: each row at half the planned step of the
    # starting pads.
    plan = problem.plan(start())
    dt = float(plan.time_step_s.min())
    z, loss, converged = fit(problem, table, plan)
    fitted = np.asarray(problem.predictions(z, plan, table))
    planned = planned_attenuation(z, table)
    say(f"full fit: loss {loss:.3g} pp^2, converged {converged}, at dt down to {dt:.3g} s; "
        f"the planned path differs by {np.max(np.abs(planned - fitted)):.2g} pp; "
        f"{time.perf_counter() - t0:.0f} s")
    held = []
    for i in range(len(table)):
        zi, *_ = fit(problem, table, plan, weights=np.arange(len(table)) != i, z0=z)
        held.append(float(problem.predictions(zi, plan, table)[i]))
        say(f"left out {table.row_id[i]}: predicted {held[-1]:.1f} %, published "
            f"{table.attenuation_percent[i]:g} %")
    table = table.assign(fitted_percent=fitted, planned_percent=planned,
                         held_out_percent=held, source=LAING, location="abstract", doi="",
                         obtained="recovered-by-fit")
    share, f_y, depth = (np.asarray(x) for x in unpack(z))
    models = _models(share, float(f_y), float(depth), loss)
    return models, table, {"loss": loss, "converged": converged, "dt_s": dt,
                           "wall_time_s": time.perf_counter() - t0}




def _models(share, f_y, depth, loss):
    """Tidy rows: protector, parameter, value, unit, obtained, source, location, doi, note."""
    rows = []

    def add(name, parameter, value, unit, obtained, source, note):
        rows.append({"protector": name, "protector_type": TYPES[name], "parameter": parameter,
                     "value": f"{value:.6g}", "unit": unit, "obtained": obtained,
                     "source": source, "location": "abstract" if obtained != "assumed" else "",
                     "doi": "", "note": note})

    for i, name in enumerate(PROTECTORS):
        add(name, "thickness_m", depth / DENSIFICATION_STRAIN, "m", "derived", LAING,
            "the fitted crush depth / the assumed densification strain; not a measured "
            "thickness")
        add(name, "densification_strain", DENSIFICATION_STRAIN, "1", "assumed", "hipjax",
            "typical of closed-cell foams; not measured for this product")
        add(name, "stiffness_N_per_m", INITIAL_STIFFNESS_N_PER_M, "N/m", "assumed", "hipjax",
            "initial stiffness of the pad's elastic branch; not measured")
        add(name, "plateau_force_N", f_y, "N", "recovered-by-fit", LAING,
            f"shared by the three protectors; {COMMAND}; loss {loss:.3g} pp^2")
        add(name, "damping_N_s_per_m", 0.0, "N s/m", "assumed", "hipjax", "no pad damping")
        mass_note = ("'Each soft and pliable airPad weighs mere 80 g' (seller's page)"
                     if name == "Hipsaver" else "the Hipsaver pad's 80 g, assumed")
        add(name, "mass_kg", PAD_MASS_KG, "kg", "reported" if name == "Hipsaver" else "assumed",
            SELLER_URL if name == "Hipsaver" else "hipjax", mass_note)
        add(name, "load_share", float(share[i]), "1", "recovered-by-fit", LAING,
            f"{COMMAND}; loss {loss:.3g} pp^2")
    return pd.DataFrame(rows)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m fitting.jobs protectors",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--output", required=True, help="protector models CSV to write")
    parser.add_argument("--table", required=True, help="fitted and held-out attenuations CSV")
    args = parser.parse_args(argv)
    from hipjax import io

    for path in (args.output, args.table):
        io.check_writable(path)
    models, table, info = run()
    io.write_csv(models, args.output)
    io.write_csv(table, args.table)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.1f}"))
    print(f"loss {info['loss']:.3g} pp^2, converged {info['converged']}, "
          f"{info['wall_time_s']:.0f} s")
