"""Virtual cohorts, their peak-force distribution per floor, and floor design.

Default cohort: the paper's CDC mean subjects (Lau et al. 2022, Table 3 Case 1:
men 1.757 m / 88.8 kg, women 1.616 m / 76.4 kg) with spreads that are
ASSUMPTIONS of hipjax, not from a cited source: height sd 0.07 m (men) and
0.065 m (women), BMI log-normal with sd of log 0.18, independent of height.
Sampled BMI is clipped to [15, 50] so that the tissue regressions stay
positive (the male STT line reaches zero at BMI 11.8).
"""

import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd

from hipjax import api, data, devices, runner, options, protector, risk, tissue
from hipjax import fall as fall_model
from hipjax import frame as _frame
from hipjax import params as _params
from hipjax.subjects import Subjects, resolve

# Heights (mean, SD) and masses: the CDC means of Lau et al. 2022 Table 3's
# Cases 1 (1.757 m, 88.8 kg; 1.616 m, 76.4 kg); the SDs and BMI_LOG_SD, the
# spread of BMI on a log scale, are assumptions, as are the clips.
DEFAULT_COHORT = {
    "M": {"height_m": (1.757, 0.07), "mass_kg": 88.8},
    "F": {"height_m": (1.616, 0.065), "mass_kg": 76.4},
}
BMI_LOG_SD = 0.18
BMI_CLIP = (15.0, 50.0)


