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
import textwrap
import warnings

from hipjax.errors import InputError


class Help(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown in --help (once: help texts do not repeat them),
    examples kept as written."""

    def _get_help_string(self, action):
        text = action.help or ""
        valid = getattr(action.type, "valid", None)
        if valid:
            text += f"; valid {valid}"
        if action.default is None or action.default is False or \
                action.default is argparse.SUPPRESS or "%(default)" in text:
            return text
        return text + " (default: %(default)s)"


# The exit status of a design command whose result is not a design to take (no
# design in the bounds keeps the floor's deflection limit; the pad bottoms out):
# the closest design found is still printed and written, so a script that reads
# the file must also read the status (or the file's `feasible`).
INFEASIBLE_EXIT = 3


def design_exit_status(parser, what):
    parser.epilog += "\n\n" + textwrap.fill(
        f"exit status: 0 for a design; {INFEASIBLE_EXIT} when {what} (the closest design "
        "found is still printed and written, with feasible: false); 2 for a refused input, "
        "1 for an unexpected error", width=79)


def examples(*lines):
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)


def make_parser(sub, name, help, *example_lines):
    """A subcommand's parser in hipjax's style (with --debug). Flags are
    matched whole: an abbreviation (argparse's default) would let `--n 10`
    mean `--num-processes 10`."""
    p = sub.add_parser(name, help=help, description=help, formatter_class=Help,
                       epilog=examples(*example_lines), allow_abbrev=False)
    p.add_argument("--debug", action="store_true",
                   help="on an unexpected error, print the full traceback")
    return p


def flag(name):
    return "--" + name.replace("_", "-")


class _Default:
    """A flag's default marked as one (it prints and computes as its value),
    so that a command can tell a flag the user gave from one left alone."""


def default(value):
    """value marked as a default (`given` answers False for it)."""
    kind = type(value)
    marked = type(f"Default{kind.__name__.title()}", (_Default, kind), {})
    return marked(value)


def given(args, name):
    """Whether the user gave flag `name` (its value is not a marked default
    and not None)."""
    value = getattr(args, name, None)
    return value is not None and not isinstance(value, _Default)


def only_without_input(args, *names):
    """InputError naming the default cohort's flags given with --input (they
    would be ignored)."""
    if not getattr(args, "input", None):
        return
    extra = [name for name in names if given(args, name)]
    if extra:
        verb = "shapes" if len(extra) == 1 else "shape"
        raise InputError(f"{' '.join(flag(n) for n in extra)}: {verb} the default cohort "
                         "only, and --input gives the cohort (put it in the CSV's columns)")


def number(lo=None, hi=None, *, lo_open=False, hi_open=False, integer=False, column=None):
    """An argparse type: a finite number (a whole one with integer) in
    [lo, hi] (open where said); argparse names the flag in the error.
    column: the input's name, for a unit hint on a value above the range
    (hipjax.frame.unit_hint)."""
    left, right = "(" if lo_open else "[", ")" if hi_open else "]"
    valid = (f"{left}{'-inf' if lo is None else f'{lo:g}'}, "
             f"{'inf' if hi is None else f'{hi:g}'}{right}")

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
            hint = ""
            if above and column is not None:
                from hipjax.frame import unit_hint

                hint = unit_hint(column, value, hi)
            raise argparse.ArgumentTypeError(f"{text} is outside {valid}{hint}")
        return value
    parse.__name__ = "integer" if integer else "number"
    parse.valid = ("whole number in " if integer else "") + valid
    parse.bounds = (lo, hi, lo_open, hi_open)
    return parse


def ordered(args, low, high, low_flag, high_flag):
    """InputError naming both flags unless args.low < args.high."""
    a, b = getattr(args, low), getattr(args, high)
    if a is not None and b is not None and not a < b:
        raise InputError(f"{low_flag} {a:g} must be below {high_flag} {b:g}")


def floor_name(*extra):
    """An argparse type: a floor of data/floors.csv (any case), or one of
    `extra` ('all', 'custom'); argparse names the flag in the error."""
    def parse(text):
        from hipjax import data

        known = list(data.load_floors().floor)
        name = text.strip().lower()
        if name not in known and name not in extra:
            raise argparse.ArgumentTypeError(
                f"unknown floor '{text}'; floors are {', '.join(known + list(extra))}")
        return name
    parse.__name__ = "floor"
    return parse


def protector_name(*extra):
    """An argparse type: a protector of data/protector_models.csv (any case,
    returned as the catalogue spells it), or one of `extra` ('none')."""
    def parse(text):
        from hipjax import protector

        known = {k.lower(): k for k in protector.catalogue()}
        name = text.strip()
        if name.lower() in extra:
            return name.lower()
        if name.lower() not in known:
            raise argparse.ArgumentTypeError(
                f"unknown protector '{text}'; protectors are "
                f"{', '.join(list(extra) + list(known.values()))}")
        return known[name.lower()]
    parse.__name__ = "protector"
    return parse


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


def add_subjects(p, size, what="cohort size of the default cohort (without --input)"):
    p.add_argument("--subjects", type=number(1, MAX_SUBJECTS, integer=True),
                   default=default(size), help=what)


# The budget of the commands that simulate a cohort many times (floor and
# protector design: one forward-mode pass per optimiser step, and one per
# grid point): at most MAX_DESIGN_WORK subject-passes (cohort size x passes),
# about two hours on the 2-core reference machine (1,300 subject-passes a
# second measured for floor design at 20,000 subjects; docs/limits.md).
MAX_DESIGN_WORK = 10_000_000


def check_design_work(subjects, passes, what, padded=0, padded_cost=1):
    """InputError unless subjects x passes fits MAX_DESIGN_WORK, naming what
    drives it and the largest cohort that fits; `padded` of the subjects
    count `padded_cost` times each (a pass of theirs costs that many)."""
    subjects, passes, padded = int(subjects), int(passes), int(padded)
    weight = subjects + (padded_cost - 1) * padded
    work = weight * passes
    if work > MAX_DESIGN_WORK:
        counted = (f" ({padded:,} with a protector, each counted {padded_cost} times: its "
                   "pass costs that many)" if padded and padded_cost != 1 else "")
        largest = int(MAX_DESIGN_WORK // (passes * weight / subjects))
        raise InputError(
            f"{subjects:,} subjects{counted} x {passes:,} passes ({what}) = {work:.3g} "
            f"simulations of a subject, over the budget of {MAX_DESIGN_WORK:.0e} (about two "
            f"hours on a 2-core machine): the largest cohort at these passes is "
            f"{largest:,} (--subjects, or the --input CSV's rows), or "
            "take fewer --steps")


def memory_budget_bytes():
    """Half the machine's physical memory: what one command may plan to hold."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (ValueError, OSError, AttributeError):
        return 8 * 1024**3


@contextlib.contextmanager
def printed_warnings(loggers=()):
    """Python warnings raised inside, printed as `warning: ...` when raised
    (once each; a library's named: `warning: numpyro: ...`), and the
    warnings of the given loggers (names, or Logger objects: ArviZ's is not
    in logging's registry) printed the same way."""
    import logging

    seen = set()

    def say(text):
        if text not in seen:
            seen.add(text)
            warn(text)

    def show(message, category, filename, lineno, file=None, line=None):
        origin = _library(filename)
        if origin and issubclass(category, (DeprecationWarning, PendingDeprecationWarning,
                                            FutureWarning)):
            return  # a library's notice to its developers, not to hipjax's users
        say(f"{origin}: {message}" if origin else str(message))

    class Handler(logging.Handler):
        def emit(self, record):
            say(f"{record.name}: {record.getMessage()}")

    saved = []
    for name in loggers:
        log = name if isinstance(name, logging.Logger) else logging.getLogger(name)
        saved.append((log, log.handlers[:], log.propagate))
        log.handlers[:] = [Handler(logging.WARNING)]
        log.propagate = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = show
            yield
    finally:
        for log, handlers, propagate in saved:
            log.handlers[:] = handlers
            log.propagate = propagate


def _library(filename):
    """The top-level package a warning came from, unless it is hipjax's own."""
    import os

    parts = os.path.normpath(str(filename)).split(os.sep)
    below = parts[parts.index("site-packages") + 1:] if "site-packages" in parts else []
    top = below[0].removesuffix(".py") if below else ""
    return "" if top in ("hipjax", "fitting") else top


def warn(text):
    print(f"warning: {text}", file=sys.stderr)


def note(text):
    """A caveat of a result that is right as computed (not a warning)."""
    if text:
        print(f"note: {text}", file=sys.stderr)


def print_table(frame, args, text=None):
    """The table as JSON records with --json, else as text."""
    if getattr(args, "json", False):
        from hipjax import io

        print(json.dumps(io.records(frame), indent=1))
    else:
        print(text if text is not None else frame.to_string(index=False))


def write_csv(frame, path, what=None):
    from hipjax import io

    io.write_csv(frame, path)
    io.announce(path, what)


# Namespace entries that say where a command writes or how it prints, not what it ran.
_NOT_RUN = {"func", "debug", "json", "output", "plot", "risk_plot", "curves", "command",
            "before_jax", "template", "cases", "input"}


def run_record(args, input_name="input"):
    """What produced a command's result, for its JSON: hipjax's version, the
    input (a file, or the default cohort with its size and seed) and the
    value of every flag that shapes the run (a flag left empty, such as a
    set's own law, is absent)."""
    import hipjax

    given = getattr(args, input_name, None)
    skip = _NOT_RUN | ({"subjects", "seed"} if given else set())
    flags = {}
    for name, value in sorted(vars(args).items()):
        value = getattr(value, "value", value)  # an option's enum as its name
        if name not in skip and isinstance(value, (str, int, float, bool, list, tuple)):
            flags[name] = list(value) if isinstance(value, tuple) else value
    return {"hipjax_version": hipjax.__version__,
            "input": str(given) if given else "the default cohort", **flags}


def write_json(obj, path):
    from hipjax import io

    io.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n", path)
    io.announce(path)


def save_plot(fig, path, what=None):
    from hipjax import io, plots

    plots.save(fig, path)
    io.announce(path, what)


def read_input(path):
    from hipjax import io

    return io.read_table(path)


def pad_flags():
    """(flag field, protector field, help) of a custom pad, in SI units, at
    the ranges of the pad's law (hipjax.protector.RANGES)."""
    from hipjax import protector

    text = {"thickness_m": "pad thickness (m)",
            "stiffness_N_per_m": "initial pad stiffness (N/m)",
            "plateau_force_N": "collapse plateau force (N)",
            "densification_strain": "crush depth / thickness",
            "damping_N_s_per_m": "pad damping (N s/m)",
            "mass_kg": "pad mass (kg)",
            "load_share": "share of the force diverted past the trochanter while the pad is "
                          "uncrushed (0-0.95)"}
    return [(f"pad_{name}", name, text[name]) for name in protector.RANGES]


def _custom_default(field):
    """A custom pad's value where its flag is not given, as help text."""
    from hipjax import protector

    if field not in protector.CUSTOM_DEFAULTS:
        return ""
    value = protector.CUSTOM_DEFAULTS[field]
    return "none if not given" if value == protector.NO_PLATEAU_N else f"{value:g} if not given"


def add_pad_flags(p, what="a custom pad", hidden=(), defaults=True):
    """The pad flags; those of `hidden` fields are parsed (so that a command
    can refuse them with its reason) but left out of --help. defaults: say a
    custom pad's value where a flag is not given (protector.CUSTOM_DEFAULTS;
    a command that takes them from elsewhere says so in `what`)."""
    import argparse

    from hipjax import protector

    for dest, field, text in pad_flags():
        lo, hi, open_lo = protector.RANGES[field]
        default = _custom_default(field) if defaults else ""
        if default:
            text = f"{text[:-1]}; {default})" if text.endswith(")") else f"{text} ({default})"
        p.add_argument(flag(dest), dest=dest, type=number(lo, hi, lo_open=open_lo),
                       help=argparse.SUPPRESS if field in hidden else f"{what}: {text}")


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
