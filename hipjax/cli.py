"""The `hipjax` command: predict, reproduce, fit, sensitivity, sobol, population,
floor-design, rig, protector-design.

One module per subcommand in hipjax.commands, its parser and its handler side
by side; their shared conventions in hipjax.commands._common. Before JAX
starts (hence the lazy imports) the simulation commands ask XLA for one CPU
device per core (`population --devices N` for N). `fit` comes from the
calibration package `fitting` through the `hipjax.commands` entry point
(fitting.cli.command): hipjax never imports fitting by name.
"""

import argparse
import os
import sys

from hipjax.commands import _common as c
from hipjax.commands import (floor_design, population, predict, protector_design,
                             reproduce, rig, sensitivity, sobol)

# In the order `hipjax --help` lists them; plugins (fit) after reproduce.
BUILT_IN = (predict, reproduce, sensitivity, sobol, population, floor_design, rig,
            protector_design)
COMMANDS_GROUP = "hipjax.commands"
# Commands that simulate: one CPU device per core, asked for before JAX starts.
SIMULATING = ("predict", "reproduce", "sensitivity", "sobol", "floor-design", "rig",
              "protector-design")


def _version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hipjax")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _add_plugins(sub, sets):
    """Subcommands that other installed packages register under the
    `hipjax.commands` entry point (fitting's `fit`): each entry is a function
    f(subparsers, make_parser, sets_help). One that fails to load is reported
    and left out; the other commands still run."""
    from importlib.metadata import entry_points

    for entry in sorted(entry_points(group=COMMANDS_GROUP), key=lambda e: e.name):
        try:
            entry.load()(sub, c.make_parser, sets)
        except Exception as e:  # noqa: BLE001  (a broken plugin must not take the CLI down)
            print(f"hipjax: command '{entry.name}' ({entry.value}) did not load: {e}",
                  file=sys.stderr)


def build_parser():
    ap = argparse.ArgumentParser(prog="hipjax", description="Hip impact force in a sideways "
                                 "fall (Lau et al. 2022), differentiable, in JAX.",
                                 formatter_class=c.Help, allow_abbrev=False,
                                 epilog=c.examples("hipjax predict --help",
                                                   "hipjax reproduce --output reproduce_out"))
    ap.add_argument("--version", action="version", version=f"hipjax {_version()}")
    sub = ap.add_subparsers(dest="command", required=True)
    sets = "a parameter set name (data/parameters.csv) or a `hipjax fit` result .json"
    for command in BUILT_IN[:2]:
        command.add(sub, sets)
    _add_plugins(sub, sets)
    for command in BUILT_IN[2:]:
        command.add(sub, sets)
    return ap


# JAX's persistent compilation cache for the commands: a command compiles its
# kernels again in every new process (a one-subject predict: 2.3 s, 1.6 s with
# them read back; with --uncertainty 3.0 s and 2.0 s, on the 2-core AMD host).
# The cache is XLA's own output for the same program and options, keyed by
# them and by the jax version; every command of the README run once left 6.4 MB
# in it (464 programs), and deleting the folder is always safe.
# HIPJAX_CACHE_DIR moves it ("off" turns it off); a JAX_COMPILATION_CACHE_DIR
# already set is used as it is. (JAX's own size limit,
# jax_compilation_cache_max_size, would need the filelock package.)
CACHE_ENV = "HIPJAX_CACHE_DIR"


def cache_dir():
    """The folder the commands keep JAX's compiled programs in, or None
    (turned off, or not writable)."""
    setting = os.environ.get(CACHE_ENV)
    if setting is not None and setting.strip().lower() in ("", "0", "off", "none", "false"):
        return None
    if setting:
        path = setting
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"),
                                                                 ".cache")
        path = os.path.join(base, "hipjax", "jax")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None


def _compilation_cache():
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # the user's own (or the test suite's)
    path = cache_dir()
    if path is None:
        return
    import jax

    # this process, and (through the environment) the sampler workers it spawns
    for name, value in (("jax_compilation_cache_dir", path),
                        ("jax_persistent_cache_min_compile_time_secs", 0.0)):
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)


