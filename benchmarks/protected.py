"""Protected rows against bare ones, and the laws against each other, in one run.

    python benchmarks/protected.py [--subjects 2000] [--repeats 3]

The same standing-fall cohort (population.cohort) on a rigid floor through
hipjax.predict at its defaults: without a pad, with each catalogue protector,
and under each tissue law. Medians of --repeats runs after a warm-up (compile)
run; the ratio divides each row's time by the bare nested-law row measured in
this process, so the machine's speed and load cancel to first order.
"""

import argparse

import hipjax
from hipjax import population
from run import timed  # benchmarks/, this script's folder


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    frame = population.cohort(args.subjects, seed=1).assign(floor="rigid")
    rows = [("none", "nested"), ("Safehip Soft", "nested"), ("Safehip Classic", "nested"),
            ("Hipsaver", "nested"), ("none", "bottoming"), ("none", "power"),
            ("Safehip Soft", "bottoming")]
    print(f"{args.subjects:,} standing falls on a rigid floor, hipjax.predict at defaults; "
          f"medians of {args.repeats} runs\n")
    print("| protector | tissue law | first call (s) | run (s) | ratio to bare nested |")
    print("|---|---|---|---|---|")
    base = None
    for protector, law in rows:
        _, first, run = timed(lambda: hipjax.predict(
            frame, protector=None if protector == "none" else protector, spring_law=law,
            progress=False), args.repeats)
        base = run if base is None else base
        print(f"| {protector} | {law} | {first:.2f} | {run:.3f} | {run / base:.1f} |",
              flush=True)


if __name__ == "__main__":
    main()
