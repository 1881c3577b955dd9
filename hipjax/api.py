"""predict(): DataFrame of subjects in, DataFrame of peak forces out."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from hipjax import frame as _frame
from hipjax import runner, params as _params, posterior as _posterior, risk as _risk
from hipjax import options, tissue
from hipjax.records import TRAJECTORY_KEYS
from hipjax.subjects import Subjects, resolve
from hipjax.errors import InputError

# A curve's default end, in multiples of runner.end_time_s (a bound a
# quarter past the time of maximum compression): the unloading of an
# undamped pulse takes as long as its loading, so twice the bound covers
# the whole contact.
TRAJECTORY_SPAN = 2.0


class PeakNotReachedWarning(UserWarning):
    """The end time came before some subject's force had peaked."""


def _dtype_name(name):
    """'float64' or 'float32' from a name or a dtype (np.float32,
    jnp.float32, np.dtype("float32"))."""
    if not isinstance(name, str):
        try:
            name = np.dtype(name).name
        except TypeError:
            pass
    if name not in ("float64", "float32"):
        raise ValueError(f"dtype {name!r} must be 'float64' or 'float32'")
    return name


def _dtype(name):
    return jnp.float64 if _dtype_name(name) == "float64" else jnp.float32


def prepare(frame, *, parameter_set=None, source="input", allowed=(), carried=True):
    """Validate and resolve a frame: (model inputs, Subjects, floor names, flags,
    the ParameterSet used). carried: whether the caller's output carries the
    frame's extra columns (predict's does; a study's summary does not), for
    the warning that names them."""
    params = parameter_set if isinstance(parameter_set, _params.ParameterSet) else \
        _params.load(parameter_set or _params.DEFAULT_SET)
    _params.check(params)
    subjects, floors, flags = _frame.to_subjects(frame, params, source=source,
                                                 allowed=allowed, carried=carried)
    inputs = resolve(Subjects(*map(np.asarray, subjects)), params)
    return inputs, subjects, floors, flags, params


class LawWarning(UserWarning):
    """A tissue law asked for that the parameter set does not support: its
    constants make it another law (the bottoming law with its term off is
    the nested law), or its values were fitted under another."""


def laws(params, spring_law=None, contact=None, subjects=None, source="input",
         refit=False):
    """(spring law, contact) for a run: the ones asked for, else the
    parameter set's own (data/parameter_sets.csv), checked; with `subjects`
    (prepare's), a column the law does not use is refused (the power law has
    no stages: a third_stage_factor would be unused). The bottoming law under
    a set whose densification_factor is 0 is warned (LawWarning): it is then
    the nested law, to rounding. An override of a set that hipjax fitted
    (any but lau2022, whose regressions were measured) is warned too, unless
    the caller refits the set under it (`refit`)."""
    law = options.parse(options.SpringLaw, spring_law or params.spring_law, "spring_law")
    cont = options.parse(options.Contact, contact or params.contact, "contact")
    calibrated = params.fit_file or params.stored_name != _params.DEFAULT_SET
    moved = [f"{what} {mine.value} (its own: {own})" for what, mine, own in (
        ("spring_law", law, params.spring_law), ("contact", cont, params.contact))
        if mine.value != own]
    if calibrated and moved and not refit:
        warnings.warn(f"{' and '.join(moved)}: parameter set '{params.name}' was fitted to data "
                      "under its own law and contact, and its values are no calibration under "
                      "others (drop the override, or fit a set under it: hipjax fit --law, "
                      "--contact)", LawWarning, stacklevel=3)
    if law == options.SpringLaw.BOTTOMING:
        try:
            off = float(np.asarray(params.densification_factor)) == 0.0
        except (TypeError, jax.errors.ConcretizationTypeError):
            off = False  # traced: a fit moves it
        if off:
            warnings.warn(f"spring_law bottoming: parameter set '{params.name}' has "
                          "densification_factor 0, so the bottoming term is off and the "
                          "results are the nested law's; give the set a densification_factor "
                          "(hipjax.params.with_values, or a fit file of hipjax fit), or see "
                          "docs/calibration.md for why no shipped set has one",
                          LawWarning, stacklevel=3)
    if subjects is not None and law == options.SpringLaw.POWER:
        given = np.asarray(subjects.has_third_stage_factor, bool)
        if given.any():
            raise InputError("third_stage_factor scales the trilinear spring's third stage, and "
                             "the power law has no stages (it would be unused): leave it empty "
                             "or choose a staged law (nested, stage, bottoming, series)",
                             source=source, row=int(np.argmax(given)) + 1,
                             column="third_stage_factor")
    return law, cont