def cohort(n, *, male_fraction=0.5, seed=0, fall="jackknife", spec=None):
    """A DataFrame of n subjects (sex, height_m, mass_kg, fall); n a whole
    number >= 0, male_fraction in [0, 1].

    Per sex (spec, default DEFAULT_COHORT): height normal (mean, SD), clipped
    to 1.3-2.1 m; BMI log-normal around the spec's mass over its mean height
    squared (SD BMI_LOG_SD on the log scale), clipped to BMI_CLIP (15-50: at
    the default spec about 1.3 in 1,000 of each sex lie at exactly 50 and 1.3
    in 10,000 at 15); mass = BMI height^2."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n {n!r} must be a whole number >= 0 (the cohort's size)")
    if isinstance(male_fraction, bool) or not isinstance(male_fraction, (int, float, np.number)) \
            or not 0 <= male_fraction <= 1:
        raise ValueError(f"male_fraction {male_fraction!r} must be a number in [0, 1]")
    if str(fall).lower() not in fall_model.FALLS:
        raise ValueError(f"fall {fall!r} must be one of {list(fall_model.FALLS)}")
    spec = _check_spec(spec or DEFAULT_COHORT)
    rng = np.random.default_rng(seed)
    sex = np.where(rng.uniform(size=n) < male_fraction, "M", "F")
    height = np.empty(n)
    mass = np.empty(n)
    for s in ("M", "F"):
        idx = sex == s
        mu_h, sd_h = spec[s]["height_m"]
        h = rng.normal(mu_h, sd_h, idx.sum()).clip(1.3, 2.1)
        bmi_median = spec[s]["mass_kg"] / mu_h**2
        bmi = (bmi_median * np.exp(BMI_LOG_SD * rng.standard_normal(idx.sum()))).clip(*BMI_CLIP)
        height[idx], mass[idx] = h, bmi * h**2
    return pd.DataFrame({"sex": sex, "height_m": height, "mass_kg": mass, "fall": fall})


def _check_spec(spec):
    """A cohort spec as DEFAULT_COHORT's: for each of M and F, height_m (mean,
    SD) in m with the mean in 1.3-2.1 and SD >= 0, and mass_kg > 0 (the median
    body's); ValueError naming the entry otherwise (a negative mass would
    give bodies at the BMI clip's 15, without a word)."""
    example = "{'M': {'height_m': (1.757, 0.07), 'mass_kg': 88.8}, 'F': {...}}"
    for s in ("M", "F"):
        entry = spec.get(s) if isinstance(spec, dict) else None
        try:
            mean, sd = (float(v) for v in entry["height_m"])
            mass = float(entry["mass_kg"])
        except (TypeError, KeyError, ValueError):
            raise ValueError(f"spec[{s!r}] must give height_m (mean, SD) and mass_kg, as "
                             f"{example}; got {entry!r}") from None
        if not (1.3 <= mean <= 2.1 and 0 <= sd < np.inf):
            raise ValueError(f"spec[{s!r}]['height_m'] ({mean:g}, {sd:g}): the mean must be "
                             "in 1.3-2.1 m (the heights' clip) and the SD >= 0")
        if not 0 < mass < np.inf:
            raise ValueError(f"spec[{s!r}]['mass_kg'] {mass:g} must be a mass above 0 kg")
    return spec


def peaks_by_floor(frame, floors=None, *, protectors=("none",), threshold_N=None,
                   chunk_size=devices.DEFAULT_CHUNK, parameter_set=None,
                   spring=options.SPRING_FOR_RESULTS, spring_law=None, contact=None,
                   progress=None, source="input"):
    """Peak force of every subject on every floor, with every protector
    (chunked, all local devices), and the fracture risk (hipjax.risk).

    Returns (summary DataFrame: floor, protector, n, mean, quantiles, fraction
    above the threshold, mean factor of risk, expected fracture probability
    (the cohort's mean of P(S < F)), fraction with a factor of risk above 1,
    and the parameter set, law and contact that ran;
    dict (floor, protector) -> peaks array, or floor -> peaks without
    protectors).
    floors: names of data/floors.csv, or ("custom", {column: value}) for a
    floor of given floor_stiffness_N_per_m and floor_thickness_m (and
    optionally floor_damping_ratio, floor_density_kg_per_m3,
    floor_contact_area_m2: predict's columns), labelled "custom".
    source: the frame's name in its errors and warnings (a file's path, say).
    """
    frame = _frame.as_frame(frame)
    _frame.refuse_protectors(frame, "peaks_by_floor runs the cohort under its `protectors` "
                                    "argument; give the pads there", source=source)
    if isinstance(floors, str):
        floors = [floors]
    if floors is not None and len(floors) == 0:
        raise ValueError("floors: give at least one floor, or None for all of "
                         "data/floors.csv")
    if threshold_N is not None and not (np.isfinite(threshold_N) and threshold_N > 0):
        raise ValueError(f"threshold_N {threshold_N!r} must be a force above 0 N")
    floors = floors or list(data.load_floors().floor)
    custom = {f[0]: dict(f[1]) for f in floors if not isinstance(f, str)}
    floors = [f if isinstance(f, str) else f[0] for f in floors]
    _refuse_repeats(floors, "floors", "a custom floor is labelled 'custom': run each "
                    "custom floor in a call of its own")
    if "floor" in frame.columns:
        warnings.warn(f"{source}: its floor column is replaced: the cohort runs on each of "
                      f"{list(floors)}", StudyWarning, stacklevel=2)
    if isinstance(protectors, str):
        protectors = [protectors]
    protectors = list(protectors or ["none"])
    # a protector is a catalogue name, or (label, {field: value}) for a custom pad
    labels = [p if isinstance(p, str) else p[0] for p in protectors]
    _refuse_repeats(labels, "protectors", "give each custom pad a label of its own")
    show = devices.shows_progress(progress)
    strength = risk.strength()
    rows, peaks = [], {}
    for name in floors:
        on = _frame.on_floor(frame, name).assign(**custom.get(name, {}))
        inputs, subjects, _, _, params = api.prepare(on, parameter_set=parameter_set,
                                                     carried=False, source=source)
        law, cont = api.laws(params, spring_law, contact, subjects, source)
        for pad_name, pad in zip(labels, protectors):
            if isinstance(pad, str):
                pads = protector.from_names([pad] * len(frame))
            else:
                pads = protector.make(np.ones(len(frame), bool),
                                      **{**protector.CUSTOM_DEFAULTS, **pad[1]})
            pads = pads if pads.present.any() else None
            cfg = runner.config(inputs, spring=spring, protector=pads, spring_law=law,
                               contact=cont)
            label = name if pad_name == "none" else f"{name}, {pad_name}"
            if show:
                print(f"floor {label}:", file=sys.stderr)
            t0 = time.perf_counter()
            res = runner.simulate_batch(inputs, cfg, protector=pads, chunk_size=chunk_size,
                                       progress=progress)
            if show:
                print(f"floor {label}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
            p = res.peak_force_N
            _warn_flagged(res, f"floor {label}", source,
                          model=_model_flags(res, inputs, subjects, law))
            peaks[name if labels == ["none"] else (name, pad_name)] = p
            q = np.percentile(p, [5, 25, 50, 75, 95])
            ratio = np.asarray(risk.factor_of_risk(p, strength))
            row = {"floor": name, **custom.get(name, {}),
                   "protector": pad_name, "n": p.size, "mean_N": p.mean(),
                   "p5_N": q[0], "p25_N": q[1], "median_N": q[2], "p75_N": q[3],
                   "p95_N": q[4], "mean_factor_of_risk": ratio.mean(),
                   "fraction_factor_of_risk_above_1": float(np.mean(ratio > 1)),
                   "expected_fracture_probability":
                       float(np.mean(risk.fracture_probability(p, strength))),
                   "peak_reached_fraction": float(np.mean(res.peak_reached)),
                   "end_time_steps": cfg.n_steps}
            if pads is not None and res.protector_bottomed_out is not None:
                row["protector_bottomed_out_fraction"] = float(
                    np.mean(res.protector_bottomed_out))
            if pads is not None:
                # the pad that ran (every subject wears the same), as
                # predict's protector_* columns give it
                row.update({k: float(v[0]) for k, v in _frame.pad_columns(pads).items()})
            if threshold_N is not None:
                row[f"fraction_above_{threshold_N:g}_N"] = float(np.mean(p > threshold_N))
            # the model the row ran (a summary read later says which it was)
            row.update(parameter_set=_params.label(params), spring_law=law.value,
                       contact=cont.value)
            rows.append(row)
    return pd.DataFrame(rows), peaks


# A design is converged when, to first order, no move inside the box that
# keeps the deflection limit lowers its objective by more than this share.
OPEN_GAIN = 1e-2


def _open_gain(simulate, z, lo, hi, limit, scale):
    """The share of the objective a design could still gain to first order:
    the largest fall of the objective along a feasible direction (one that
    stays in the box at a bound and, where the deflection limit is active,
    within 1 %, does not raise the deflection), a direction stepping up to
    the box's width in each of log stiffness and log thickness (720 of them
    around the circle: two variables)."""
    def both(x):
        value, fraction = simulate(x)
        return jnp.stack([value / scale, jnp.max(fraction)])

    values, tangents = jax.vmap(lambda e: jax.jvp(both, (z,), (e,)))(jnp.eye(2))
    g_f, g_c = (np.asarray(tangents[:, i], float) for i in range(2))
    fraction = float(values[0, 1])
    zs, lows, highs = (np.asarray(x, float) for x in (z, lo, hi))
    angle = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    d = np.stack([np.cos(angle), np.sin(angle)], axis=1) * (highs - lows)
    ok = np.all(((zs > lows + 1e-6) | (d >= 0)) & ((zs < highs - 1e-6) | (d <= 0)), axis=1)
    if limit is not None and fraction >= limit * (1 - 1e-2):
        ok &= d @ g_c <= 0
    return float(max(0.0, np.max(-(d @ g_f), where=ok, initial=0.0)))


class StudyWarning(UserWarning):
    """Some of a study's subjects have results predict would flag."""


def _bounds(bounds, name, unit):
    """(low, high) as floats with 0 < low < high, else ValueError."""
    try:
        low, high = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"{name} {bounds!r} must be two numbers (low, high) in {unit}") from None
    if not (0 < low < high < np.inf):
        raise ValueError(f"{name} {bounds} must be 0 < low < high (in {unit}, finite)")
    return low, high


def _check_run(steps, learning_rate, start, bounds, names, minimum_steps):
    """The optimiser's settings: whole steps >= minimum_steps, a finite
    positive learning rate, and a start (if given) within the bounds (one
    outside would be returned as the design with steps=0, a negative one as
    NaN)."""
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) \
            or steps < minimum_steps:
        raise ValueError(f"steps {steps!r} must be a whole number of at least {minimum_steps}")
    if isinstance(learning_rate, bool) or not (np.isfinite(learning_rate)
                                               and learning_rate > 0):
        raise ValueError(f"learning_rate {learning_rate!r} must be a finite number above 0")
    if start is not None:
        try:
            values = [float(v) for v in start]
        except (TypeError, ValueError):
            values = None
        if values is None or len(values) != 2:
            raise ValueError(f"start {start!r} must be ({names[0]}, {names[1]})")
        for value, (low, high), name in zip(values, bounds, names):
            if not low <= value <= high:
                raise ValueError(f"start's {name} {value:g} is outside its bounds "
                                 f"[{low:g}, {high:g}]")


