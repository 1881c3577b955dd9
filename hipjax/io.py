"""Reading inputs and writing outputs safely."""

import os
import tempfile
from pathlib import Path

import pandas as pd

from hipjax.errors import InputError


def read_table(path):
    """A CSV as a DataFrame, or InputError naming the file and what is wrong."""
    path = Path(path)
    if not path.exists():
        raise InputError("file not found", source=path)
    try:
        return pd.read_csv(path, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise InputError("the file is empty", source=path) from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as err:
        raise InputError(f"malformed CSV: {err}", source=path) from None


def write_atomic(path, write):
    """Write via a temporary file in the same folder, then rename: a failure
    never leaves a half-written output."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_csv(frame, path):
    write_atomic(path, lambda tmp: frame.to_csv(tmp, index=False))


def write_text(text, path):
    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text)
    write_atomic(path, write)