def predict(frame, *, dt=None, scheme=options.SCHEME, dtype="float64", gradients=False,
            parameter_set=None, t_end=None, spring=options.SPRING_FOR_RESULTS,
            spring_law=None, source="input", allowed_columns=(), progress=None,
            protector=None, uncertainty=False, contact=None, trajectory=False):
    """Peak hip force of every subject of `frame`, in one compiled call.

    Main arguments:
        frame: a DataFrame with one row per subject (or what
            hipjax.frame.as_frame reads as one: a dict of one subject's
            values or of columns, a Series, a list of dicts). Required columns `sex`
            (M/F), `height_m`, `mass_kg`; optional `fall`, `drop_height_m`,
            `velocity_m_s`, `effective_mass_kg`, `floor`, the floor and tissue
            columns of hipjax.frame.INPUT_COLUMNS. An empty cell means: use the
            model.

    Other arguments (keyword only):
        dt: time step in s (default hipjax.runner.DEFAULT_DT_S).
        scheme: "monolithic" (default) or "partitioned" (the paper's order).
        dtype: "float64" (default) or "float32" (bare rows within 2e-6 of
            float64, the catalogue's pads within 1e-4; custom pads flagged,
            up to 0.5 %: docs/numerics.md).
        gradients: add d_peak_d_<name> columns (exact, forward-mode autodiff of
            the discrete model; floor stiffness only on compliant floors, at
            fixed floor damping ratio; where a row has a pad, also of its
            protector_* values, empty on rows without one).
        parameter_set: a name from data/parameters.csv or a ParameterSet.
        t_end: end time in s (default: from a bound past maximum compression),
            rounded up to whole blocks of hipjax.runner.STEP_BUCKET steps: a
            row may run, and find its peak, a little past it.
        spring: "exact" (piecewise, the paper's law; default) or "smooth"
            (softplus of width hipjax.runner.DEFAULT_WIDTH_M, for gradient-based
            fitting: derivatives with respect to thickness and thresholds exist
            everywhere, not only almost everywhere). The two agree to about
            1e-6 relative at the default width (convergence study in the
            docs/numerics.md); exact is about 4x faster.
        spring_law: the tissue's spring (hipjax.options.SpringLaw):
            "nested" (the paper's trilinear law, continuous force), "stage"
            (stage stiffness times compression, the paper's Eq. (6)
            reading; its force jumps at the thresholds, and a row that
            passes one is flagged: the jump is resolved only to the time
            step), "bottoming" (nested, and the tissue bottoms out as the
            compression nears its thickness), "power" (the pelvis-release
            spring K STT (d/STT)^n, bottoming too) or "series" (nested
            tissue that cannot pass its thickness, in series with a linear
            skeletal spring); see hipjax.tissue.spring.
            Default: the parameter set's own (data/parameter_sets.csv).
        contact: the tissue's damping, "kelvin_voigt" (c d', the paper's)
            or "hunt_crossley" ((c / STT) d d', no force jump at first
            contact); see hipjax.tissue.CONTACTS. Default: the set's own.
        protector: a protector of data/protector_models.csv for every row
            whose `protector` cell is empty or missing (default: none). Rows
            with a protector run through the layered stack (hipjax.stack).
        uncertainty: add the predictive quantiles `peak_force_q05_N`,
            `peak_force_q50_N`, `peak_force_q95_N`, from the parameter set's
            posterior draws (hipjax.posterior; the set must have draws, such as
            "hipjax-bayes" or a `hipjax fit --method nuts` result file).
        progress: show a progress line on stderr (None: only on a terminal).
            Subjects are simulated in cache-sized chunks over all local devices
            (hipjax.devices); call hipjax.devices.use_all_cores() before JAX
            starts to get one CPU device per core.
        trajectory: also return the force-time curves of the same run (a
            long DataFrame, as hipjax.trajectory gives): every row is then
            recorded to one common end time (t_end, or by default
            TRAJECTORY_SPAN times the bound past maximum compression, so that
            the curves show the unloading), so keep the batch small.

    Returns:
        The input columns plus the values actually used, `peak_force_N` (on
        the femur), `time_to_peak_s`, `max_compression_m` (the body's
        over the trochanter; under the series law also
        `max_tissue_compression_m`, the tissue's share), `peak_reached`,
        `protector`, `factor_of_risk` and `fracture_probability`
        (hipjax.risk), what ran (`parameter_set`, `spring_law`, `contact`,
        `scheme`, `dtype`, and `given_inputs`: which of the values used
        were given, the rest derived), and `warnings`; with
        trajectory=True, (that table, the curves).

    Raises:
        hipjax.InputError: bad input, naming the row, the column and the range.
    """
    frame = _frame.as_frame(frame)
    inputs, subjects, floors, flags, params = prepare(
        frame, parameter_set=parameter_set, source=source, allowed=allowed_columns)
    spring_law, contact = laws(params, spring_law, contact, subjects, source)
    if uncertainty and (spring_law, contact) != laws(params):
        # the draws are the posterior of the set's own model
        raise ValueError(f"uncertainty: the posterior draws of '{params.name}' are those of its "
                         f"own law and contact ({params.spring_law}, {params.contact}); under "
                         f"{spring_law.value}, {contact.value} they are no posterior: drop the "
                         "spring_law / contact override, or use a set calibrated under them")
    inputs = runner.cast(inputs, _dtype(dtype))
    pads, pad_names = _frame.to_protectors(frame, source=source, default=protector or "none")
    pads = pads if pads.present.any() else None
    given_t_end = t_end
    if trajectory and t_end is None:
        # The bound lies just past the maximum compression; the unloading
        # takes about as long again, so a curve runs to TRAJECTORY_SPAN times
        # it (the table's numbers are those of the first impact either way).
        t_end = TRAJECTORY_SPAN * runner.end_time_s(inputs, pads, spring_law)
    cfg = runner.config(inputs, dt=dt, t_end=t_end, scheme=scheme, spring=spring,
                       spring_law=spring_law, protector=pads, contact=contact,
                       trajectory=trajectory)
    if given_t_end is not None and _runs_past(given_t_end, cfg.dt):
        warnings.warn(f"t_end {given_t_end:.3g} s: the run goes on to "
                      f"{runner.simulated_end_s(given_t_end, cfg.dt):.3g} s (whole blocks of "
                      f"{runner.STEP_BUCKET} steps of {cfg.dt:.3g} s), and a peak after t_end "
                      "is counted", UserWarning, stacklevel=2)
    if not isinstance(gradients, (bool, np.bool_)):
        raise ValueError(f"gradients {gradients!r} must be True or False: True adds every "
                         "d_peak_d_<input> column at once")
    fields = (runner.GRADIENT_FIELDS + (runner.PAD_GRADIENT_FIELDS if pads is not None else ())
              if gradients else ())
    res = runner.simulate_batch(inputs, cfg, protector=pads, progress=progress, t_end=t_end)
    if t_end is None and not bool(np.all(res.peak_reached)):
        # The end-time bound came too soon for some row: run the batch to
        # twice its end (a row's results do not depend on its batch).
        t_end = 2.0 * cfg.n_steps * cfg.dt
        res = runner.simulate_batch(inputs, cfg, protector=pads, progress=progress, t_end=t_end)
    if fields:
        res = res._replace(gradients=runner.batch_gradients(
            inputs, cfg._replace(trajectory=False), fields, protector=pads,
            levels=runner.levels_of(res.time_step_s, cfg.dt), progress=progress, t_end=t_end))
    reached = res.peak_reached
    if not reached.all():
        rows = (np.flatnonzero(~reached) + 1).tolist()
        ran = runner.simulated_end_s(t_end, cfg.dt) if t_end else cfg.n_steps * cfg.dt
        warnings.warn(f"by the end time, {ran:.3g} s, the run could "
                      f"not confirm that row(s) {rows[:10]}{'...' if len(rows) > 10 else ''} "
                      "had passed their peak (the compression still rising, or its maximum "
                      "below the static load): their peak_force_N is the largest force up to "
                      "then (a later end: t_end in hipjax.predict, --t-end-s on the command "
                      "line)", PeakNotReachedWarning,
                      stacklevel=2)
        flags.add_rows(np.flatnonzero(~reached), "peak not confirmed by the end time")
    if spring_law == options.SpringLaw.STAGE:
        _stage_check(flags, inputs, res)
    change = None
    if not np.all(res.step_resolved):
        rows = np.flatnonzero(~np.asarray(res.step_resolved))
        change = np.zeros(len(res.step_resolved))
        change[rows] = runner.step_change(inputs, cfg, res, rows, protector=pads, t_end=t_end)
    # in float64 whatever the run's dtype: under the series law the tissue's
    # share d - F_s(d) / k_s stops at the thickness, which float32's
    # cancellation would overshoot by far more than the check's 1e-9
    tissue_d = np.asarray(tissue.tissue_compression(res.max_compression_m.astype(float),
                                                    runner.cast(inputs, jnp.float64),
                                                    spring_law), float)
    _validity_flags(flags, inputs, subjects, res, tissue_d, spring_law, change)
    if _dtype_name(dtype) == "float32" and pads is not None:
        # float32 holds bare rows and the catalogue's pads to 1e-4 of
        # float64, not every custom pad (up to 4e-3 on random ones:
        # docs/numerics.md)
        flags.add_rows(np.flatnonzero(np.asarray(pad_names) == "custom"),
                       "float32 with a custom protector: the peak may be off by up to 0.5 % "
                       "(float64 holds 1e-3)")
    quantiles = _quantiles(parameter_set or params.name, params, inputs, subjects, pads, cfg,
                           flags, progress) if uncertainty else None
    out = _frame.to_frame(frame, inputs, subjects, floors, flags, params, res, pads)
    out = _with_risk(out, pad_names, res)
    if pads is not None:
        out = _frame.with_pads(out, pads)
    if spring_law == options.SpringLaw.SERIES:
        out.insert(out.columns.get_loc("max_compression_m") + 1, "max_tissue_compression_m",
                   tissue_d)
    warnings_column = out.pop("warnings")
    out["spring_law"], out["contact"] = spring_law.value, contact.value
    out["scheme"] = options.parse(options.Scheme, scheme, "scheme").value
    out["dtype"] = _dtype_name(dtype)
    out["warnings"] = warnings_column
    if quantiles is not None:
        warnings_column = out.pop("warnings")
        for q, row in zip(_posterior.QUANTILES, quantiles):
            out[f"peak_force_q{round(100 * q):02d}_N"] = row
        out["warnings"] = warnings_column
    if trajectory:
        return out, _curves(res.trajectory)
    return out


