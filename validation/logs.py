"""Reading robot logs: ur_rtde's CSV recordings, UR's record.py CSV, and this project's run
folders, into one ``RobotLog`` of named vectors against strictly increasing time.

A log is untrusted input (a file from a robot PC, possibly cut off, edited or exported by
another tool): every problem raises ``InputError``, one line that names the file, says what
is wrong and where (``line N`` as the user sees it: header = line 1), and how to fix it.
Reading is pyarrow's (multi-threaded CSV and Parquet, only the columns asked for); the
checks are vectorised numpy: a one-hour 500 Hz log (1.8 M rows) costs seconds.
"""

from __future__ import annotations

import contextlib
import gzip
import math
import re
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.rtde.fields import OUTPUT_FIELDS, VECTOR_SIZE
from twin_cosim.twin.ur10e_params import CONTROL_PERIOD, JOINTS

# A log that large is more than hours of 500 Hz data with every field: reading it whole
# would take minutes and tens of GB of memory; windows of it are what a check needs.
MAX_BYTES = 2 * 1024**3
SUPPORTED = ".csv, .csv.gz, .parquet (a run's timeseries.parquet) or a run folder"
# Beyond a full turn (UR joints span +-2 pi) a joint angle in radians is not plausible;
# the margin keeps a joint sitting at its limit (plus noise) from being mistaken.
DEGREES_LIMIT = 2.0 * math.pi + 0.1
ANGLE_VECTORS = ("actual_q", "target_q")
# The time is seconds. A UR log steps by the controller's period (2 ms, 500 Hz) or a
# multiple (record.py's default 125 Hz: 8 ms); one stepping faster than half that period
# or slower than a second is not in seconds (the 500 Hz log in milliseconds steps by 2).
MIN_PERIOD_S = CONTROL_PERIOD / 2
MAX_PERIOD_S = 1.0

# RTDE output fields that are vectors, by size (UR's RTDE guide, ``twin.rtde.fields``). A
# known vector must be complete; an unknown name_0..name_k group is a vector when it starts
# at 0 (record.py and ur_rtde expand every vector so), otherwise its columns stay scalars
# (output_int_register_12 is register 12, not component 12 of a vector).
VECTOR_SIZES: dict[str, int] = {
    name: VECTOR_SIZE[kind] for name, kind in OUTPUT_FIELDS.items() if kind in VECTOR_SIZE
}
_COMPONENT = re.compile(r"(.+)_(\d+)")
TIME = "\0time"  # the time column's key among the read columns (no file column is named so)

# This project's run folder (controller.closed_loop's recorder): vector name -> columns.
RUN_JOINTS = JOINTS  # a run folder's columns: q_shoulder_pan, ...
RUN_VECTORS: dict[str, list[str]] = {
    "actual_q": [f"q_{j}" for j in RUN_JOINTS],
    "actual_qd": [f"v_{j}" for j in RUN_JOINTS],
    # u is sat(u~), gravity included: the torque the plant applies, as UR's target_moment.
    "target_moment": [f"u_{j}" for j in RUN_JOINTS],
    # tool0's position only: a run records no orientation, so no actual_TCP_pose.
    "actual_TCP_position": ["p_x", "p_y", "p_z"],
    "target_TCP_position": ["p_des_x", "p_des_y", "p_des_z"],
    "saturated": ["saturated"],
}


@dataclass(frozen=True)
class RobotLog:
    path: Path
    format: str  # "ur_rtde" (comma CSV), "record.py" (space-separated CSV), "run"
    t: np.ndarray  # (n,) seconds, strictly increasing
    columns: dict[str, np.ndarray]  # vector name -> (n, k) float array
    duplicates_dropped: int  # exact duplicate rows (same time, same values) dropped
    # rows repeating the time before them with other values, dropped (the first kept)
    repeated_times_dropped: int = 0

    def has(self, *names: str) -> bool:
        return all(n in self.columns for n in names)

    def get(self, name: str) -> np.ndarray:
        if name not in self.columns:
            raise InputError(
                f"log {str(self.path)!r} has no column {name!r} (read: {_listing(self.columns)}); "
                "give a log that records it, or ask for it in read_log(columns=...)"
            )
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.t)


