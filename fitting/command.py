"""`hipjax fit`, the calibration's command: registered with hipjax's command
line through the `hipjax.commands` entry point (pyproject.toml), so that the
command line sits above both packages and hipjax never imports fitting.

Only argparse here: the fit itself (fitting.cli_fit, which loads JAX and the
calibration) is imported when the command runs.
"""


def add_command(sub, make_parser, sets):
    """Add `fit` to hipjax's subcommands. make_parser(sub, name, help,
    *examples) makes a subparser in hipjax's style; sets: the help text of a
    parameter set."""
    f = make_parser(sub, "fit", "calibrate parameters to measured peak forces",
                    "hipjax fit --input cases.csv --fit damping --output fit.json",
                    "hipjax fit --input cases.csv --fit stiffness --fit damping --loss huber",
                    "hipjax fit --method nuts --input data/calibration_targets.csv "
                    "--output posterior.json")
    f.add_argument("--input", "--cases", dest="cases", required=True,
                   help="CSV: predict's columns plus target_peak_N (N) for --method lsq; "
                        "a calibration-targets file (data/calibration_targets.csv's "
                        "columns) for map and nuts")
    f.add_argument("--method", default="lsq", choices=["lsq", "map", "nuts"],
                   help="lsq: least squares of the --fit parameters to target peaks "
                        "(default); map: the posterior mode of the hierarchical model "
                        "(fitting.bayes); nuts: its posterior by NUTS (numpyro)")
    f.add_argument("--fit", action="append", default=None,
                   help="lsq only: stiffness, damping, thickness or a parameter name "
                        "(repeatable, required)")
    f.add_argument("--chains", type=int, default=4, help="nuts: chains (default 4)")
    f.add_argument("--draws", type=int, default=1000,
                   help="nuts: draws per chain after warm-up (default 1000)")
    f.add_argument("--warmup", type=int, default=300, help="nuts: warm-up steps (default 300)")
    f.add_argument("--workers", type=int, default=1,
                   help="nuts: processes the chains are split over (default 1; 2 on a 2-core "
                        "CPU samples about 1.4x faster, with the same draws)")
    f.add_argument("--target-column", default="target_peak_N",
                   help="column of measured peak forces (N)")
    f.add_argument("--output", help="JSON file to write")
    f.add_argument("--plot", help="PNG parity plot of fitted against target peaks")
    f.add_argument("--parameter-set", default=None, help=sets + " to start from")
    f.add_argument("--loss", default="relative", choices=["relative", "log", "huber"],
                   help="residual: relative error, log error, or Huber of the relative error")
    f.add_argument("--bmi-classes", default=None,
                   help="damping class scheme: who4, who3 or sex (default: the set's)")
    f.add_argument("--starts", type=int, default=4, help="multistart count")
    f.set_defaults(func=run)


def run(args):
    from fitting import cli_fit

    return cli_fit.run(args)