def _curves(traj):
    """A Results trajectory as a long DataFrame: row, then its columns in
    records.TRAJECTORY_KEYS' order (a dict of arrays comes back from JAX with
    its keys sorted)."""
    n, length = np.shape(traj["time_s"])
    columns = {"row": np.repeat(np.arange(n), length)}
    columns.update((k, np.asarray(traj[k], float).reshape(-1)) for k in TRAJECTORY_KEYS)
    return pd.DataFrame(columns)


def _warn_if_changed(params):
    """A warning where a ParameterSet differs from the stored set of its name:
    the posterior draws are the stored set's and may not hold the changes."""
    changed = _params.changed(params)
    if changed:
        warnings.warn(f"uncertainty: the posterior draws are those of the stored set "
                      f"'{params.name}', and this set differs from it in {changed}: the "
                      "quantiles may not carry those changes (the point peak does)",
                      stacklevel=4)


def _quantiles(parameter_set, params, inputs, subjects, pads, cfg, flags, progress):
    """Predictive quantiles of every row's peak over the set's posterior draws,
    all draws of all rows in one batch through simulate_batch."""
    if isinstance(parameter_set, _params.ParameterSet) and params.fit_file:
        parameter_set = params.fit_file  # a fit result's set: its file's draws
    elif isinstance(parameter_set, _params.ParameterSet) or not str(parameter_set).endswith(
            ".json"):
        parameter_set = params.name  # a named set's own spelling
        _warn_if_changed(params)
    draws = _posterior.thin(_posterior.load(parameter_set))
    bmi = tissue.bmi(np.asarray(subjects.height_m, float), np.asarray(subjects.mass_kg, float))
    log_k, log_c = _posterior.log_factors(draws, params, subjects.sex, bmi,
                                          subjects.has_tissue_stiffness,
                                          subjects.has_tissue_damping)
    n_draws, n = log_k.shape

    def tile(x):
        return jnp.tile(jnp.asarray(x), n_draws)
    tiled = jax.tree_util.tree_map(tile, inputs)
    tiled = tiled._replace(
        stiffness_N_per_m=tiled.stiffness_N_per_m * jnp.exp(jnp.asarray(log_k.ravel())),
        damping_N_s_per_m=tiled.damping_N_s_per_m * jnp.exp(jnp.asarray(log_c.ravel())))
    tiled = _posterior.moved_inputs(draws, tiled, subjects, n_draws)
    # the draws' factors are float64: back to the run's dtype (float32 opt-in)
    tiled = runner.cast(tiled, jnp.asarray(inputs.effective_mass_kg).dtype)
    tiled_pads = None if pads is None else jax.tree_util.tree_map(tile, pads)
    # Softer draws peak later: the end of the latest draw.
    draw_cfg = runner.config(tiled, dt=cfg.dt, protector=tiled_pads)
    draw_cfg = cfg._replace(trajectory=False, n_steps=max(cfg.n_steps, draw_cfg.n_steps))
    res = runner.simulate_batch(tiled, draw_cfg, protector=tiled_pads, progress=progress)
    peaks = np.asarray(res.peak_force_N, float).reshape(n_draws, n)
    doubtful = ~(np.asarray(res.peak_reached) & np.asarray(res.step_resolved))
    flags.add_rows(np.flatnonzero(doubtful.reshape(n_draws, n).any(axis=0)),
                   "uncertainty: some posterior draws did not reach the peak or resolve "
                   "the floor")
    return _posterior.predictive_quantiles(peaks, draws)


