"""Reading the command line's CSV inputs (measurements, trajectories): one header row,
then numbers; every problem a one-line `CliError` naming the file and the row."""

import csv
import math


def read_rows(path, *, comments: bool = False, missing_hint: str = ""):
    """`(header, rows)` of a CSV file with a header row (rows as dicts); lines
    starting with `#` are skipped when `comments`."""
    from .cli import CliError

    try:
        with open(path, newline="") as f:
            lines = (line for line in f if not line.lstrip().startswith("#")) if comments else f
            reader = csv.DictReader(lines)
            return reader.fieldnames or [], list(reader)
    except FileNotFoundError:
        raise CliError(f"{path}: no such file{missing_hint}") from None
    except (OSError, csv.Error, UnicodeDecodeError) as e:
        raise CliError(f"{path}: cannot read ({e})") from None


def numbers(path, rows, columns, where):
    """The values of `columns` in every row, as lists of finite floats; `where(i)`
    names row `i` (0-based) in the messages ("line 3", "pose 1")."""
    from .cli import CliError

    values = []
    for i, row in enumerate(rows):
        try:
            v = [float(row[c]) for c in columns]
        except (TypeError, ValueError):
            raise CliError(f"{path}: {where(i)}: every one of {', '.join(columns)} "
                           f"must be a number") from None
        if not all(math.isfinite(x) for x in v):
            raise CliError(f"{path}: {where(i)}: values must be finite")
        values.append(v)
    return values