def read_log(path: str | Path, columns: Iterable[str] | None = None) -> RobotLog:
    """The log at ``path`` (a CSV, a .csv.gz, a timeseries.parquet or a run folder).

    ``columns``: the vector names wanted (None: all); only their file columns are read.
    Exact duplicate rows (a recorder that wrote a sample twice) are dropped and counted
    (judged on the columns read: with ``columns``, on those); any other disorder in time,
    timestamps that do not advance or do not step as seconds of a UR log do, a missing,
    non-numeric or non-finite value, or joint angles that look like degrees raise
    ``InputError``. Values are float64 (an integer field beyond 2**53, e.g. 64
    digital-output bits, loses its low bits)."""
    path = Path(path)
    if isinstance(columns, str):
        raise TypeError("columns must be a list of names, not one string")
    # The time is always read (as .t): asking for it too is not an error.
    wanted = None if columns is None else [c for c in dict.fromkeys(columns) if c != "timestamp"]
    if path.is_dir():
        inner = path / "timeseries.parquet"
        if not inner.is_file():
            raise InputError(
                f"log {str(path)!r} is a folder without timeseries.parquet; give a run folder "
                f"of this project or a log file ({SUPPORTED})"
            )
        path = inner
    where = f"log {str(path)!r}"
    if not path.exists():
        raise InputError(f"{where} not found")
    name = path.name.lower()
    if not name.endswith((".csv", ".csv.gz", ".parquet")):
        raise InputError(f"{where} has an unsupported suffix; give {SUPPORTED}")
    size = path.stat().st_size
    if size > MAX_BYTES:
        raise InputError(
            f"{where} is {size / 1024**3:.1f} GiB, over the {MAX_BYTES / 1024**3:.0f} GiB "
            "a log may have; cut it into time windows (one file each) and read those"
        )
    if size == 0:
        raise InputError(f"{where} is empty; give a log with a header row and data rows")
    if name.endswith(".parquet"):
        fmt, names, table_cols, rows = _read_run(path, where, wanted)
    else:
        fmt, names, table_cols, rows = _read_csv(path, where, wanted)
    t = _stack(table_cols, [TIME], rows)[:, 0]
    data = {v: _stack(table_cols, comps, rows) for v, comps in names.items()}
    return _checked(path, where, fmt, t, data, names, table_cols)


# --- CSV -----------------------------------------------------------------------------


def _read_csv(path: Path, where: str, wanted: list[str] | None):
    import pyarrow as pa
    import pyarrow.csv as pacsv

    header, delimiter = _sniff(path, where)
    fmt = "ur_rtde" if delimiter == "," else "record.py"
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise InputError(f"{where} has the column {dup!r} twice in its header (line 1)")
    if "timestamp" not in header:
        raise InputError(
            f"{where} has no timestamp column (header: {_shorten(header)}); ur_rtde and "
            "record.py write 'timestamp' (seconds) first: record it, or name the time column so"
        )
    vectors = _group(header)
    names = _select(vectors, wanted, where)
    for v in names:
        _complete(v, vectors[v], where)
    files_cols = ["timestamp"] + [c for comps in names.values() for c in comps]
    convert = pacsv.ConvertOptions(
        include_columns=files_cols,
        column_types=dict.fromkeys(files_cols, pa.float64()),
        # Only an empty cell is missing: "nan" parses as NaN, so the message can say which.
        null_values=[""],
        strings_can_be_null=False,
    )
    parse = pacsv.ParseOptions(delimiter=delimiter)
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(block_size=8 << 20),
            parse_options=parse,
            convert_options=convert,
        )
    except (pa.ArrowInvalid, OSError) as e:
        raise _csv_error(path, where, e, header, parse) from None
    if table.num_rows == 0:
        raise InputError(f"{where} has a header but no data rows")
    cols = {c: table.column(c) for c in files_cols}
    cols[TIME] = cols.pop("timestamp")
    return fmt, names, cols, table.num_rows