def main(argv=None):
    # Files, not windows: the command draws with Agg unless the user chose a backend.
    os.environ.setdefault("MPLBACKEND", "Agg")
    args = build_parser().parse_args(argv)
    _compilation_cache()
    try:
        _check_outputs(args)
        _check_parameter_set(args)
        if hasattr(args, "before_jax"):
            args.before_jax(args)
        elif args.command in SIMULATING:
            from hipjax import devices

            devices.use_all_cores()
        return args.func(args)
    except ValueError as err:  # InputError (a bad row or column) and BudgetError are
        print(f"hipjax: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`hipjax predict --json | head`): not an error of ours.
        # Point stdout at devnull so that the interpreter's final flush is silent.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print("hipjax: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001  (no traceback reaches a user unasked)
        if getattr(args, "debug", False):
            raise
        given = getattr(args, "input", None) or getattr(args, "cases", None)
        where = f" on {given}" if given else ""
        print(f"hipjax {args.command}: unexpected error{where}: {type(err).__name__}: {err}. "
              "This is a bug in hipjax or an input it should have refused; rerun with "
              "--debug for the full traceback, and please report it.", file=sys.stderr)
        return 1


def _check_parameter_set(args):
    """--parameter-set names a set of data/parameters.csv or a fit result .json
    (that file is read, and checked, by the command)."""
    name = getattr(args, "parameter_set", None)
    if name is None or str(name).lower().endswith(".json"):
        return
    from hipjax import params

    known = {n.lower(): n for n in params.available()}
    if name.lower() in known:
        args.parameter_set = known[name.lower()]  # names are case-insensitive, as floors'
        return
    raise c.InputError(f"--parameter-set: unknown parameter set '{name}'; available: "
                       f"{', '.join(known.values())}, or a `hipjax fit` result .json")


# What each command's --output holds (its path must end so).
OUTPUT_FORMAT = {"predict": "csv", "population": "csv", "rig": "csv", "sensitivity": "csv",
                 "sobol": "csv", "floor-design": "json", "protector-design": "json",
                 "fit": "json"}


# The files a command writes beside its --output (hipjax.io.beside).
BESIDE = {"fit": (".residuals.csv", ".parity.png", ".posterior.nc", ".trace.png",
                  ".pair.png")}


def _check_outputs(args):
    """Every output path is checked before the run, not after it: writable
    (nothing created yet), a known picture format for plots, never one of
    the inputs."""
    from hipjax import io, plots

    # (fit's --input is stored as `cases`)
    inputs = [("--input", getattr(args, name)) for name in ("input", "cases")
              if getattr(args, name, None)]
    if str(getattr(args, "parameter_set", None) or "").lower().endswith(".json"):
        inputs.append(("--parameter-set", args.parameter_set))
    outputs = []
    for name in ("output", "curves", "plot", "risk_plot", "out", "template"):
        path = getattr(args, name, None)
        if path is not None and not str(path).strip():
            # (an unset shell variable: `--output "$OUT"` would write nothing, or
            # for reproduce's folder, the current one)
            shown = "--output" if name == "out" else c.flag(name)
            raise c.InputError(f"{shown}: an empty path; give a file name (or leave "
                               f"{shown} out)")
    for name in ("output", "curves", "plot", "risk_plot"):
        path = getattr(args, name, None)
        if not path:
            continue
        io.check_writable(path)
        if name not in ("output", "curves"):
            plots.check_format(path)
        for flag, given in inputs:
            if io.same_file(path, given):
                raise c.InputError(f"{c.flag(name)} {path} is the input file ({flag}): "
                                   "write the output elsewhere")
        for flag, given in outputs:
            if io.same_file(path, given):
                raise c.InputError(f"{c.flag(name)} {path} is {flag}'s file too: give each "
                                   "output its own")
        kind = "csv" if name == "curves" else OUTPUT_FORMAT.get(args.command)
        if name in ("output", "curves") and kind and not str(path).lower().endswith("." + kind):
            raise c.InputError(f"{c.flag(name)} {path}: hipjax {args.command} writes "
                               f"{kind.upper()} there; give a path ending in .{kind}")
        outputs.append((c.flag(name), path))
    # the files `hipjax fit` writes beside its --output
    for suffix in BESIDE.get(args.command, ()) if getattr(args, "output", None) else ():
        path = io.beside(args.output, suffix)
        for flag, given in inputs:
            if io.same_file(path, given):
                raise c.InputError(f"--output {args.output} would write {path} beside it, "
                                   f"which is the input file ({flag}): write the output "
                                   "elsewhere")
    if getattr(args, "out", None):
        io.check_writable(os.path.join(args.out, "report.md"))


if __name__ == "__main__":
    sys.exit(main())
