"""matplotlib figures. Each function draws on a new figure and returns it."""

import textwrap

import matplotlib.ticker
import matplotlib.pyplot as plt
import numpy as np

# A title longer than this many characters is wrapped onto further lines (the
# figures are 6.4 in wide; a longer line would run off the figure's edge).
TITLE_WIDTH = 64


def _title(ax, text, width=TITLE_WIDTH):
    ax.set_title("\n".join(textwrap.wrap(text, width)) if text else text)


# A force-time figure's time axis ends this much past the last force of any of
# its curves (the curves run to the longest row's end time; a row's force is 0
# once it has left the floor).
TIME_MARGIN = 1.15
# A curve's force counts as on above this share of its largest.
LOADED_SHARE = 1e-3


def force_time(curves, *, title="Hip force in a sideways fall", displacements=None):
    """curves: list of (label, time_s, force_N), or (label, time_s, force_N,
    (time_to_peak_s, peak_N)) to mark a peak found elsewhere (predict's, from
    its own step, which the sampled curve may step over). The peak of each
    (else the curve's largest force) is marked, and its value and time are in
    the legend (labels beside close peaks would overlap). The time axis ends
    TIME_MARGIN past the last force of any curve (above LOADED_SHARE of its
    largest).

    displacements: for each curve, a dict of what else to draw below the
    force, in m: "tissue" (the compression over the trochanter), "pad" (the
    protector's compression), "floor" (the floor's deflection), drawn while
    the curve's force is on; a quantity that is 0 for every curve is left
    out."""
    panels = 1 if displacements is None else 2
    fig, axes = plt.subplots(panels, 1, figsize=(6.4, 4.2 if panels == 1 else 6.6),
                             sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2][:panels]})
    ax = axes[0, 0]
    last, end, colours, loaded = 0.0, 0.0, [], []
    for label, t, f, *peak in curves:
        t, f = np.asarray(t), np.asarray(f)
        end = max(end, float(t.max(initial=0.0)))
        # on: above a thousandth of the curve's largest force (a padded row's
        # force from the body's motion leaves round-off once it has unloaded)
        on = f > LOADED_SHARE * f.max(initial=0.0)
        off = float(t[on].max()) if np.any(on) else 0.0
        loaded.append(t <= off)
        last = max(last, off)
        if peak:
            t_peak, f_peak = (float(x) for x in peak[0])
        else:
            i = int(np.argmax(f))
            t_peak, f_peak = float(t[i]), float(f[i])
        (line,) = ax.plot(1e3 * t, f, label=f"{label}: {f_peak:.0f} N at {1e3 * t_peak:.1f} ms")
        ax.plot(1e3 * t_peak, f_peak, "o", color=line.get_color())
        colours.append(line.get_color())
    ax.set_ylabel("hip force (N)")
    _title(ax, title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if displacements is not None:
        low = axes[1, 0]
        styles = {"tissue": ("-", "tissue compression"), "pad": ("--", "pad compression"),
                  "floor": (":", "floor deflection")}
        for key, (style, name) in styles.items():
            drawn = [(t, np.asarray(d[key]), colour, on)
                     for (_, t, *_), d, colour, on in zip(curves, displacements, colours, loaded)
                     if key in d and np.any(np.asarray(d[key]) != 0)]
            for t, x, colour, on in drawn:
                # while the hip is loaded: after that the "compression" is the
                # gap of a body moving away
                low.plot(1e3 * np.asarray(t)[on], 1e3 * x[on], style, color=colour, lw=1.2)
            if drawn:
                low.plot([], [], style, color="0.3", label=name)
        low.set_ylabel("displacement while loaded (mm)")
        low.grid(alpha=0.3)
        low.legend(fontsize=8)
    if last > 0:
        ax.set_xlim(0.0, 1e3 * min(end, TIME_MARGIN * last))
    axes[-1, 0].set_xlabel("time from first contact (ms)")
    fig.tight_layout()
    return fig


def parity(measured, predicted, *, labels=None, band=0.2, title="Predicted vs measured peak"):
    """measured: (n,) or (n, 2) ranges [low, high]; predicted: dict name -> (n,)."""
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    m = np.asarray(measured, float)
    centre = m if m.ndim == 1 else m.mean(axis=1)
    err = None if m.ndim == 1 else np.abs(m - centre[:, None]).T
    hi = max(np.nanmax(m), max(np.nanmax(v) for v in predicted.values())) * 1.1
    xs = np.array([0, hi])
    ax.plot(xs, xs, "k-", lw=1, label="identity")
    ax.fill_between(xs, (1 - band) * xs, (1 + band) * xs, color="0.85",
                    label=f"±{100 * band:.0f} %")
    for (name, values), marker in zip(predicted.items(), "os^D"):
        ax.errorbar(centre, values, xerr=err, fmt=marker, label=name, capsize=2, alpha=0.85)
    if labels is not None:
        first = next(iter(predicted.values()))
        for x, y, text in zip(centre, first, labels):
            ax.annotate(text, (x, y), textcoords="offset points", xytext=(4, -10), fontsize=7)
    ax.set_xlim(0, hi)
    ax.set_ylim(0, hi)
    ax.set_xlabel("measured peak hip force (N)")
    ax.set_ylabel("predicted peak hip force (N)")
    _title(ax, title)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def fit_errors(residuals, *, band=0.2, title="Fitted against measured, per target"):
    """The residuals of a fit whose targets have different units (columns
    target_id, quantity, error, error_unit as `hipjax fit --method map|nuts`
    writes them): relative errors in % on one panel (with a +-band), absolute
    errors (attenuations, in percentage points) on another, one row per
    target, grouped by quantity."""
    r = residuals.reset_index(drop=True)
    relative = (r["error_unit"] == "relative").to_numpy()
    # (rows, axis label, scale to the axis unit, band shown)
    panels = [(relative, "relative error (%)", 100.0, True),
              (~relative, "absolute error (percentage points)", 1.0, False)]
    panels = [p for p in panels if p[0].any()]
    heights = [max(int(p[0].sum()), 2) for p in panels]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8.0, 1.4 + 0.22 * sum(heights)),
                             gridspec_kw={"height_ratios": heights}, squeeze=False)
    for ax, (mask, label, scale, banded) in zip(axes[:, 0], panels):
        part = r[mask].sort_values(["quantity", "target_id"], kind="stable")
        y = np.arange(len(part))
        if banded:
            ax.axvspan(-100 * band, 100 * band, color="0.88", label=f"±{100 * band:.0f} %")
        ax.axvline(0.0, color="k", lw=1)
        for (quantity, rows), marker in zip(part.groupby("quantity", sort=False),
                                            "osD^v<>p"):
            at = y[np.isin(part.index, rows.index)]
            ax.plot(scale * rows["error"].to_numpy(float), at, marker, ls="none",
                    label=quantity.replace("_", " "))
        ax.set_yticks(y, part["target_id"].astype(str), fontsize=7)
        ax.set_ylim(len(part) - 0.5, -0.5)  # the first row on top, half a row clear of the frame
        ax.set_xlabel(label)
        ax.grid(alpha=0.3, axis="x")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    _title(axes[0, 0], title)
    fig.tight_layout()
    return fig


