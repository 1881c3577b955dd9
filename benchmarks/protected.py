"""Protected rows against bare ones, and the laws against each other, in one run.

    python benchmarks/protected.py [--subjects 2000] [--rounds 5] [--repeats 3]

The same standing-fall cohort (population.cohort) on a rigid floor through
hipjax.predict at its defaults: without a pad, with each catalogue protector,
and under each tissue law. After a warm-up (compile) run of each, every
round times each row --repeats times in a row (their median: a row's
steady state, as a user's repeated calls see it) and a row's ratio is the
median over rounds of its time divided by the bare nested-law row's in the
same round: the machine's speed, which drifts by tens of percent over a
minute on a shared machine, cancels to first order. (Timed one call each,
alternating, the bare row runs 10-15 % slower after a padded one, which
would flatter the ratios.)
"""

import argparse
import statistics
import time

import hipjax
from hipjax import population

ROWS = [("none", "nested"), ("Safehip Soft", "nested"), ("Safehip Classic", "nested"),
        ("Hipsaver", "nested"), ("none", "bottoming"), ("none", "power"),
        ("Safehip Soft", "bottoming"), ("none", "series"), ("Safehip Soft", "series")]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    frame = population.cohort(args.subjects, seed=1).assign(floor="rigid")

    def call(protector, law):
        return lambda: hipjax.predict(frame, protector=None if protector == "none" else protector,
                                      spring_law=law, progress=False)

    def seconds(fn):
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    calls = [call(*row) for row in ROWS]
    first = [seconds(fn) for fn in calls]
    runs = [[] for _ in ROWS]
    for _ in range(args.rounds):
        for i, fn in enumerate(calls):
            runs[i].append(statistics.median(seconds(fn) for _ in range(args.repeats)))
    print(f"{args.subjects:,} standing falls on a rigid floor, hipjax.predict at defaults; "
          f"{args.rounds} rounds of {args.repeats} calls\n")
    print("| protector | tissue law | first call (s) | run (s) | ratio to bare nested |")
    print("|---|---|---|---|---|")
    for (protector, law), t0, times in zip(ROWS, first, runs):
        ratio = statistics.median(t / b for t, b in zip(times, runs[0]))
        print(f"| {protector} | {law} | {t0:.2f} | {statistics.median(times):.3f} | "
              f"{ratio:.1f} |", flush=True)


if __name__ == "__main__":
    main()