def _with_risk(out, pad_names, res):
    """The protector column and the risk columns (hipjax.risk), before `warnings`."""
    warnings_column = out.pop("warnings")
    out["protector"] = pad_names
    strength = _risk.strength()
    out["factor_of_risk"] = _risk.factor_of_risk(res.peak_force_N.astype(float), strength)
    out["fracture_probability"] = np.asarray(
        _risk.fracture_probability(res.peak_force_N.astype(float), strength))
    out["warnings"] = warnings_column
    return out


# A peak this many steps or fewer after first contact is flagged.
EARLY_PEAK_STEPS = 20
# A peak earlier than this share of the body's quarter period on its tissue,
# (pi/2) sqrt(m / k) at the tissue's initial stiffness, is flagged as the
# first-contact transient: a stiff pad's or a floor's own mass bouncing, not
# the body's compression (a linear spring peaks at the quarter period, damping
# and a stiffening law bring it earlier, to about a third of it at the
# most; a pad or a compliant floor in series only later). A near-rigid pad
# (1e8 N/m, 80 g) peaked at 0.25 % of it, 1.7 % above the bare hip.
TRANSIENT_SHARE = 0.05


class AccuracyWarning(UserWarning):
    """Some subject's result may miss hipjax's stated accuracy (1e-3)."""