def attenuation_bars(floors, series, ranges=None, *, title="Force attenuation vs rigid floor"):
    """series: dict name -> (n_floors,) in %; ranges: (n_floors, 2) in %."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    x = np.arange(len(floors))
    width = 0.8 / (len(series) + (ranges is not None))
    k = 0
    if ranges is not None:
        r = np.asarray(ranges, float)
        ax.bar(x, r[:, 1] - r[:, 0], width, bottom=r[:, 0], color="0.7",
               label="experiment range (Laing 2006)")
        k = 1
    for j, (name, values) in enumerate(series.items()):
        ax.bar(x + (j + k) * width, values, width, label=name)
    ax.set_xticks(x + width * (len(series) + k - 1) / 2, floors)
    ax.set_ylabel("attenuation of peak force (%)")
    _title(ax, title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def risk_by_bmi(out, *, bins=8, title="Fracture probability by BMI"):
    """out: predict's output (bmi_kg_per_m2, fracture_probability, floor,
    protector). One line per (floor, protector): the mean probability in each
    BMI bin (equal counts), with the rows behind it as faint points."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    edges = np.quantile(out.bmi_kg_per_m2, np.linspace(0, 1, bins + 1))
    for (floor, pad), g in out.groupby(["floor", "protector"], sort=False):
        label = floor if pad == "none" else f"{floor}, {pad}"
        which = np.clip(np.searchsorted(edges, g.bmi_kg_per_m2, side="right") - 1, 0, bins - 1)
        mid = [g.bmi_kg_per_m2[which == b].mean() for b in range(bins) if np.any(which == b)]
        mean = [g.fracture_probability[which == b].mean() for b in range(bins)
                if np.any(which == b)]
        (line,) = ax.plot(mid, mean, "-o", label=label, ms=3)
        ax.plot(g.bmi_kg_per_m2, g.fracture_probability, ".", color=line.get_color(),
                alpha=0.15, ms=2)
    ax.set_xlabel("BMI (kg/m$^2$)")
    ax.set_ylabel("fracture probability P(strength < peak)")
    _title(ax, title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def design_map(result, *, title="Protector design: expected fracture probability"):
    """The objective on protector_design's grid, with the grid's best point and
    the gradient optimum; the grid's points (ticks at their values), and
    hatched where the pad bottoms out for some subject (a number the design
    does not offer: its objective is not a pad's)."""
    g = result["grid"]
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    t_mm, k = 1e3 * np.asarray(g["thickness_m"]), 1e-3 * np.asarray(g["stiffness_N_per_m"])
    cs = ax.contourf(k, t_mm, g["objective"], levels=14, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="expected fracture probability")
    kk, tt = np.meshgrid(k, t_mm)
    ax.plot(kk.ravel(), tt.ravel(), ".", color="white", ms=3, alpha=0.7, zorder=3)
    worn = np.asarray(g.get("bottomed_out_fraction", np.zeros_like(g["objective"])), float)
    if np.any(worn > 0):
        ax.contourf(k, t_mm, (worn > 0).astype(float), levels=[0.5, 1.5], colors="none",
                    hatches=["xx"], zorder=2)
        ax.fill([], [], facecolor="none", hatch="xx", edgecolor="black",
                label="the pad bottoms out (some subject)")
    best = result["grid_best"]
    # A hollow square larger than the star, so that both show where they
    # coincide: white edged in black, seen on the map and on the white margin.
    at = (1e-3 * best["stiffness_N_per_m"], 1e3 * best["thickness_m"])
    ax.plot(*at, "s", mfc="none", mec="black", mew=4, ms=16, clip_on=False, zorder=5)
    ax.plot(*at, "s", mfc="none", mec="white", mew=2, ms=16, clip_on=False, zorder=5)
    ax.plot([], [], "s", mfc="none", mec="white", mew=2, ms=10,
            label=f"grid best ({best['objective']:.4f})")
    ax.plot(1e-3 * result["stiffness_N_per_m"], 1e3 * result["thickness_m"], "*", color="red",
            ms=12, label=f"gradient optimum ({result['objective']:.4f})", clip_on=False,
            zorder=4)
    if "unprotected" in result:
        ax.plot([], [], " ", label=f"without a pad: {result['unprotected']:.4f}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    # A margin around the grid, so that a marker on a bound is drawn whole.
    ax.set_xlim(k.min() / 1.1, k.max() * 1.1)
    ax.set_ylim(t_mm.min() / 1.06, t_mm.max() * 1.06)
    # ticks at the grid's own values, the bounds among them
    plain = matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:.3g}" if v < 1e3 else f"{v:,.0f}")
    for axis, values in ((ax.xaxis, k), (ax.yaxis, t_mm)):
        axis.set_major_locator(matplotlib.ticker.FixedLocator(values))
        axis.set_major_formatter(plain)
        axis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax.set_xlabel("pad initial stiffness (kN/m)")
    ax.set_ylabel("pad thickness (mm)")
    _title(ax, title)
    # below the map, so that it hides no cell; a grey box, so that the white
    # square shows in it
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3,
              facecolor="0.75", framealpha=0.9)
    fig.tight_layout()
    return fig


