"""The data jobs: each writes results into data/ with their provenance, all
run through one entry point,

    python -m fitting.jobs JOB [options]      (python -m fitting.jobs --help lists them)

recover     Job 1: the paper's damping, recovered from Table 3 (fitting.jobs.recover)
calibrate   Job 2: least-squares refit to the experiments (fitting.jobs.calibrate)
targets     data/calibration_targets.csv from the tables (fitting.targets)
bayes       the first Bayesian calibration, hipjax-bayes (fitting.jobs.calibrate_bayes)
compare     the model comparison; ships hipjax-calibrated (fitting.jobs.compare)
protectors  data/protector_models.csv, the pads fitted to their rig tests (fitting.protectors)
columns     the measurements file's columns as a markdown table (fitting.experiments)

The library (fitting.bayes, fitting.problem, ...) is beside this package and
the command line (`hipjax fit`) in fitting.cli; a job imports both, neither
imports a job.
"""

import importlib

JOBS = {"recover": "fitting.jobs.recover", "calibrate": "fitting.jobs.calibrate",
        "targets": "fitting.targets", "bayes": "fitting.jobs.calibrate_bayes",
        "compare": "fitting.jobs.compare", "protectors": "fitting.protectors",
        "columns": "fitting.experiments"}


def main(argv=None):
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in JOBS:
        print(f"python -m fitting.jobs: unknown job {name!r}; the jobs: {', '.join(JOBS)}",
              file=sys.stderr)
        return 2
    return importlib.import_module(JOBS[name]).main(rest) or 0
