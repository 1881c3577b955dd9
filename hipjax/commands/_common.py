"""The conventions every `hipjax` command keeps, in one place.

- Every numeric flag is a `number(...)`: finite, in its stated range (the
  range in the error and in --help), so that a bad flag is refused by
  argparse, naming the flag, before anything runs (exit 2).
- One unit per quantity, in the flag's name and across commands (lengths in
  m, masses in kg, forces in N, stiffnesses in N/m), as the CSV columns.
- A cohort's size is --subjects everywhere (sobol's base sample,
  --base-samples, is not a cohort).
- A printed table can be printed as JSON instead (--json).
- Warnings print one way ("warning: ..." on stderr), every written file is
  announced ("wrote ..." on stderr).
"""

import argparse
import contextlib
import json
import math
import sys
import warnings

from hipjax.errors import InputError


class Help(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown in --help (once: help texts do not repeat them),
    examples kept as written."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is None or action.default is False or \
                action.default is argparse.SUPPRESS or "%(default)" in text:
            return text
        return text + " (default: %(default)s)"


def examples(*lines):
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)


def make_parser(sub, name, help, *example_lines):
    """A subcommand's parser in hipjax's style (with --debug)."""
    p = sub.add_parser(name, help=help, description=help, formatter_class=Help,
                       epilog=examples(*example_lines))
    p.add_argument("--debug", action="store_true",
                   help="on an unexpected error, print the full traceback")
    return p


def flag(name):
    return "--" + name.replace("_", "-")


def number(lo=None, hi=None, *, lo_open=False, hi_open=False, integer=False):
    """An argparse type: a finite number (a whole one with integer) in
    [lo, hi] (open where said); argparse names the flag in the error."""
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"'{text}' is not a finite number")
        if integer:
            if value != int(value):
                raise argparse.ArgumentTypeError(f"'{text}' is not a whole number")
            value = int(value)
        below = lo is not None and (value <= lo if lo_open else value < lo)
        above = hi is not None and (value >= hi if hi_open else value > hi)
        if below or above:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            raise argparse.ArgumentTypeError(
                f"{text} is outside {left}{'-inf' if lo is None else f'{lo:g}'}, "
                f"{'inf' if hi is None else f'{hi:g}'}{right}")
        return value
    parse.__name__ = "integer" if integer else "number"
    return parse


def ordered(args, low, high):
    """InputError naming both flags unless --low < --high."""
    a, b = getattr(args, low), getattr(args, high)
    if a is not None and b is not None and not a < b:
        raise InputError(f"{flag(low)} {a:g} must be below {flag(high)} {b:g}")


def add_law_flags(p):
    """--spring-law and --contact: the tissue model a command runs with."""
    from hipjax import options

    p.add_argument("--spring-law", default=None, choices=options.values(options.SpringLaw),
                   type=str.lower, help="the tissue's spring law (docs/model.md; default: the "
                   "parameter set's own, nested for lau2022)")
    p.add_argument("--contact", default=None, choices=options.values(options.Contact),
                   type=str.lower, help="the tissue's damping law (default: the parameter "
                   "set's own, kelvin_voigt for lau2022)")


def law_options(args):
    return dict(spring_law=args.spring_law, contact=args.contact)


# The largest cohort a command builds in memory (the cohort table, the inputs
# and the results of every floor and protector: about 2 KB a subject).
MAX_SUBJECTS = 5_000_000


def add_subjects(p, default, what="cohort size of the default cohort (without --input)"):
    p.add_argument("--subjects", type=number(1, MAX_SUBJECTS, integer=True), default=default,
                   help=what)


@contextlib.contextmanager
def printed_warnings():
    """Python warnings raised inside, printed as `warning: ...` (once each)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    seen = set()
    for w in caught:
        text = str(w.message)
        if text not in seen:
            seen.add(text)
            warn(text)


def warn(text):
    print(f"warning: {text}", file=sys.stderr)


def print_table(frame, args, text=None):
    """The table as JSON records with --json, else as text."""
    if getattr(args, "json", False):
        print(frame.to_json(orient="records", indent=1))
    else:
        print(text if text is not None else frame.to_string(index=False))


def write_csv(frame, path, what=None):
    from hipjax import io

    io.write_csv(frame, path)
    io.announce(path, what)


def write_json(obj, path):
    from hipjax import io

    io.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n", path)
    io.announce(path)


def save_plot(fig, path):
    from hipjax import io, plots

    plots.save(fig, path)
    io.announce(path)


def read_input(path):
    from hipjax import io

    return io.read_table(path)


def pad_flags():
    """(flag field, protector field, help) of a custom pad, in SI units, at
    the ranges of the pad's law (hipjax.protector.RANGES)."""
    from hipjax import protector

    text = {"thickness_m": "pad thickness (m)",
            "stiffness_N_per_m": "initial pad stiffness (N/m)",
            "plateau_force_N": "collapse plateau force (N; none if not given)",
            "densification_strain": "crush depth / thickness",
            "damping_N_s_per_m": "pad damping (N s/m)",
            "mass_kg": "pad mass (kg)",
            "load_share": "share of the force diverted past the trochanter while the pad is "
                          "uncrushed (0-0.95)"}
    return [(f"pad_{name}", name, text[name]) for name in protector.RANGES]


def add_pad_flags(p, what="a custom pad"):
    from hipjax import protector

    for dest, field, text in pad_flags():
        lo, hi, open_lo = protector.RANGES[field]
        p.add_argument(flag(dest), dest=dest, type=number(lo, hi, lo_open=open_lo),
                       help=f"{what}: {text}")


def custom_pad(args):
    """{protector field: value} of the pad flags given, or None; a custom pad
    needs its thickness and stiffness."""
    fields = {field: getattr(args, dest) for dest, field, _ in pad_flags()
              if getattr(args, dest) is not None}
    if not fields:
        return None
    if "thickness_m" not in fields or "stiffness_N_per_m" not in fields:
        raise InputError("a custom pad needs --pad-thickness-m and --pad-stiffness-N-per-m")
    return fields


def cohort_input(args, replaced=("floor",), what="cohort"):
    """The --input CSV of a study command, or None: its columns that the
    command sets itself (its floors, protectors) are dropped with a warning."""
    if not getattr(args, "input", None):
        return None
    frame = read_input(args.input)
    drop = [col for col in frame.columns if str(col).startswith(tuple(replaced))]
    if drop:
        warn(f"{args.input}: the {what}'s columns {drop} are set by this command and "
             "are replaced")
    return frame.drop(columns=drop)