# The picture formats a --plot may name (matplotlib's, by the file's suffix).
FORMATS = ("png", "pdf", "svg", "jpg", "jpeg")


def check_format(path):
    """InputError before any work if `path` names no picture format."""
    from pathlib import Path

    from hipjax.errors import InputError

    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        raise InputError(f"a plot is written as one of {list(FORMATS)} (by the file's "
                         f"suffix), not '{suffix or 'no suffix'}'", source=path)
    return suffix


def save(fig, path):
    """Write the figure atomically (never half a file) with the user's umask."""
    from hipjax import io

    kind = check_format(path)
    try:
        io.write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=120, format=kind))
    finally:
        plt.close(fig)


def tornado(quantities, elasticities, *, title="Elasticity of the peak force"):
    """Horizontal bars of d ln F / d ln p, largest magnitude on top."""
    order = np.argsort(np.abs(elasticities))
    fig, ax = plt.subplots(figsize=(6.4, 0.35 * len(order) + 1.2))
    colors = ["tab:red" if e > 0 else "tab:blue" for e in np.asarray(elasticities)[order]]
    ax.barh(np.asarray(quantities)[order], np.asarray(elasticities)[order], color=colors)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("elasticity d ln F / d ln p (% change of peak per % change)")
    # the long labels push the axes to the right: a narrower title
    _title(ax, title, width=TITLE_WIDTH * 2 // 3)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return fig


def sobol_bars(table, *, title="Sobol indices of the peak force"):
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    x = np.arange(len(table))
    for offset, key, label in ((-0.2, "S1", "first order"), (0.2, "ST", "total")):
        err = np.vstack([table[key] - table[f"{key}_low"], table[f"{key}_high"] - table[key]])
        ax.bar(x + offset, table[key], 0.4, yerr=np.maximum(err, 0), capsize=3, label=label)
    ax.set_xticks(x, table["input"], rotation=30, ha="right")
    ax.set_ylabel("Sobol index (error bars: 95 % bootstrap\ninterval over the base samples)")
    _title(ax, title)
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def violins(peaks, *, threshold_N=None, title="Peak hip force by floor"):
    """peaks: dict floor -> array of peak forces (N)."""
    names = list(peaks)
    # wider for many groups, and the labels slanted where they would overlap
    # ("semisoft, Safehip Classic" beside its neighbours)
    fig, ax = plt.subplots(figsize=(max(6.4, 0.9 * len(names)), 4.2))
    ax.violinplot([peaks[n] for n in names], showmedians=True)
    long = sum(len(str(n)) for n in names) > 60
    ax.set_xticks(np.arange(1, len(names) + 1), names, rotation=30 if long else 0,
                  ha="right" if long else "center")
    if threshold_N is not None:
        ax.axhline(threshold_N, color="tab:red", ls="--", label=f"{threshold_N:g} N")
        ax.legend()
    ax.set_ylabel("peak hip force (N)")
    ax.text(0.01, 0.01, "bars: median, smallest and largest", transform=ax.transAxes,
            fontsize=7, color="0.3", va="bottom")
    _title(ax, title)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def history(values, *, ylabel="loss", title="Optimiser progress", reference=None):
    """An optimiser's objective by step; reference: (label, value), a
    horizontal line to read the objective against (a rigid floor's peak)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ax.plot(np.arange(1, len(values) + 1), values, label=ylabel.split(" (")[0])
    if reference is not None:
        ax.axhline(reference[1], color="0.4", ls="--", label=reference[0])
        ax.legend(fontsize=8)
    ax.set_xlabel("step")
    ax.set_ylabel(ylabel)
    _title(ax, title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
