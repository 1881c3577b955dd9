"""python -m fitting.jobs JOB: see fitting.jobs. The guard matters: the
Bayesian jobs' multi-process sampler spawns workers that import this module."""

from fitting.jobs import main

if __name__ == "__main__":
    raise SystemExit(main())
