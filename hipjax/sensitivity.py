"""Local sensitivity: exact derivatives and elasticities of the peak force with
respect to every physical input and model constant, by forward-mode autodiff
(one JVP per quantity; on XLA:CPU that beats stacked tangents).

Elasticity e_p = d ln F / d ln p = (p / F) dF/dp: the % change of the peak per
% change of p. Subject-level inputs are perturbed per subject; model constants
(thresholds, stage factors, regression coefficients) for the whole batch, but
each subject's derivative is still its own.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from hipjax import api, frame as _frame, runner, options, tissue
from hipjax.protector import NO_PLATEAU_N
from hipjax.subjects import Subjects, resolve

# Subject-level quantities: (column name, Subjects field, how the model uses it)
SUBJECT_INPUTS = ("height_m", "mass_kg", "velocity_m_s", "effective_mass_kg",
                  "tissue_stiffness_N_per_m", "tissue_thickness_m", "tissue_damping_N_s_per_m",
                  "floor_stiffness_N_per_m", "floor_thickness_m", "floor_damping_ratio")
CONSTANTS = ("threshold_1", "threshold_2", "stage2_factor", "stage3_factor")
# A padded row's protector properties: the columns of a custom protector
# (hipjax.frame.PAD_COLUMNS), each with its ProtectorInputs field.
PAD_INPUTS = tuple((c, c.removeprefix("protector_")) for c in _frame.PAD_COLUMNS)


def spring_constants(law):
    """The trilinear spring's constants where the law uses them (the power
    law's spring is K STT (d / STT)^n alone: none)."""
    return () if options.SpringLaw(law) == options.SpringLaw.POWER else CONSTANTS


def law_constants(law):
    """The model constants of a tissue law beyond the trilinear spring's: the
    skeleton's stiffness in series, the power law's exponent, the bottoming
    term's onset and steepness."""
    law = options.SpringLaw(law)
    extra = {options.SpringLaw.SERIES: ("skeletal_stiffness_kN_per_m",),
             options.SpringLaw.POWER: ("power_exponent",)}.get(law, ())
    if tissue.bottoms_out(law):
        extra += ("densification_onset", "densification_factor")
    return extra


def _as_given(subjects, inputs):
    """The subjects with their resolved velocity, effective mass and tissue
    values given explicitly, so that a derivative with respect to one of them
    holds the others fixed. (Height and body mass are differentiated on the
    original subjects instead, where they act through the fall model and the
    BMI regressions.)"""
    return subjects._replace(
        velocity_m_s=np.asarray(inputs.velocity_m_s),
        has_velocity=np.ones_like(subjects.has_velocity),
        effective_mass_kg=np.asarray(inputs.effective_mass_kg),
        has_effective_mass=np.ones_like(subjects.has_effective_mass),
        tissue_stiffness_N_per_m=(np.asarray(inputs.stiffness_N_per_m)
                                  / subjects.tissue_stiffness_factor),
        has_tissue_stiffness=np.ones_like(subjects.has_tissue_stiffness),
        tissue_thickness_m=np.asarray(inputs.thickness_m),
        has_tissue_thickness=np.ones_like(subjects.has_tissue_thickness),
        tissue_damping_N_s_per_m=np.asarray(inputs.damping_N_s_per_m),
        has_tissue_damping=np.ones_like(subjects.has_tissue_damping))


