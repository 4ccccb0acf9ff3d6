"""Routes from a fleet's own telematics: CSV or Parquet files resampled to a 1 Hz Route.

A route file is a table with one row per sample (format: docs/routes.md, example:
examples/routes/delivery_loop.csv):

| column | names accepted (case, spaces and brackets ignored) | unit |
|---|---|---|
| time (required) | time, time_s, t, seconds, timestamp, datetime | seconds (numbers, also as text), durations, or timestamps (ISO strings, datetimes) |
| speed (required) | speed_mps / speed_m/s, speed_kmh / speed_km/h / speed_kph, speed_mph; or speed, velocity, vehicle_speed with `speed_unit` | from the name, else `speed_unit` |
| grade (optional) | grade_rad; grade_pct / grade_percent / grade_% | rad; percent (rise / run x 100) |
| elevation (optional, if no grade) | elevation_m, altitude_m, elevation, altitude | m; grade = atan(d elevation / d distance), smoothed |

Irregular sampling is resampled linearly to 1 Hz from the first sample. A file whose time goes
backwards or stands still, has a gap longer than `max_gap_s`, a missing value, a negative or
absurd speed (> 70 m/s after the unit) or a missing column is refused with one ConfigError that
names the file, the row (1 = the first data row) and the column. So is every other file that is
not a route (tests/test_route_files_fuzz.py): whatever a file holds, the loader returns a valid
Route or raises ConfigError, never another exception.
"""
from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from fleet_ray.routes.route import MAX_GRADE_RAD, MAX_SPEED_MPS, MIN_SAMPLES, Route
from fleet_ray.validation import ConfigError

SUFFIXES = (".csv", ".parquet", ".pq")
SPEED_UNITS = {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704}
TIME_COLUMNS = ("time", "time_s", "t", "seconds", "timestamp", "datetime")
SPEED_COLUMNS = {  # normalised column name -> unit (None: the caller's speed_unit)
    "speed_mps": "m/s", "speed_m/s": "m/s", "speed_ms": "m/s",
    "speed_kmh": "km/h", "speed_km/h": "km/h", "speed_kph": "km/h",
    "speed_mph": "mph",
    "speed": None, "velocity": None, "vehicle_speed": None,
}
GRADE_COLUMNS = {"grade_rad": "rad", "grade_pct": "%", "grade_percent": "%", "grade_%": "%"}
ELEVATION_COLUMNS = ("elevation_m", "altitude_m", "elevation", "altitude")
MAX_ROUTE_S = 7 * 86400.0  # one file is one drive: a week is far longer than any (a longer one has a wrong time unit)
GRADE_STEP_M = 10.0  # distance grid on which elevation is differentiated
GRADE_WINDOW_M = 100.0  # moving-average window of the elevation along the route (GPS noise)


def _norm(column: str) -> str:
    """'Speed [km/h]' -> 'speed_km/h'; 'Time (s)' -> 'time_s'."""
    s = re.sub(r"[\[\]()]", " ", str(column).strip().lower())
    return re.sub(r"\s+", "_", s.strip())


def expand_route_paths(paths: list[str], key: str = "scenario.route_files") -> list[Path]:
    """Files as given and the route files (*.csv, *.parquet, *.pq) of each folder, sorted; absolute."""
    if not paths:
        raise ConfigError(f"{key}=[]: expected at least one route file or folder")
    out: list[Path] = []
    for raw in paths:
        p = Path(str(raw)).expanduser()
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in SUFFIXES and f.is_file())
            if not found:
                raise ConfigError(f"{key}: folder {str(p)!r} holds no route files (expected {', '.join(SUFFIXES)})")
            out.extend(f.resolve() for f in found)
        elif p.is_file():
            if p.suffix.lower() not in SUFFIXES:
                raise ConfigError(f"{key}: {str(p)!r} is a {p.suffix or 'suffix-less'} file, expected one of "
                                  f"{', '.join(SUFFIXES)}")
            out.append(p.resolve())
        else:
            raise ConfigError(f"{key}: {str(p)!r} does not exist (expected a route file or a folder of them)")
    return out


# Byte-order marks a CSV file may start with (UTF-32 before UTF-16: FF FE 00 00 starts with FF FE).
_BOMS = ((b"\x00\x00\xfe\xff", "utf-32-be"), (b"\xff\xfe\x00\x00", "utf-32-le"), (b"\xfe\xff", "utf-16-be"),
         (b"\xff\xfe", "utf-16-le"), (b"\xef\xbb\xbf", "utf-8"))