def _ignored_floor(frame, what, source):
    if "floor" in frame.columns:
        warnings.warn(f"{source}: its floor column is not used: {what}", StudyWarning,
                      stacklevel=3)


def _refuse_repeats(names, what, advice):
    """ValueError where a name is given twice: the summary's rows and the
    peaks are keyed by name (the second would hide the first)."""
    seen = [str(n).lower() for n in names]
    twice = sorted({n for n in seen if seen.count(n) > 1})
    if twice:
        raise ValueError(f"{what}: {twice} given more than once; the summary and the peaks "
                         f"are keyed by name, so one would hide the other ({advice})")


def _model_flags(res, inputs, subjects, law):
    """{what: whether each subject has it} for the states predict flags that
    the model allows and a body cannot reach, or that the model's law makes
    (docs/limits.md): a tissue compressed past its thickness (its own share
    under the series law), a peak at first contact (the damper's c v), a BMI
    outside the range of the Table 1 regressions; under the stage law, a
    compression past its first threshold (the force jumps there: predict's
    accuracy warning)."""
    tissue_d = np.asarray(tissue.tissue_compression(
        np.asarray(res.max_compression_m, float), inputs, law), float)
    bmi = tissue.bmi(np.asarray(subjects.height_m, float), np.asarray(subjects.mass_kg, float))
    lo, hi = _frame.BMI_RANGE
    return {
        "with the tissue compressed past its own thickness (a state the model allows and a "
        "body cannot reach)": tissue_d > np.asarray(inputs.thickness_m, float) * (1 + 1e-9),
        "with the peak at first contact (the damper's c v, an artefact of Kelvin-Voigt "
        "damping)": (np.asarray(res.time_to_peak_s, float) == 0)
        & (np.asarray(inputs.damping_N_s_per_m, float) > 0),
        f"with a BMI outside {lo:g}-{hi:g} (the regressions' range)": (bmi < lo) | (bmi > hi),
    } | ({"past the stage law's first threshold, where its force jumps (the peak resolved only "
          "to the time step: accuracy not guaranteed)": api.stage_crossed(inputs, res)}
         if law == options.SpringLaw.STAGE else {})


def _warn_flagged(res, what, source, model=None):
    """A warning naming how many of a study's subjects have a peak predict
    would flag (not confirmed by the end time, a fast mode no step resolves, a
    pad bottomed out, and the states of `model`: _model_flags): a summary
    counts them as computed."""
    parts = []
    reached = np.asarray(res.peak_reached, bool)
    if not reached.all():
        parts.append(f"{int((~reached).sum())} peak(s) not confirmed by the end time (the "
                     "largest force up to then is counted)")
    if res.step_resolved is not None and not np.all(res.step_resolved):
        parts.append(f"{int((~np.asarray(res.step_resolved, bool)).sum())} with a fast mode no "
                     "step resolves (accuracy not guaranteed)")
    if res.protector_bottomed_out is not None and np.any(res.protector_bottomed_out):
        parts.append(f"{int(np.sum(res.protector_bottomed_out))} with the pad bottomed out "
                     "(the model's pad then passes its own thickness)")
    for text, mask in (model or {}).items():
        if np.any(mask):
            parts.append(f"{int(np.sum(mask))} {text}")
    if parts:
        if model and any(np.any(m) for m in model.values()):
            parts[-1] += " (docs/limits.md)"
        warnings.warn(f"{source}, {what}: of {reached.size} subjects, {'; '.join(parts)}; "
                      "`hipjax predict` on the same rows flags which", StudyWarning,
                      stacklevel=3)