def _sniff(path: Path, where: str) -> tuple[list[str], str]:
    """The header's names and the delimiter: ',' (ur_rtde) or ' ' / tab (record.py)."""
    opener = gzip.open if path.name.lower().endswith(".gz") else open
    try:
        with opener(path, "rb") as f:
            head = f.readline(1 << 20)
    except (gzip.BadGzipFile, EOFError, zlib.error) as e:
        raise InputError(f"{where} is not a readable gzip file ({e}); gzip a CSV log") from None
    except OSError as e:
        raise InputError(f"{where} cannot be read: {e.strerror or e}") from None
    if not head.strip():
        raise InputError(f"{where} is empty; give a log with a header row and data rows")
    try:
        if b"\0" in head:
            raise UnicodeDecodeError("utf-8", head, head.index(b"\0"), 1, "NUL")
        line = head.decode("utf-8").rstrip("\r\n").lstrip("\ufeff")
    except UnicodeDecodeError:
        raise InputError(
            f"{where} is not a text CSV file (binary bytes in its first line); give a "
            "ur_rtde or record.py CSV log"
        ) from None
    if "," in line:
        delimiter = ","
    elif "\t" in line:
        delimiter = "\t"
    elif " " in line.strip():
        delimiter = " "
    else:
        delimiter = ","
    header = [h.strip().strip('"') for h in line.split(delimiter)]
    if delimiter == " " and "" in header:
        raise InputError(
            f"{where} separates its header by runs of spaces; record.py writes one space "
            "between fields: rewrite it with single spaces or commas"
        )
    if len(header) == 1 and ";" in line:
        raise InputError(
            f"{where} is semicolon-separated (its header is one column {_shorten([line])}); "
            "ur_rtde writes commas and record.py spaces: re-export it with commas"
        )
    return header, delimiter


def _group(header: list[str]) -> dict[str, list[str | None]]:
    """Vector name -> its file columns in component order (None where one is missing)."""
    parts: dict[str, dict[int, str]] = {}
    scalars: dict[str, list[str | None]] = {}
    for h in header:
        if h == "timestamp":
            continue
        m = _COMPONENT.fullmatch(h)
        if m:
            parts.setdefault(m[1], {})[int(m[2])] = h
        else:
            scalars[h] = [h]
    vectors: dict[str, list[str | None]] = {}
    for base, comps in parts.items():
        size = VECTOR_SIZES.get(base)
        if size is None and 0 not in comps:
            for c in comps.values():
                vectors[c] = [c]
            continue
        k = max(size or 0, max(comps) + 1)
        vectors[base] = [comps.get(i) for i in range(k)]
    return scalars | vectors


def _complete(name: str, comps: list[str | None], where: str) -> None:
    size = VECTOR_SIZES.get(name, len(comps))
    missing = [f"{name}_{i}" for i, c in enumerate(comps) if c is None]
    if missing:
        raise InputError(
            f"{where} has {name} with missing components: no {', '.join(missing)} "
            f"(a vector needs {name}_0..{name}_{size - 1}); record the whole vector"
        )
    if len(comps) > size:
        raise InputError(
            f"{where} has {len(comps)} components of {name}, which has {size} "
            f"({name}_0..{name}_{size - 1}); is the header shifted?"
        )


def _csv_error(path, where, e: Exception, header: list[str], parse) -> InputError:
    """pyarrow's error as one line with the line and column (found again when a threaded
    read could not say: this is the error path only)."""
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    if isinstance(e, OSError) and not text.startswith("CSV"):
        return InputError(f"{where} cannot be read: {text}")
    m = re.search(r"Expected (\d+) columns, got (\d+)", text)
    if m:
        line = _serial_row_number(path, parse)
        at = f" at line {line}" if line is not None else ""
        return InputError(
            f"{where} has a row of {m[2]} fields{at} where the header has {m[1]}; "
            "a recording cut off mid-row leaves one: delete that line"
        )
    m = re.search(r"In CSV column #(\d+)", text)
    if m:
        col = header[int(m[1])]
        line, value = _first_non_number(path, col, parse)
        return InputError(
            f"{where} has a non-numeric value {value!r} in column {col} at line {line}; "
            "every field of a log must be a number"
        )
    return InputError(f"{where} is not a valid CSV log: {text}")


def _serial_row_number(path: Path, parse) -> int | None:
    import pyarrow.csv as pacsv

    seen: list[int | None] = []

    def handler(row) -> str:
        seen.append(row.number)
        return "error"

    opts = pacsv.ParseOptions(delimiter=parse.delimiter, invalid_row_handler=handler)
    # The error itself is known: only its row number (given by a serial read) is wanted.
    with contextlib.suppress(Exception):
        pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(use_threads=False),
            parse_options=opts,
            convert_options=pacsv.ConvertOptions(include_columns=[]),
        )
    return seen[0] if seen else None