def _csv_bytes(path: Path, data: bytes) -> bytes:
    """The CSV file as UTF-8 without a byte-order mark: UTF-8 as it is, UTF-16 and UTF-32 with a BOM
    transcoded; anything else (Latin-1, UTF-16 without a BOM, binary) is refused."""
    for bom, encoding in _BOMS:
        if data.startswith(bom):
            try:
                return data[len(bom):].decode(encoding).encode("utf-8")
            except UnicodeError as exc:
                raise ConfigError(f"route file {str(path)!r}: starts with a {encoding} byte-order mark but is not "
                                  f"{encoding} text ({exc.reason} at byte {exc.start + len(bom)})") from None
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"route file {str(path)!r}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                          f"{exc.start}); save it as UTF-8 (or UTF-16 with a byte-order mark)") from None
    return data


def _read_table(path: Path) -> pd.DataFrame:
    kind = "CSV" if path.suffix.lower() == ".csv" else "Parquet"
    try:
        if kind == "CSV":
            from pyarrow import csv

            table = csv.read_csv(io.BytesIO(_csv_bytes(path, path.read_bytes())))
        else:
            import pyarrow.parquet as pq

            table = pq.ParquetFile(path).read()  # not read_table: its dataset scan refuses duplicate column names
        return table.to_pandas()
    except ConfigError:
        raise
    except (OSError, ValueError, TypeError, NotImplementedError, pa.ArrowException) as exc:
        # pyarrow's ArrowInvalid is a ValueError, ArrowTypeError a TypeError, ArrowNotImplementedError a
        # NotImplementedError (a Parquet type pandas has no column for)
        raise ConfigError(f"route file {str(path)!r}: unreadable as {kind} ({type(exc).__name__}: "
                          f"{str(exc).splitlines()[0] if str(exc) else ''})") from None


def _find(df: pd.DataFrame, names, path: Path, what: str, required: bool = True) -> str | None:
    by_norm: dict[str, list] = {}
    for c in df.columns:
        by_norm.setdefault(_norm(c), []).append(c)
    for name in names:
        if name in by_norm:
            found = by_norm[name]
            if len(found) > 1:  # 'time_s' and 'Time (s)', or a name twice: which one is meant?
                raise ConfigError(f"route file {str(path)!r}: {len(found)} columns are a {what} column "
                                  f"({[str(c) for c in found]}): expected one")
            return found[0]
    if required:
        raise ConfigError(f"route file {str(path)!r}: no {what} column (expected one of {list(names)}); "
                          f"its columns are {[str(c) for c in df.columns]}")
    return None


def _row_error(path: Path, row: int, column: str, msg: str) -> ConfigError:
    return ConfigError(f"route file {str(path)!r}, row {row + 1}, column {column!r}: {msg}")


def _column(df: pd.DataFrame, column: str) -> pd.Series:
    col = df[column]
    return col.astype(object) if isinstance(col.dtype, pd.CategoricalDtype) else col  # a Parquet dictionary column


def _cell_float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return float("nan")