def local(frame, *, parameter_set=None, dt=None, spring=options.SPRING_FOR_RESULTS,
          protector=None, spring_law=None, contact=None, source="input"):
    """Derivatives and elasticities of the peak force for every subject of
    `frame` (predict's columns; anything hipjax.frame.as_frame reads).

    Returns a long DataFrame: row (counted from 1, as the command line's
    tables and warnings count rows; hipjax.trajectory's `row` is a position,
    from 0), the frame's label columns
    (hipjax.frame.PASSTHROUGH: id, subject_id, study, ...), quantity, value
    (in the unit its name ends with), peak_force_N (the row's peak, as
    predict gives it), d_peak (d peak / d value: N per the value's unit),
    elasticity (d ln peak / d ln value, no unit),
    `through`: "direct" for a quantity held as given, "model" for height and
    body mass acting through the fall model and the BMI regressions, and
    the model (`parameter_set`, `spring_law`, `contact`, as predict records
    them), `protector` (the pad, as predict's column), and `warnings`: the
    row's, as predict gives them (a derivative of a peak
    that is flagged, say not resolved or not confirmed, is no better than
    the peak).

    Model constants: the trilinear spring's (CONSTANTS) and the tissue law's
    own (law_constants: under the series law the skeleton's stiffness).
    Floor quantities are reported only for compliant floors. protector: a
    catalogue protector for rows whose `protector` cell is empty or missing
    (as in predict); padded rows are differentiated through the stack, and
    get the pad's own quantities (PAD_INPUTS; the plateau force only where
    the pad has one).
    spring_law, contact: as predict's (default: the parameter set's own).
    source: the frame's name in an input error (as predict's).
    """
    frame = _frame.as_frame(frame)
    inputs, subjects, floors, _, params = api.prepare(frame, parameter_set=parameter_set,
                                                       source=source, carried=False)
    pads, _ = _frame.to_protectors(frame, source=source, default=protector or "none")
    pads = pads if pads.present.any() else None
    law, contact = api.laws(params, spring_law, contact, subjects, source)
    cfg = runner.config(inputs, dt=dt, spring=spring, protector=pads, spring_law=law,
                       contact=contact)
    # The peaks, their steps and their flags as predict reports them (the
    # same run); its warning on extra columns is prepare's above, again.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", _frame.ExtraColumnsWarning)
        predicted = api.predict(frame, parameter_set=parameter_set, dt=dt, spring=spring,
                                protector=protector, spring_law=spring_law,
                                contact=contact, source=source)
    peaks = predicted.peak_force_N.to_numpy(float)
    steps = predicted.time_step_s.to_numpy(float)
    rigid = np.asarray(subjects.floor_rigid)
    given = Subjects(*map(jnp.asarray, _as_given(subjects, inputs)))
    modelled = Subjects(*map(jnp.asarray, subjects))
    rows = []

    # The derivatives at the steps the peaks ran at (light floors, pads finer).
    plan = runner.plan(inputs, cfg, protector=pads, derivative="forward",
                      levels=runner.levels_of(steps, cfg.dt))

    def peak_of(s, p, q):
        return runner.run(plan, resolve(s, p), q).peak_force_N

    q0 = None if pads is None else jax.tree.map(jnp.asarray, pads)
    zero_q = None if pads is None else _zero_tangent(q0)
    jvp = jax.jit(lambda s, p, ts, tp, tq: jax.jvp(peak_of, (s, p, q0), (ts, tp, tq))[1])
    zero_p = jax.tree.map(jnp.zeros_like, params)
    for name in SUBJECT_INPUTS:
        base = modelled if name in ("height_m", "mass_kg") else given
        value = np.asarray(getattr(base, name), float)
        tangent = _zero_tangent(base)._replace(**{name: jnp.ones_like(getattr(base, name))})
        d = np.asarray(jvp(base, params, tangent, zero_p, zero_q))
        keep = ~rigid if name.startswith("floor_") else np.ones(len(peaks), bool)
        rows.append(_block(np.flatnonzero(keep), name, value, d, peaks,
                           "model" if name in ("height_m", "mass_kg") else "direct"))
    for name in spring_constants(law) + law_constants(law):
        value = float(np.asarray(getattr(params, name)))
        tp = zero_p.replace(**{name: jnp.ones_like(getattr(params, name))})
        d = np.asarray(jvp(given, params, _zero_tangent(given), tp, zero_q))
        rows.append(_block(np.arange(len(peaks)), name, np.full(len(peaks), value), d, peaks,
                           "model constant"))
    if pads is not None:
        present = np.asarray(pads.present, bool)
        no_plateau = np.asarray(pads.plateau_force_N, float) >= NO_PLATEAU_N
        for name, field in PAD_INPUTS:
            value = np.asarray(getattr(pads, field), float)
            tq = zero_q._replace(**{field: jnp.ones_like(getattr(q0, field))})
            d = np.asarray(jvp(given, params, _zero_tangent(given), zero_p, tq))
            keep = present & ~(no_plateau & (field == "plateau_force_N"))
            rows.append(_block(np.flatnonzero(keep), name, value, d, peaks, "direct"))
    table = pd.concat(rows, ignore_index=True)
    at = table.row.to_numpy() - 1
    # the peak the derivatives are of (elasticity = d_peak * value / peak)
    table.insert(table.columns.get_loc("d_peak"), "peak_force_N", peaks[at])
    # the model the derivatives are of, as predict records it, and the pad
    if "protector" in predicted:
        table["protector"] = predicted["protector"].to_numpy(object)[at]
    for column in ("parameter_set", "spring_law", "contact"):
        table[column] = predicted[column].to_numpy(object)[table.row.to_numpy() - 1]
    table["warnings"] = predicted.warnings.to_numpy(object)[table.row.to_numpy() - 1]
    # the user's label columns (an id, a study), beside the row they name
    labels = [col for col in _frame.PASSTHROUGH if col in frame.columns]
    for i, col in enumerate(labels):
        table.insert(1 + i, col, frame[col].to_numpy(object)[table.row.to_numpy() - 1])
    return table


def _zero_tangent(tree):
    """Zero tangents; integer and boolean leaves take float0, as JAX requires."""
    return jax.tree.map(lambda b: jnp.zeros_like(b) if jnp.issubdtype(b.dtype, jnp.floating)
                        else np.zeros(b.shape, jax.dtypes.float0), tree)


def _block(index, name, value, d, peak, through):
    """The table's rows of one quantity: the subjects at `index` (0-based;
    `row` counts from 1), value, d_peak and the elasticity d value / peak
    (NaN where the peak is 0)."""
    value, d, peak = (np.asarray(x, float)[index] for x in (value, d, peak))
    with np.errstate(divide="ignore", invalid="ignore"):
        elasticity = np.where(peak != 0, d * value / np.where(peak != 0, peak, 1.0), np.nan)
    return pd.DataFrame({"row": index + 1, "quantity": name, "value": value, "d_peak": d,
                         "elasticity": elasticity, "through": through})