def _first_non_number(path: Path, col: str, parse) -> tuple[int, str]:
    import pandas as pd
    import pyarrow as pa
    import pyarrow.csv as pacsv

    strings = (
        pacsv.read_csv(
            path,
            parse_options=pacsv.ParseOptions(delimiter=parse.delimiter),
            convert_options=pacsv.ConvertOptions(
                include_columns=[col], column_types={col: pa.string()}, strings_can_be_null=False
            ),
        )
        .column(col)
        .to_pandas()
    )
    numbers = pd.to_numeric(strings, errors="coerce")
    bad = np.flatnonzero(numbers.isna().to_numpy() & (strings.str.strip() != "").to_numpy())
    bad = [i for i in bad if strings.iloc[i].strip().lower() not in ("nan", "-nan", "+nan")]
    i = int(bad[0]) if bad else 0
    return i + 2, strings.iloc[i]


# --- run folder ----------------------------------------------------------------------


def _read_run(path: Path, where: str, wanted: list[str] | None):
    import pyarrow.parquet as pq

    try:
        schema_names = set(pq.read_schema(path).names)
    except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ...: all mean "not parquet"
        raise InputError(
            f"{where} is not a readable Parquet file ({_first_line(e)}); give a run's "
            "timeseries.parquet"
        ) from None
    if "t" not in schema_names:
        raise InputError(
            f"{where} has no column t (columns: {_shorten(sorted(schema_names))}); "
            "give a run's timeseries.parquet"
        )
    present = {v: c for v, c in RUN_VECTORS.items() if any(x in schema_names for x in c)}
    names = _select(present, wanted, where)
    for v, comps in names.items():
        missing = [c for c in comps if c not in schema_names]
        if missing:
            raise InputError(f"{where} has {v} with missing columns: no {', '.join(missing)}")
    file_cols = ["t"] + [c for comps in names.values() for c in comps]
    try:
        table = pq.read_table(path, columns=file_cols)
    except Exception as e:
        raise InputError(f"{where} cannot be read: {_first_line(e)}") from None
    if table.num_rows == 0:
        raise InputError(f"{where} has no rows (a run that stopped before its first sample)")
    cols = {c: table.column(c) for c in file_cols}
    cols[TIME] = cols.pop("t")
    return "run", names, cols, table.num_rows


# --- shared --------------------------------------------------------------------------


def _select(available: dict, wanted: list[str] | None, where: str) -> dict:
    if wanted is None:
        return dict(available)
    absent = [w for w in wanted if w not in available]
    if absent:
        raise InputError(
            f"{where} lacks the column(s) asked for: {', '.join(absent)}; it has: "
            f"{_listing(available)}"
        )
    return {w: available[w] for w in wanted}


def _stack(table_cols: dict, comps: list[str], rows: int) -> np.ndarray:
    """(rows, k) float64 from pyarrow columns: one copy, chunk by chunk (a chunk of
    float64 without nulls is viewed, not converted; nulls become NaN)."""
    out = np.empty((rows, len(comps)))
    for j, c in enumerate(comps):
        i = 0
        for chunk in table_cols[c].chunks:
            n = len(chunk)
            out[i : i + n, j] = chunk.to_numpy(zero_copy_only=False)
            i += n
    return out