def stage_crossed(inputs, res):
    """Whether each row's compression passed the stage law's first threshold
    (d1 = threshold_1 STT), where its force jumps (_stage_check)."""
    d1 = np.asarray(inputs.threshold_1, float) * np.asarray(inputs.thickness_m, float)
    return np.asarray(res.max_compression_m, float) > d1


def _stage_check(flags, inputs, res):
    """Under the stage law the force jumps where the compression passes a
    threshold (d1 = threshold_1 STT, d2), and a peak at a jump is sampled
    where a step lands: its error is of the order of the jump's damper
    share, not O(dt^2), and a grazing crossing's spike is found only by a
    step inside it (one row of a wide random batch: 1572 N at dt 3e-6, 1594
    at 5e-7, 1616 at 1e-7). So every row whose compression passes d1 is
    flagged; below d1 the force is linear and the peak as accurate as
    under the other laws."""
    crossed = stage_crossed(inputs, res)
    if crossed.any():
        rows = np.flatnonzero(crossed)
        warnings.warn(f"row(s) {(rows + 1).tolist()[:10]}{'...' if rows.size > 10 else ''}: "
                      "under the stage law the force jumps where the compression passes a "
                      "threshold, and a peak at a jump is found only to the time step's "
                      "resolution of it: accuracy not guaranteed (the nested law's force is "
                      "continuous)", AccuracyWarning, stacklevel=3)
        flags.add_rows(rows, "stage law: the force jumps at a threshold the compression "
                       "passes, resolved only to the time step: accuracy not guaranteed")


