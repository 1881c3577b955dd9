"""Reading inputs and writing outputs safely."""

import contextlib
import csv
import os
import signal
import sys
import tempfile
import threading
from pathlib import Path

import pandas as pd

from hipjax.errors import InputError

# A cell longer than this is refused (csv's own default limit is 131,072
# characters, beyond which it raises without naming the file).
MAX_CELL_CHARACTERS = 10_000
# csv reads cells up to this length (a longer one stops it, and the error
# names the line): whatever the reader holds in memory at once is bounded
READ_CELL_CHARACTERS = 10 * MAX_CELL_CHARACTERS
# Separators other than the comma, as an error names them.
OTHER_SEPARATORS = ((";", "';'"), ("\t", "tabs"), ("|", "'|'"))


def read_table(path):
    """A CSV as a DataFrame, or InputError naming the file and what is wrong.

    Only an empty cell is missing: text such as `nan` or `NA` stays text (and
    a number column refuses it). A row with fewer or more fields than the
    header, a repeated column name and a cell longer than
    MAX_CELL_CHARACTERS are refused, naming the line or the column.
    """
    path = Path(path)
    if not path.exists():
        raise InputError("file not found", source=path)
    if path.is_dir():
        raise InputError("is a folder, not a CSV file", source=path)
    _check_records(path)
    try:
        frame = pd.read_csv(path, skipinitialspace=True, keep_default_na=False,
                            na_values=[""])
    except pd.errors.EmptyDataError:
        raise InputError("the file is empty", source=path) from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as err:
        raise InputError(f"malformed CSV: {err}", source=path) from None
    # A header cell is its name without the spaces around it (`sex ,` as
    # `sex`); an unnamed column with no value (a trailing comma on every
    # line, as spreadsheets write) is no column.
    unnamed = [c for c in frame.columns
               if str(c).startswith("Unnamed: ") and frame[c].isna().all()]
    frame = frame.drop(columns=unnamed)
    frame.columns = [str(c).strip() for c in frame.columns]
    return frame


def _check_records(path):
    """What pandas would let through without a word: a short or long row (it
    pads or fails), a repeated header (it renames the second `x.1`), a huge
    cell; and what csv would refuse with a traceback."""
    limit = csv.field_size_limit()
    try:
        csv.field_size_limit(READ_CELL_CHARACTERS)
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh, skipinitialspace=True)
            header = next(reader, [])
            names = [h.strip() for h in header]
            # one column holding another separator: a spreadsheet's export in a
            # locale with decimal commas, a TSV, ...
            sep = next((name for char, name in OTHER_SEPARATORS if char in names[0]),
                       None) if len(names) == 1 else None
            if sep:
                raise InputError(f"the header is one column, {names[0][:60]!r}: the file "
                                 f"looks separated by {sep}; hipjax reads columns "
                                 "separated by commas, with '.' as the decimal point",
                                 source=path)
            empty = [j + 1 for j, h in enumerate(names) if not h]
            if empty and len(names) > 1:
                raise InputError(f"the header has {len(empty)} empty column name(s) (column(s) "
                                 f"{empty[:10]} of {len(names)}): a trailing separator, or an "
                                 "unnamed column; name every column, or delete the empty ones",
                                 source=path)
            repeated = sorted({h for h in names if names.count(h) > 1})
            if repeated:
                raise InputError(f"column(s) {repeated} appear more than once in the header",
                                 source=path)
            for record in reader:
                if record and len(record) != len(header):
                    raise InputError(f"line {reader.line_num} has {len(record)} field(s), the "
                                     f"header {len(header)}", source=path)
                if len(record) > 1 and not any(cell.strip() for cell in record):
                    raise InputError(f"line {reader.line_num} is blank in every column (a "
                                     "spreadsheet row emptied but not deleted?): delete it",
                                     source=path)
                for j, cell in enumerate(record):
                    if len(cell) > MAX_CELL_CHARACTERS:
                        raise InputError(f"line {reader.line_num} has a cell of {len(cell):,} "
                                         f"characters (at most {MAX_CELL_CHARACTERS:,})",
                                         source=path, column=names[j] if j < len(names)
                                         else None)
    except UnicodeDecodeError:
        raise InputError("is not UTF-8 text (a CSV file is expected)", source=path) from None
    except csv.Error as err:
        # reader.line_num: the line csv stopped on (it counts the lines it read)
        if "field larger than field limit" in str(err):
            raise InputError(f"line {reader.line_num} has a cell of more than "
                             f"{READ_CELL_CHARACTERS:,} characters (at most "
                             f"{MAX_CELL_CHARACTERS:,})", source=path) from None
        raise InputError(f"malformed CSV at line {reader.line_num}: {err}",
                         source=path) from None
    finally:
        csv.field_size_limit(limit)


def check_writable(path):
    """InputError now, before any work, if `path` cannot be written. Nothing
    is created: a refused run leaves no folders behind."""
    if str(path).endswith(("/", os.sep)):
        # Path() drops the separator: "out/" would be written as a file "out"
        raise InputError("ends with a path separator, so it names a folder: an output is a "
                         "file (give its name too, e.g. out/results.csv)", source=path)
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder, not a file", source=path)
    if path.exists() and not path.is_file():
        raise InputError("is not a plain file (a device, pipe or socket): an output is "
                         "written to a file (--json prints to the console)", source=path)
    folder = path.parent
    while not folder.exists():
        if folder == folder.parent:
            break
        folder = folder.parent
    if not folder.is_dir():
        raise InputError(f"cannot write the output here ({folder} is not a folder)",
                         source=path)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"cannot write the output here ({folder} is not writable)",
                         source=path)
    # os.access says yes to root everywhere (/proc too): a file made and
    # removed at once is the test that holds
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise InputError(f"cannot write the output here ({folder}: {err.strerror})",
                         source=path) from None


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _terminated_as_exit():
    """SIGTERM raises SystemExit while a file is written, so that its
    temporary is removed (main thread only; elsewhere signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def write_atomic(path, write):
    """Write via a temporary file in the same folder, then rename: a failure
    (or a SIGTERM) never leaves a half-written output, nor the temporary.
    The file gets the permissions the user's umask gives a new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _terminated_as_exit():
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        try:
            write(tmp)
            os.chmod(tmp, 0o666 & ~_umask())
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


def announce(path, what=None):
    """One line on stderr for every file a command writes."""
    print(f"wrote {what + ' to ' if what else ''}{path}", file=sys.stderr)


def beside(output, suffix):
    """A file next to an output: out/fit.json -> out/fit.residuals.csv."""
    path = Path(output)
    return str(path.with_name(path.stem + suffix))


def same_file(a, b):
    """Whether two paths name the same file (an output must not overwrite an
    input)."""
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def records(frame):
    """A DataFrame's rows as a list of dicts of plain Python values, for
    json.dumps: floats at full precision (Python's shortest repr that reads
    back to the same double; pandas' to_json keeps 10 decimal places, so a
    fracture probability of 1.018e-09 would be written 0.000000001), NaN and
    +-inf as None (JSON's null, as pandas writes them: JSON has no infinity),
    NumPy integers and booleans as Python's."""
    import math

    import numpy as np

    def plain(value):
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        if isinstance(value, (int, np.integer)):
            return int(value)
        if isinstance(value, (float, np.floating)):
            return float(value) if math.isfinite(value) else None
        if value is None or value is pd.NA or value is pd.NaT:
            return None
        return value

    return [{str(k): plain(v) for k, v in row.items()} for row in frame.to_dict("records")]