def _numeric(df: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    """The column as finite float64; a cell that is no finite number (missing, text, NaN, inf, a value
    too large for a float) is refused naming its row, and so is a column of booleans, dates or times."""
    col = _column(df, column)
    types = pd.api.types
    if types.is_bool_dtype(col) or types.is_datetime64_any_dtype(col) or types.is_timedelta64_dtype(col):
        raise _row_error(path, 0, column, f"{str(col.iloc[0])!r} is not a number (a column of {col.dtype})")
    try:
        values = pd.to_numeric(col, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    except (TypeError, ValueError, OverflowError):  # cells pandas cannot convert at all (lists, bytes, ...)
        values = np.array([_cell_float(v) for v in col], dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.argmax(bad))
        raise _row_error(path, i, column, f"{str(col.iloc[i])!r} is not a number (missing or malformed value)")
    return values


_PER_SECOND = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}


def _seconds(df: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    """Seconds since the first row from numbers of seconds, durations, or timestamps (ISO text, datetimes;
    with time zones, in UTC)."""
    col = _column(df, column)
    types = pd.api.types
    if types.is_numeric_dtype(col) and not types.is_bool_dtype(col):
        t = _numeric(df, column, path)
    elif types.is_timedelta64_dtype(col):  # a Parquet duration: time since the start
        bad = col.isna().to_numpy()
        if bad.any():
            raise _row_error(path, int(np.argmax(bad)), column, "a missing duration")
        t = col.dt.total_seconds().to_numpy(dtype=np.float64)
    elif not (types.is_bool_dtype(col) or types.is_datetime64_any_dtype(col)) and _all_numbers(col):  # text cells that are numbers (a Parquet string column)
        t = _numeric(df, column, path)
    else:
        if types.is_bool_dtype(col):
            stamps = pd.Series(pd.NaT, index=col.index, dtype="datetime64[ns, UTC]")
        else:
            try:
                with warnings.catch_warnings():  # "could not infer format": each cell is parsed on its own then
                    warnings.simplefilter("ignore", UserWarning)
                    stamps = pd.to_datetime(col, errors="coerce", utc=True)
            except (TypeError, ValueError, OverflowError):  # cells that are not text or datetimes (times of day, ...)
                stamps = pd.Series([_cell_stamp(v) for v in col], index=col.index, dtype="datetime64[ns, UTC]")
        bad = stamps.isna().to_numpy()
        if bad.any():
            i = int(np.argmax(bad))
            raise _row_error(path, i, column, f"{str(col.iloc[i])!r} is neither a number of seconds nor a timestamp")
        # float seconds from the stamps' own unit: a difference of datetimes can overflow int64 nanoseconds
        stamps_np = stamps.dt.tz_localize(None).to_numpy()
        unit = np.datetime_data(stamps_np.dtype)[0]
        t = stamps_np.view(np.int64).astype(np.float64) / _PER_SECOND[unit]
    return t - t[0]


def _all_numbers(col: pd.Series) -> bool:
    """Whether every cell of a column of text (or objects) is a finite number."""
    try:
        return bool(np.isfinite(pd.to_numeric(col, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)).all())
    except (TypeError, ValueError, OverflowError):
        return False


def _cell_stamp(value) -> pd.Timestamp:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            stamp = pd.to_datetime(value, errors="coerce", utc=True)
        return stamp if isinstance(stamp, pd.Timestamp) else pd.NaT
    except (TypeError, ValueError, OverflowError):
        return pd.NaT


def _speed_unit(column: str, given: str, path: Path) -> str:
    unit = SPEED_COLUMNS[_norm(column)]
    if given and given not in SPEED_UNITS:
        raise ConfigError(f"scenario.speed_unit={given!r}: expected one of {list(SPEED_UNITS)} (or '' to take it "
                          "from the column name)")
    if unit is None:
        if not given:
            raise ConfigError(f"route file {str(path)!r}, column {column!r}: the speed's unit is not in its name; name "
                              "the column speed_kmh, speed_mps or speed_mph, or set scenario.speed_unit")
        return given
    if given and given != unit:
        raise ConfigError(f"route file {str(path)!r}, column {column!r}: its name says {unit}, but "
                          f"scenario.speed_unit={given!r}")
    return unit


def grade_from_elevation(distance_m: np.ndarray, elevation_m: np.ndarray) -> np.ndarray:
    """Road grade [rad] at each sample from elevation over travelled distance.

    Elevation is put on a GRADE_STEP_M distance grid, smoothed with a GRADE_WINDOW_M moving
    average (GPS altitude is noisy; a raw difference over a 1 m step would give absurd grades)
    and differentiated; standstill samples take the grade of where the vehicle stands.
    """
    d = np.maximum.accumulate(np.asarray(distance_m, dtype=np.float64))
    z = np.asarray(elevation_m, dtype=np.float64)
    if d[-1] - d[0] < 2 * GRADE_STEP_M:
        return np.zeros_like(d)
    d_unique, first = np.unique(d, return_index=True)
    grid = np.arange(d_unique[0], d_unique[-1] + GRADE_STEP_M, GRADE_STEP_M)
    z_grid = np.interp(grid, d_unique, z[first])
    k = max(1, int(round(GRADE_WINDOW_M / GRADE_STEP_M)))
    if k > 1 and len(z_grid) > k:
        pad = np.pad(z_grid, (k // 2, k - 1 - k // 2), mode="edge")
        z_grid = np.convolve(pad, np.ones(k) / k, mode="valid")
    slope = np.gradient(z_grid, grid)
    return np.arctan(np.interp(d, grid, slope))


def read_route_file(path: str | Path, speed_unit: str = "", max_gap_s: float = 10.0, name: str | None = None) -> Route:
    """The route in a CSV or Parquet telematics file, resampled to 1 Hz (module docstring)."""
    with np.errstate(over="ignore", invalid="ignore"):  # huge values overflow to inf, which the checks refuse
        return _read_route_file(Path(path), speed_unit, max_gap_s, name)


def _read_route_file(path: Path, speed_unit: str, max_gap_s: float, name: str | None) -> Route:
    if not path.is_file():
        raise ConfigError(f"route file {str(path)!r} does not exist")
    df = _read_table(path)
    if len(df) < 2:
        raise ConfigError(f"route file {str(path)!r}: {len(df)} data rows, expected a time series")
    t_col = _find(df, TIME_COLUMNS, path, "time")
    v_col = _find(df, tuple(SPEED_COLUMNS), path, "speed")
    unit = _speed_unit(v_col, speed_unit, path)
    t = _seconds(df, t_col, path)
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.argmax(dt <= 0)) + 1
        raise _row_error(path, i, t_col, f"time {t[i]:.6g} s (from the first row) is not after the previous row's "
                         f"{t[i - 1]:.6g} s: expected strictly increasing time")
    if (dt > max_gap_s).any():
        i = int(np.argmax(dt > max_gap_s)) + 1
        raise _row_error(path, i, t_col, f"a gap of {dt[i - 1]:.6g} s after the previous row, expected at most "
                         f"scenario.max_gap_s={max_gap_s:g} s (split the file at the gap)")
    raw = _numeric(df, v_col, path)
    if (raw < 0).any():
        i = int(np.argmax(raw < 0))
        raise _row_error(path, i, v_col, f"speed {raw[i]:.6g} {unit} is negative")
    v = raw * SPEED_UNITS[unit]
    if (v > MAX_SPEED_MPS).any():
        i = int(np.argmax(v > MAX_SPEED_MPS))
        raise _row_error(path, i, v_col, f"speed {raw[i]:.6g} {unit} ({v[i]:.1f} m/s) is above {MAX_SPEED_MPS:g} m/s "
                         "(is the unit right?)")
    if not t[-1] <= MAX_ROUTE_S:  # before the 1 Hz grid is allocated (inf and NaN too)
        raise ConfigError(f"route file {str(path)!r}: {t[-1]:.6g} s long, expected at most {MAX_ROUTE_S:.0f} s "
                          f"(7 days: one file is one drive; is the time in seconds?)")
    grid = np.arange(0.0, np.floor(t[-1]) + 1.0)
    if len(grid) < MIN_SAMPLES:
        raise ConfigError(f"route file {str(path)!r}: {t[-1]:.6g} s long, expected at least {MIN_SAMPLES} s")
    speed = np.interp(grid, t, v)
    g_col = _find(df, tuple(GRADE_COLUMNS), path, "grade", required=False)
    if g_col is not None:
        raw_g = _numeric(df, g_col, path)
        g_unit = GRADE_COLUMNS[_norm(g_col)]
        g = raw_g if g_unit == "rad" else np.arctan(raw_g / 100.0)
        if (np.abs(g) > MAX_GRADE_RAD).any():
            i = int(np.argmax(np.abs(g) > MAX_GRADE_RAD))
            raise _row_error(path, i, g_col, f"grade {raw_g[i]:.6g} {g_unit} is {g[i]:.3f} rad, expected |grade| <= "
                             f"{MAX_GRADE_RAD} rad (is the unit right?)")
        grade = np.interp(grid, t, g)
    else:
        e_col = _find(df, ELEVATION_COLUMNS, path, "elevation", required=False)
        if e_col is not None:
            z = np.interp(grid, t, _numeric(df, e_col, path))
            distance = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
            grade = grade_from_elevation(distance, z)
            steep = ~(np.abs(grade) <= MAX_GRADE_RAD)  # NaN too: huge elevations overflow the differences
            if steep.any():
                i = int(np.argmax(steep))
                raise ConfigError(f"route file {str(path)!r}, column {e_col!r}: the elevation gives a grade of "
                                  f"{grade[i]:.3f} rad at {grid[i]:.0f} s, expected |grade| <= {MAX_GRADE_RAD} rad "
                                  "(is it in metres?)")
        else:
            grade = np.zeros_like(speed)
    try:
        return Route(name or path.stem, speed, grade)
    except ConfigError as exc:  # every check above should have caught it first; still name the file
        raise ConfigError(f"route file {str(path)!r}: {exc}") from None
