"""Write executed copies of the notebooks (outputs and figures included), for
reading where no kernel runs: `make notebooks-run`.

    python notebooks/execute.py --output out/notebooks

The copies go to an ignored folder, so running them never changes a tracked file.
"""

import argparse
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", default=str(HERE.parent / "out" / "notebooks"),
                    help="folder to write")
    ap.add_argument("--only", action="append", help="a notebook's name (e.g. 06_hip_protectors), "
                    "repeatable; default: all")
    args = ap.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    for path in sorted(HERE.glob("*.ipynb")):
        if args.only and path.stem not in args.only:
            continue
        nb = nbformat.read(path, as_version=4)
        NotebookClient(nb, timeout=600, kernel_name="python3",
                       resources={"metadata": {"path": str(HERE)}}).execute()
        nbformat.write(nb, out / path.name)
        print(f"wrote {out / path.name}")


if __name__ == "__main__":
    main()
