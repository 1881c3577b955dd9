"""`hipjax reproduce`: the paper's Tables 3 and 4 and Figure 3, with a report."""

from hipjax.commands import _common as c

HELP = "Lau et al. (2022) Tables 3, 4 and Figure 3"


def add(sub, sets):
    r = c.make_parser(sub, "reproduce", HELP, "hipjax reproduce --output reproduce_out",
                      "hipjax reproduce --json")
    r.add_argument("--output", "--out", dest="out", default="reproduce_out",
                   help="folder for the CSV tables, PNG figures and report.md")
    r.add_argument("--json", action="store_true", help="print the tables as JSON")
    r.set_defaults(func=run)


def run(args):
    from hipjax import reproduce

    return reproduce.main(out_dir=args.out, as_json=args.json)