# A design's progress line: after the first step (with the time it took and
# what the whole run would take at that rate), every tenth of the steps, and
# at least every PROGRESS_SECONDS (a large cohort's step can take a minute).
PROGRESS_SECONDS = 60.0


class _StepProgress:
    def __init__(self, name, steps, show):
        self.name, self.steps, self.show = name, steps, show
        self.start = self.last = time.perf_counter()

    def tick(self, step, text):
        if not self.show:
            return
        now = time.perf_counter()
        if step == 1 and self.steps > 1:
            took = now - self.start
            print(f"{self.name}: step 1/{self.steps}, {text} ({took:.1f} s with compilation; "
                  f"at most about {took * self.steps / 60:.1f} min for all {self.steps} steps at "
                  "that rate)", file=sys.stderr, flush=True)
        elif step % max(self.steps // 10, 1) == 0 or now - self.last >= PROGRESS_SECONDS:
            print(f"{self.name}: step {step}/{self.steps}, {text}", file=sys.stderr, flush=True)
        else:
            return
        self.last = now


# floor_design's design keeps its deflection limit to this relative tolerance.
FEASIBLE_TOLERANCE = 1e-3


def floor_design(frame, *, stiffness_bounds=(20e3, 500e3), thickness_bounds=(0.01, 0.15),
                 objective="mean", quantile=0.95, max_deflection_fraction=0.5,
                 steps=150, learning_rate=0.05, parameter_set=None, start=None, progress=None,
                 spring_law=None, contact=None, source="input"):
    """Choose floor stiffness (N/m) and thickness (m) within bounds to minimise
    the cohort's mean (or a high quantile of) peak force, by gradient (optax
    Adam on the logs, projected onto the bounds).

    The floor model has no compression limit, so without a constraint the
    softest, thickest floor always wins. max_deflection_fraction (an
    assumption, default 0.5; None to drop it) is a constraint: no subject's
    floor deflection may exceed that fraction of the thickness. It is kept by
    an augmented Lagrangian (a multiplier per subject, updated between rounds
    of Adam steps, with a growing penalty weight; Nocedal & Wright, Numerical
    Optimization, 2nd ed., Sec. 17.4): the result is the best design found
    that keeps it (`feasible` True: the largest deflection fraction at most
    FEASIBLE_TOLERANCE, 1e-3, relative above the limit: an augmented
    Lagrangian approaches a limit the optimum sits on from either side, and
    ends within a fraction of it), or, if
    none does, the one that comes closest, with `feasible` False.

    One plan (runner.plan) holds for every floor in the bounds: each subject
    at the step predict would plan for the lightest floor (finer than dt for
    floors under about 1 cm) and to the end time of the softest; bounds whose
    lightest floor no step resolves are refused. Gradients by forward mode.

    Returns a dict: stiffness_N_per_m, thickness_m, time_step_s, peak_N (the
    cohort's mean or quantile peak), rigid_N, attenuation_pct (of peak_N
    against the rigid floor), max_deflection_fraction (largest floor
    deflection over thickness in the cohort), limit (the constraint),
    feasible, on_bound (which bounds the optimum sits on), protectors (the
    cohort's protectors, from its `protector` column, worn on every floor:
    {name: subjects}, 'none' for bare ones), parameter_set, spring_law and
    contact (what ran), converged (the
    design keeps the constraint, the last round moved z by less than 1e-3 or
    changed the peak by less than 1e-3 of it, and open_gain, the share of
    the objective a feasible move could still gain to first order
    (_open_gain), is at most OPEN_GAIN, 1 %), open_gain, history
    (the Lagrangian by step); and `score` and `deflection`, the peak and the
    largest deflection fraction as functions of log(stiffness, thickness).
    progress: a line on stderr after the first step (with what all the steps
    would take at its rate), then every 10 % of the steps and at least every
    PROGRESS_SECONDS (None: on a terminal only).
    source: the frame's name in its errors and warnings (a file's path, say).
    """
    frame = _frame.as_frame(frame)
    stiffness_bounds = _bounds(stiffness_bounds, "stiffness_bounds", "N/m")
    thickness_bounds = _bounds(thickness_bounds, "thickness_bounds", "m")
    _check_run(steps, learning_rate, start, (stiffness_bounds, thickness_bounds),
               ("stiffness", "thickness"), minimum_steps=0)
    _ignored_floor(frame, "floor_design runs every subject on the designed floor", source)
    if objective not in ("mean", "quantile"):
        raise ValueError(f"objective '{objective}' must be 'mean' or 'quantile'")
    if objective == "quantile" and not 0 < quantile < 1:
        raise ValueError(f"quantile {quantile} must be in (0, 1)")
    limit = max_deflection_fraction
    if limit is not None and not 0 < limit <= 1:
        raise ValueError(f"max_deflection_fraction {limit} must be in (0, 1]")

    def at_floor(k, t):
        return api.prepare(frame.assign(floor="custom", floor_stiffness_N_per_m=k,
                                        floor_thickness_m=t), parameter_set=parameter_set,
                           carried=False, source=source)

    inputs, subjects, _, _, params = at_floor(np.sqrt(np.prod(stiffness_bounds)),
                                              np.sqrt(np.prod(thickness_bounds)))
    # The cohort's own protectors (its `protector` column), worn on every floor.
    pads, pad_names = _frame.to_protectors(frame, source=source)
    pads = pads if pads.present.any() else None
    worn = {str(k): int(v) for k, v in pd.Series(pad_names).value_counts(sort=False).items()}
    # The smooth spring: its gradients drive the optimiser.
    law, cont = api.laws(params, spring_law, contact, subjects, source)
    cfg = runner.config(inputs, spring=options.SPRING_FOR_GRADIENTS, spring_law=law,
                       contact=cont, protector=pads)
    # The lightest floor has the fastest mode (its rate and frequency grow with
    # stiffness and fall with thickness); the softest takes longest.
    lightest = at_floor(stiffness_bounds[1], thickness_bounds[0])[0]
    softest = at_floor(stiffness_bounds[0], thickness_bounds[1])[0]
    try:
        plan = runner.plan(inputs, cfg, protector=pads, derivative="forward",
                          cover=((lightest, pads), (softest, pads)))
    except runner.BudgetError as err:
        raise runner.BudgetError(
            f"the bounds reach floors the run budget does not cover, the lightest (stiffness "
            f"{stiffness_bounds[1]:g} N/m, thickness {thickness_bounds[0]:g} m) or the "
            f"softest (stiffness {stiffness_bounds[0]:g} N/m, thickness "
            f"{thickness_bounds[1]:g} m): raise the lower thickness bound (--min-thickness-m) "
            "or the lower stiffness bound (--min-stiffness-N-per-m), or lower the upper "
            f"ones ({err})") from None
    if not plan.resolved.all():
        raise ValueError(f"thickness_bounds from {thickness_bounds[0]} m with stiffness_bounds "
                         f"up to {stiffness_bounds[1]} N/m reach a floor whose fast mode even "
                         f"a step of dt / 2**{runner.MAX_LEVEL} does not resolve: raise the "
                         "lower thickness bound")
    s = Subjects(*map(jnp.asarray, subjects))
    lo = jnp.log(jnp.array([stiffness_bounds[0], thickness_bounds[0]]))
    hi = jnp.log(jnp.array([stiffness_bounds[1], thickness_bounds[1]]))

    def run_at(z):
        k, t = jnp.exp(z[0]), jnp.exp(z[1])
        sub = s._replace(floor_stiffness_N_per_m=jnp.full_like(s.mass_kg, k),
                         floor_thickness_m=jnp.full_like(s.mass_kg, t))
        return runner.run(plan, resolve(sub, params), pads)

    def summarised(res, z):
        p = res.peak_force_N
        peak = jnp.mean(p) if objective == "mean" else jnp.quantile(p, quantile)
        return peak, res.max_floor_deflection_m / jnp.exp(z[1])

    def simulate(z):
        return summarised(run_at(z), z)

    def score(z):
        return simulate(z)[0]

    # Start at the stiffest, thickest floor (feasible when anything is).
    z = jnp.log(jnp.array(start)) if start is not None else hi
    scale = float(simulate(z)[0])  # the Lagrangian in units of the start's peak

    def lagrangian(z, lam, mu):
        value, fraction = simulate(z)
        out = value / scale
        if limit is None:
            return out
        g = fraction - limit
        return out + jnp.sum(jnp.maximum(0.0, lam + mu * g) ** 2 - lam**2) / (2.0 * mu)

    @jax.jit
    def value_and_grad(z, lam, mu):
        # forward mode: two tangents through the scans (the early exit kept)
        values, grads = jax.vmap(lambda e: jax.jvp(lambda x: lagrangian(x, lam, mu), (z,),
                                                   (e,)))(jnp.eye(2))
        return values[0], grads

    n = int(inputs.effective_mass_kg.shape[0])
    lam, mu = jnp.zeros(n), jnp.asarray(10.0)
    rounds = 1 if limit is None else min(6, max(steps // 10, 1))
    # `steps` in all: the first rounds take one more where they do not divide
    per_round = [steps // rounds + (r < steps % rounds) for r in range(rounds)]
    history = []
    ticker = _StepProgress("floor design", steps, devices.shows_progress(progress))
    best = None  # (peak, z) of the best design that keeps the constraint
    closest = None  # (largest fraction, z) when none does
    moved, round_peaks = np.inf, []
    for r in range(rounds):
        # Each round starts Adam afresh at a halved rate: the multipliers move
        # the optimum a little per round, and the smaller steps settle on it.
        opt = optax.adam(learning_rate * 0.5**r)
        state = opt.init(z)
        z_round = z
        for _ in range(per_round[r]):
            value, grad = value_and_grad(z, lam, mu)
            history.append(float(value) * scale)
            updates, state = opt.update(grad, state)
            z = optax.projections.projection_box(optax.apply_updates(z, updates), lo, hi)
            ticker.tick(len(history), f"Lagrangian {history[-1]:.1f} N")
        peak, fraction = (float(x) for x in (lambda o: (o[0], jnp.max(o[1])))(simulate(z)))
        moved = float(jnp.max(jnp.abs(z - z_round)))
        round_peaks.append(peak)
        if limit is None or fraction <= limit * (1 + FEASIBLE_TOLERANCE):
            if best is None or peak < best[0]:
                best = (peak, z)
        elif closest is None or fraction < closest[0]:
            closest = (fraction, z)
        if limit is not None:
            g = simulate(z)[1] - limit
            lam = jnp.maximum(0.0, lam + mu * g)
            mu = mu * 4.0
    feasible = best is not None
    z = best[1] if feasible else closest[1]
    open_gain = _open_gain(simulate, z, lo, hi, limit, scale)
    final = run_at(z)
    peak, fraction = summarised(final, z)
    _warn_flagged(final._replace(step_resolved=plan.resolved), "the designed floor", source,
                  model=_model_flags(final, inputs, subjects, law))
    edge = 1e-6
    on_bound = [name for name, hit in (
        ("min stiffness", z[0] <= lo[0] + edge), ("max stiffness", z[0] >= hi[0] - edge),
        ("min thickness", z[1] <= lo[1] + edge), ("max thickness", z[1] >= hi[1] - edge)) if hit]
    rigid_in, *_ = api.prepare(_frame.on_floor(frame, "rigid"), parameter_set=parameter_set,
                               carried=False, source=source)
    rigid_p = runner.simulate_batch(rigid_in, cfg._replace(n_steps=runner.config(
        rigid_in, spring=options.SPRING_FOR_GRADIENTS, spring_law=law, contact=cont,
        protector=pads).n_steps), protector=pads, progress=False)
    rigid = float(np.mean(rigid_p.peak_force_N) if objective == "mean"
                  else np.quantile(rigid_p.peak_force_N, quantile))
    _warn_flagged(rigid_p, "the rigid floor (the reference)", source,
                  model=_model_flags(rigid_p, rigid_in, subjects, law))
    return {"stiffness_N_per_m": float(jnp.exp(z[0])), "thickness_m": float(jnp.exp(z[1])),
            "time_step_s": float(plan.time_step_s.min()),
            "peak_N": float(peak), "rigid_N": rigid,
            "attenuation_pct": 100 * (1 - float(peak) / rigid),
            "peak_reached_fraction": float(np.mean(final.peak_reached)),
            "max_deflection_fraction": float(jnp.max(fraction)), "limit": limit,
            "feasible": feasible, "on_bound": on_bound, "protectors": worn,
            "parameter_set": _params.label(params), "spring_law": law.value,
            "contact": cont.value,
            "converged": bool(feasible and open_gain <= OPEN_GAIN and (moved < 1e-3 or (
                len(round_peaks) > 1 and abs(round_peaks[-1] - round_peaks[-2])
                <= 1e-3 * abs(round_peaks[-1])))),
            "open_gain": open_gain,
            "history": history, "score": score,
            "deflection": lambda z: jnp.max(simulate(z)[1])}


def risk_frame(frame, peaks):
    """A long DataFrame (bmi_kg_per_m2, floor, protector, peak_force_N,
    fracture_probability) of peaks_by_floor's peaks, for plots.risk_by_bmi.
    `frame` is the cohort peaks_by_floor ran, in the same order: each row's
    BMI goes with the peak at its position."""
    frame = _frame.as_frame(frame)
    for key, p in peaks.items():
        if np.shape(p) != (len(frame),):
            raise ValueError(f"risk_frame: the peaks of {key!r} are {np.size(p)} for a frame "
                             f"of {len(frame)} rows; give the frame peaks_by_floor ran")
    bmi = np.asarray(frame.mass_kg, float) / np.asarray(frame.height_m, float) ** 2
    strength = risk.strength()
    parts = []
    for key, p in peaks.items():
        floor, pad = (key, "none") if isinstance(key, str) else key
        parts.append(pd.DataFrame({"bmi_kg_per_m2": bmi, "floor": floor, "protector": pad,
                                   "peak_force_N": p, "fracture_probability": np.asarray(
                                       risk.fracture_probability(p, strength))}))
    return pd.concat(parts, ignore_index=True)


DESIGN_LIKE = "Safehip Soft"


def protector_design(frame, *, floor="rigid", thickness_bounds=(0.004, 0.02),
                     stiffness_bounds=(2e4, 2e6), like=DESIGN_LIKE, plateau_force_N=None,
                     load_share=None, mass_kg=None, densification_strain=None,
                     damping_N_s_per_m=None, steps=80,
                     learning_rate=0.1, start=None, grid=None, parameter_set=None,
                     progress=None, spring_law=None, contact=None, source="input"):
    """Choose a pad's thickness (m) and initial stiffness (N/m) within bounds
    to minimise the cohort's expected fracture probability (the mean over the
    cohort of hipjax.risk.fracture_probability of the femur's peak), by
    gradient: optax Adam on the logs, projected onto the bounds (the upper
    thickness bound is the comfort bound).

    The pad's other properties are held fixed, at those of the catalogue
    protector `like` (default Safehip Soft: the catalogue's fitted foam, its
    2 kN plateau and fitted load share; data/protector_models.csv) unless
    given: plateau force, load share, mass, densification strain, damping;
    the result's `held_fixed` names them with their values. Every
    evaluation runs at one step: the finest that simulate_batch plans for the
    pads at the start and for the thinnest, stiffest pad of the bounds
    (checked again at the optimum through the planned path:
    `planned_objective`). Gradients by forward mode.

    The start is `start` (thickness, stiffness), else the box's centre in
    logs, or its thickest, stiffest pad where the centre bottoms out for
    some subject. Bottoming out is a constraint the design keeps where it
    can: if the last step bottoms out for some subject, the design is the
    best earlier step where none did (`best_unbottomed_step`, converged
    then false).

    grid: (n_thickness, n_stiffness) to also evaluate the objective on a
    log-spaced grid over the bounds, through the same kernel (`grid` entry:
    thickness, stiffness, objective arrays; `grid_best`).

    Returns a dict: thickness_m, stiffness_N_per_m, objective (the expected
    fracture probability), planned_objective, unprotected (the same cohort
    without a pad), bottomed_out_fraction (of the cohort, at the optimum),
    feasible (no subject bottoms the pad out: one that does passes the pad's
    thickness in the model, so its low peak is no pad's), on_bound,
    converged (the last five objectives within 1e-6 relative of each other),
    floor, parameter_set, spring_law and contact (what ran), history, and
    the grid entries when asked for.
    source: the frame's name in its errors and warnings (a file's path, say).
    """
    frame = _frame.as_frame(frame)
    thickness_bounds = _bounds(thickness_bounds, "thickness_bounds", "m")
    stiffness_bounds = _bounds(stiffness_bounds, "stiffness_bounds", "N/m")
    _check_run(steps, learning_rate, start, (thickness_bounds, stiffness_bounds),
               ("thickness", "stiffness"), minimum_steps=1)
    if grid is not None and not (
            isinstance(grid, (tuple, list)) and len(grid) == 2
            and all(isinstance(g, (int, np.integer)) and not isinstance(g, bool) and g >= 2
                    for g in grid)):
        raise ValueError(f"grid {grid!r} must be (n_thickness, n_stiffness), two whole "
                         "numbers of at least 2")
    _ignored_floor(frame, f"protector_design runs every subject on its `floor` ({floor!r})",
                   source)
    known = protector.catalogue()
    name = {k.lower(): k for k in known}.get(str(like).lower())
    if name is None:
        raise ValueError(f"like '{like}' must be a protector of data/protector_models.csv: "
                         f"{list(known)}")
    base = known[name]
    fixed = {"plateau_force_N": plateau_force_N, "load_share": load_share, "mass_kg": mass_kg,
             "densification_strain": densification_strain,
             "damping_N_s_per_m": damping_N_s_per_m}
    fixed = {k: float(base[k]) if v is None else float(v) for k, v in fixed.items()}
    protector.make([True], thickness_m=thickness_bounds[1], stiffness_N_per_m=stiffness_bounds[1],
                   **fixed)  # the fixed properties checked against their ranges
    plateau_force_N, load_share = fixed["plateau_force_N"], fixed["load_share"]
    mass_kg, densification_strain = fixed["mass_kg"], fixed["densification_strain"]
    _frame.refuse_protectors(frame, "protector_design puts the designed pad on every subject",
                             source=source)
    inputs, subjects, _, _, params = api.prepare(_frame.on_floor(frame, floor),
                                                 parameter_set=parameter_set, carried=False,
                                                     source=source)
    law, cont = api.laws(params, spring_law, contact, subjects, source)
    inputs = runner.ModelInputs(*(np.asarray(x) for x in inputs))
    n = inputs.effective_mass_kg.shape[0]
    strength = risk.strength()
    lo = jnp.log(jnp.array([thickness_bounds[0], stiffness_bounds[0]]))
    hi = jnp.log(jnp.array([thickness_bounds[1], stiffness_bounds[1]]))
    z0 = jnp.log(jnp.array(start)) if start is not None else 0.5 * (lo + hi)

    def pads_at(z):
        return protector.rows(n, thickness_m=jnp.exp(z[0]), stiffness_N_per_m=jnp.exp(z[1]),
                              plateau_force_N=plateau_force_N, load_share=load_share,
                              mass_kg=mass_kg, densification_strain=densification_strain,
                              damping_N_s_per_m=fixed["damping_N_s_per_m"])

    def concrete(z):
        return protector.ProtectorInputs(*(np.asarray(x) for x in pads_at(z)))

    cfg = runner.config(inputs, spring="smooth", protector=concrete(z0), spring_law=law,
                       contact=cont)

    def planned(z):
        return runner.simulate_batch(inputs, cfg, protector=concrete(z), progress=False)

    # One plan for the box: each row at the finer of the steps its planned
    # runs chose at the start and for the thinnest, stiffest pad (the finest
    # step of the box), to the end time of the thickest, softest (the latest).
    corners = [z0, jnp.array([lo[0], hi[1]]), jnp.array([hi[0], lo[1]])]
    levels = np.max([runner.levels_of(planned(z).time_step_s, cfg.dt) for z in corners[:2]],
                    axis=0)
    plan = runner.plan(inputs, cfg, protector=concrete(z0), derivative="forward",
                      levels=levels, cover=[(inputs, concrete(z)) for z in corners[1:]])

    def objective_and_bottomed(z):
        """(expected fracture probability, share of subjects that bottom the
        pad out) from one run."""
        out = runner.run(plan, inputs, pads_at(z))
        return jnp.stack([jnp.mean(risk.fracture_probability(out.peak_force_N, strength)),
                          jnp.mean(out.protector_bottomed_out.astype(out.peak_force_N.dtype))])

    def objective(z):
        return objective_and_bottomed(z)[0]

    # Forward mode: two tangents through the scan, memory independent of the
    # number of steps (the scan is long at the pads' fine step). The share of
    # subjects that bottom the pad out comes from the same run.
    @jax.jit
    def value_and_grad(z):
        values, grads = jax.vmap(lambda e: jax.jvp(objective_and_bottomed, (z,), (e,)))(
            jnp.eye(2))
        return values[0][0], grads[:, 0], values[0][1]
    # Adam with a cosine-decayed rate: large steps across the box first, then
    # small ones that settle on the flat optimum.
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.1))
    if start is None and float(value_and_grad(z0)[2]) > 0:
        # The box's centre bottoms the pad out for some subject, and the
        # gradient of a bottomed pad's peak leads to thinner, softer pads
        # still: start at the thickest, stiffest pad instead (the one that
        # bottoms out last).
        z0 = hi
    z, state = z0, opt.init(z0)
    history = []
    ticker = _StepProgress("protector design", steps, devices.shows_progress(progress))
    best = None  # (objective, z) of the best step where no subject bottoms the pad out
    for i in range(steps):
        value, grad, worn = value_and_grad(z)
        history.append(float(value))
        if float(worn) == 0 and (best is None or float(value) < best[0]):
            best = (float(value), z)
        # The objective is a probability (small numbers): steps on its gradient
        # scaled by its size, so that the learning rate reads in log units.
        updates, state = opt.update(grad / jnp.maximum(value, 1e-12), state)
        z = optax.projections.projection_box(optax.apply_updates(z, updates), lo, hi)
        ticker.tick(i + 1, f"expected fracture probability {history[-1]:.4f}")
    # The last step's pad bottoms out for some subject: the design is the best
    # step's where none did (a bottomed pad's low peak is not a pad's), if any.
    ended_bottomed = float(value_and_grad(z)[2]) > 0
    went_back = ended_bottomed and best is not None
    if went_back:
        z = best[1]
    at_optimum = planned(z)
    # (a bottomed-out pad makes the design infeasible: said by `feasible`)
    _warn_flagged(at_optimum._replace(protector_bottomed_out=None), "the designed pad", source,
                  model=_model_flags(at_optimum, inputs, subjects, law))
    bare_cfg = runner.config(inputs, spring="smooth", spring_law=law, contact=cont)
    bare_res = runner.simulate_batch(inputs, bare_cfg, progress=False)
    _warn_flagged(bare_res, "without a pad (the reference)", source,
                  model=_model_flags(bare_res, inputs, subjects, law))
    bare = bare_res.peak_force_N
    edge = 1e-6
    on_bound = [name for name, hit in (
        ("min thickness", z[0] <= lo[0] + edge), ("max thickness", z[0] >= hi[0] - edge),
        ("min stiffness", z[1] <= lo[1] + edge), ("max stiffness", z[1] >= hi[1] - edge)) if hit]
    out = {"thickness_m": float(jnp.exp(z[0])), "stiffness_N_per_m": float(jnp.exp(z[1])),
           "objective": float(objective(z)),
           "planned_objective": float(np.mean(risk.fracture_probability(
               at_optimum.peak_force_N, strength))),
           "unprotected": float(np.mean(risk.fracture_probability(bare, strength))),
           "peak_reached_fraction": float(np.mean(at_optimum.peak_reached)),
           "bottomed_out_fraction": float(np.mean(at_optimum.protector_bottomed_out)),
           # a pad that bottoms out passes its own thickness in the model (its
           # law past the crush depth is a finite tangent, not a wall), so its
           # low peak is not a pad's: such a design is not one to take
           "feasible": not bool(np.any(at_optimum.protector_bottomed_out)),
           "on_bound": on_bound, "converged": bool(not went_back and len(history) >= 5
                                                  and np.ptp(history[-5:]) <= 1e-6 * history[-1]),
           # the optimiser's last step bottomed the pad out, and the design is
           # the best earlier step's that did not
           "best_unbottomed_step": went_back,
           "time_step_s": float(plan.time_step_s.min()),
           "like": name, "held_fixed": fixed, "floor": floor,
           "parameter_set": _params.label(params), "spring_law": law.value,
           "contact": cont.value,
           "history": history}
    if grid is not None:
        ts = np.exp(np.linspace(float(lo[0]), float(hi[0]), grid[0]))
        ks = np.exp(np.linspace(float(lo[1]), float(hi[1]), grid[1]))
        batched = jax.jit(jax.vmap(objective_and_bottomed))
        zz = jnp.log(jnp.array([[t, k] for t in ts for k in ks]))
        cells = np.asarray(jnp.concatenate([batched(zz[i:i + 8])
                                            for i in range(0, zz.shape[0], 8)]))
        values, worn_out = cells[:, 0].reshape(grid), cells[:, 1].reshape(grid)
        # the best of the cells where no subject bottoms the pad out (else of all)
        usable = np.where(worn_out == 0, values, np.inf)
        pick = usable if np.isfinite(usable).any() else values
        best = np.unravel_index(np.argmin(pick), values.shape)
        out.update(grid={"thickness_m": ts, "stiffness_N_per_m": ks, "objective": values,
                         "bottomed_out_fraction": worn_out},
                   grid_best={"thickness_m": float(ts[best[0]]),
                              "stiffness_N_per_m": float(ks[best[1]]),
                              "objective": float(values[best]),
                              "bottomed_out_fraction": float(worn_out[best])})
    return out