def _validity_flags(flags, inputs, subjects, res, tissue_d, law=options.SPRING_LAW,
                    change=None):
    """Per-row warnings where the result is outside what the model can vouch
    for: an unresolved floor mode (accuracy, with `change`, the peak's change
    when the step is halved: runner.step_change), and states the model allows
    but the body or the floor cannot reach (docs/limits.md). tissue_d: the
    tissue's own compression (under the series law it stops at the thickness,
    up to rounding of 1e-16 relative: not flagged there)."""
    unresolved = ~res.step_resolved
    if unresolved.any():
        rows = (np.flatnonzero(unresolved) + 1).tolist()
        measured = (np.array([], float) if change is None else
                    np.asarray(change, float)[unresolved & np.isfinite(change)])
        worst = "" if measured.size == 0 else (
            f" (the peak moves by up to {100 * float(np.max(measured)):.2g} % "
            "when the step is halved: its error is likely of that order)")
        warnings.warn(
            f"row(s) {rows[:10]}{'...' if len(rows) > 10 else ''}: even a time step of "
            f"{res.time_step_s.min():.2g} s does not resolve the fastest mode (a light "
            f"floor's, or a light body's on its tissue); the peak may be off by more than "
            f"0.1 %{worst}", AccuracyWarning, stacklevel=3)
    stt = np.asarray(inputs.thickness_m, float)
    rigid = np.asarray(subjects.floor_rigid, bool)
    t_f = np.asarray(subjects.floor_thickness_m, float)
    c = np.asarray(inputs.damping_N_s_per_m, float)
    d, deflection = res.max_compression_m, res.max_floor_deflection_m
    steps = np.asarray(res.time_step_s, float)
    quarter = 0.5 * np.pi * np.sqrt(np.asarray(inputs.effective_mass_kg, float)
                                    / np.asarray(inputs.stiffness_N_per_m, float))

    def each(template, *columns):
        # One message per flagged row (a %-template), all formatted in one
        # call over a tuple of Python floats: a cohort may flag most of its
        # rows, and a format call per row costs several times more.
        def messages(rows):
            if rows.size == 0:
                return []
            values = np.stack([np.asarray(col, float)[rows] for col in columns], axis=1)
            return ("\x00".join([template] * rows.size) % tuple(values.ravel().tolist())
                    ).split("\x00")
        return messages

    accuracy = ("fast mode not resolved at dt %.2g s: accuracy not guaranteed" +
                ("" if change is None else
                 "; the peak moves by %.2g %% when the step is halved"))
    unmeasured = np.zeros_like(unresolved) if change is None else ~np.isfinite(change)
    checks = [
        (unresolved & ~unmeasured, each(accuracy, steps, *(() if change is None else
                                                           (100 * np.asarray(change, float),)))),
        (unresolved & unmeasured,
         each("fast mode not resolved at dt %.2g s: accuracy not guaranteed (half the step, "
              "which would measure the step's effect, is past the run budget)", steps)),
        (tissue_d > stt * (1 + 1e-9),
         each("compression %.3g mm exceeds the tissue thickness %.3g mm",
              1e3 * tissue_d, 1e3 * stt)),
        (~rigid & (deflection > t_f),
         each("floor deflection %.3g mm exceeds the floor thickness %.3g mm",
              1e3 * np.asarray(deflection, float), 1e3 * t_f)),
        ((res.time_to_peak_s == 0) & (c > 0),
         lambda rows: ["peak at first contact (the damper's c v)"] * len(rows)),
        # a peak a few steps after contact is found from a few grid points
        # (0.6 % off at 4 steps: docs/numerics.md), whatever the modes' need
        ((res.time_to_peak_s > 0) & (res.time_to_peak_s < EARLY_PEAK_STEPS * steps),
         each("peak %.3g s after contact, within %.0f time steps: too few to resolve it "
              "(give a smaller dt)", np.asarray(res.time_to_peak_s, float),
              np.asarray(res.time_to_peak_s, float) / steps)),
        ((res.time_to_peak_s > 0) & (np.asarray(res.time_to_peak_s, float) < TRANSIENT_SHARE
                                     * quarter),
         each("peak %.3g ms after contact, %.2g of the body's quarter period on its tissue: "
              "the first-contact transient (a pad's or a floor's own mass), not the body's "
              "compression; a later maximum may be higher",
              1e3 * np.asarray(res.time_to_peak_s, float),
              np.asarray(res.time_to_peak_s, float) / quarter)),
        # a share of the body's mass cannot exceed it (a given effective mass,
        # say in g or for another body, is computed as given, and flagged)
        (np.asarray(inputs.effective_mass_kg, float) > np.asarray(subjects.mass_kg, float),
         each("effective mass %.3g kg exceeds the body mass %.3g kg",
              np.asarray(inputs.effective_mass_kg, float), np.asarray(subjects.mass_kg, float))),
    ]
    bottomed = ("tissue bottomed out (compressed past "
                f"{100 * tissue.BOTTOM_CAP:.0f} % of the tissue under the "
                "bottoming onset): the law runs straight on there")
    checks.append((tissue.past_cap(d, inputs, law), lambda rows: [bottomed] * len(rows)))
    if res.protector_bottomed_out is not None:
        checks.append((res.protector_bottomed_out,
                       each("protector bottomed out (compressed %.1f mm): past the "
                            "range of its law", 1e3 * np.asarray(res.max_protector_compression_m,
                                                                 float))))
    for mask, messages in checks:
        rows = np.flatnonzero(mask)
        flags.add_rows(rows, messages(rows))


def _runs_past(t_end, dt):
    """Whether an end time t_end (s) is run more than one time step past (its
    steps rounded up to whole blocks: runner.simulated_end_s)."""
    return runner.simulated_end_s(t_end, dt) > float(t_end) + dt


def trajectory(frame, **options_of_predict):
    """Force-time curves of the subjects of `frame`, from the very run that
    `predict(frame, **options_of_predict)` makes (same parameter set,
    protector, spring, law, contact, dtype and steps): a long DataFrame with
    columns row, time_s, force_N (on the femur), compression_m (over the
    trochanter, as max_compression_m: the tissue's, and under the series law
    the tissue's and the skeleton's together), protector_compression_m (0
    without one), hip_displacement_m
    and floor_displacement_m, at the batch's time step. `row` is the
    subject's position in `frame`, from 0 (not its index label: the table
    predict returns keeps frame's index, so `table.iloc[row]` is its row;
    `predict --curves` and sensitivity.local count rows from 1)."""
    return predict(frame, trajectory=True, progress=False, **options_of_predict)[1]