def _checked(path, where, fmt, t, data, names, table_cols) -> RobotLog:
    def line(i: int) -> str:
        # As the user sees the file: a CSV's header is line 1; a Parquet file has rows.
        return f"row {i + 1}" if fmt == "run" else f"line {i + 2}"

    # Non-finite values: the first (row, column) over all columns.
    first: tuple[int, str, str] | None = None
    for v, arr in [(TIME, t[:, None]), *data.items()]:
        bad = ~np.isfinite(arr)
        if bad.any():
            r, j = (int(x) for x in np.unravel_index(int(np.argmax(bad)), bad.shape))
            if first is None or r < first[0]:
                key = TIME if v == TIME else names[v][j]
                first = (r, key, "" if not table_cols[key][r].is_valid else repr(float(arr[r, j])))
    if first is not None:
        r, key, value = first
        col = ("t" if fmt == "run" else "timestamp") if key == TIME else key
        what = f"is {value}" if value else "is empty"
        raise InputError(
            f"{where}: {col} {what} at {line(r)}; a log needs a finite number in every "
            "field: cut the log before that line or fill the gap"
        )
    # Time order: strictly increasing, except repeated times. An exact duplicate of a row
    # is dropped; so is a row repeating the time before it with other values: ur_rtde's
    # startFileRecording copies the received state on a timer of its own, and a copy
    # taken while a package is being stored has the old timestamp with newer values
    # (measured against `twin-cosim serve`: a few % of the rows). The first row of a
    # time is kept (the whole one); both kinds are counted for the timing check.
    d = np.diff(t)
    nonpos = np.flatnonzero(d <= 0)
    drop = np.zeros(len(t), dtype=bool)
    repeats = 0
    if len(nonpos):
        back = np.flatnonzero(d[nonpos] < 0)
        if len(back):
            i = int(nonpos[back[0]])
            raise InputError(
                f"{where}: time goes backwards at {line(i + 1)}: {float(t[i + 1])!r} s after "
                f"{float(t[i])!r} s at {line(i)}; a log must be in time order "
                "(two recordings in one file? split them)"
            )
        same = np.ones(len(nonpos), dtype=bool)
        for arr in data.values():
            same &= (arr[nonpos] == arr[nonpos + 1]).all(axis=1)
        repeats = int((~same).sum())
        # Within a run of one time, each row is compared with the row before it; every
        # row after the first of its time goes.
        drop[nonpos + 1] = True
        if len(nonpos) == len(d):
            raise InputError(
                f"{where}: the timestamps do not advance: all {len(t)} rows are at "
                f"{float(t[0])!r} s; a log needs one timestamp per sample, in seconds "
                "(is the timestamp column a constant?)"
            )
    _check_time_unit(where, t[~drop])
    # Angles in degrees: ur_rtde and this project log radians.
    for v in ANGLE_VECTORS:
        if v in data:
            over = np.abs(data[v]) > DEGREES_LIMIT
            if over.any():
                r, j = np.unravel_index(int(np.argmax(over)), over.shape)
                raise InputError(
                    f"{where}: {names[v][j]} = {data[v][r, j]:g} at {line(int(r))} looks like "
                    "degrees (beyond 2 pi + 0.1 rad); ur_rtde logs radians: convert the "
                    "angles to radians"
                )
    dropped = int(drop.sum())
    if dropped:
        keep = ~drop
        t = t[keep]
        data = {v: a[keep] for v, a in data.items()}
    return RobotLog(path, fmt, t, data, dropped - repeats, repeats)


def _check_time_unit(where: str, t: np.ndarray) -> None:
    """InputError when the time's step is no UR log's in seconds (its median interval
    outside [MIN_PERIOD_S, MAX_PERIOD_S]), naming the unit it looks like. Never converted:
    a guess at the unit would judge the twin on a clock the robot did not have."""
    if len(t) < 2:
        return
    step = float(np.median(np.diff(t)))
    if MIN_PERIOD_S <= step <= MAX_PERIOD_S:
        return
    units = {"milliseconds": 1e3, "microseconds": 1e6, "nanoseconds": 1e9}
    guess = next(
        ((f" ({u}?)", f" (divide them by {k:g})") for u, k in units.items()
         if MIN_PERIOD_S <= step / k <= MAX_PERIOD_S),
        ("", ""),
    )  # fmt: skip
    raise InputError(
        f"{where}: the timestamps step by {step:.6g} (the median interval), no UR log's step "
        f"in seconds ({CONTROL_PERIOD * 1e3:g} ms: the controller's period; 8 ms: record.py's "
        f"default; {MIN_PERIOD_S * 1e3:g} ms to {MAX_PERIOD_S:g} s are read): the unit looks "
        f"wrong{guess[0]}; give the timestamps in seconds{guess[1]}"
    )


def _listing(names: Iterable[str]) -> str:
    names = list(names)
    return ", ".join(names) if names else "nothing but the time"


def _shorten(names: list[str], n: int = 6) -> str:
    shown = ", ".join(repr(x[:40]) for x in names[:n])
    return shown + (f", ... ({len(names)} in all)" if len(names) > n else "")


def _first_line(e: Exception) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__
