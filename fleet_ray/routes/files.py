"""Routes from a fleet's own telematics: CSV or Parquet files resampled to a 1 Hz Route.

A route file is a table with one row per sample (format: docs/routes.md, example:
examples/routes/delivery_loop.csv):

| column | names accepted (case, spaces and brackets ignored) | unit |
|---|---|---|
| time (required) | time, time_s, t, seconds, timestamp, datetime | seconds (numbers) or timestamps (ISO strings, datetimes) |
| speed (required) | speed_mps / speed_m/s, speed_kmh / speed_km/h / speed_kph, speed_mph; or speed, velocity, vehicle_speed with `speed_unit` | from the name, else `speed_unit` |
| grade (optional) | grade_rad; grade_pct / grade_percent / grade_% | rad; percent (rise / run x 100) |
| elevation (optional, if no grade) | elevation_m, altitude_m, elevation, altitude | m; grade = atan(d elevation / d distance), smoothed |

Irregular sampling is resampled linearly to 1 Hz from the first sample. A file whose time goes
backwards or stands still, has a gap longer than `max_gap_s`, a missing value, a negative or
absurd speed (> 70 m/s after the unit) or a missing column is refused with one ConfigError that
names the file, the row (1 = the first data row) and the column.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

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


def _read_table(path: Path) -> pd.DataFrame:
    try:
        if path.suffix.lower() == ".csv":
            from pyarrow import csv

            return csv.read_csv(path).to_pandas()
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pandas()
    except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
        raise ConfigError(f"route file {str(path)!r}: unreadable as {path.suffix[1:].upper()} ({exc})") from None


def _find(df: pd.DataFrame, names, path: Path, what: str, required: bool = True) -> str | None:
    by_norm = {_norm(c): c for c in df.columns}
    for name in names:
        if name in by_norm:
            return by_norm[name]
    if required:
        raise ConfigError(f"route file {str(path)!r}: no {what} column (expected one of {list(names)}); "
                          f"its columns are {[str(c) for c in df.columns]}")
    return None


def _row_error(path: Path, row: int, column: str, msg: str) -> ConfigError:
    return ConfigError(f"route file {str(path)!r}, row {row + 1}, column {column!r}: {msg}")


def _numeric(df: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    values = pd.to_numeric(df[column], errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.argmax(bad))
        raise _row_error(path, i, column, f"{str(df[column].iloc[i])!r} is not a number (missing or malformed value)")
    return values


def _seconds(df: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    col = df[column]
    if pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col):
        t = _numeric(df, column, path)
    else:
        stamps = pd.to_datetime(col, errors="coerce", utc=True)
        bad = stamps.isna().to_numpy()
        if bad.any():
            i = int(np.argmax(bad))
            raise _row_error(path, i, column, f"{str(col.iloc[i])!r} is neither a number of seconds nor a timestamp")
        t = (stamps - stamps.iloc[0]).dt.total_seconds().to_numpy(dtype=np.float64)
    return t - t[0]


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
    path = Path(path)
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
            if (np.abs(grade) > MAX_GRADE_RAD).any():
                i = int(np.argmax(np.abs(grade) > MAX_GRADE_RAD))
                raise ConfigError(f"route file {str(path)!r}, column {e_col!r}: the elevation gives a grade of "
                                  f"{grade[i]:.3f} rad at {grid[i]:.0f} s, expected |grade| <= {MAX_GRADE_RAD} rad "
                                  "(is it in metres?)")
        else:
            grade = np.zeros_like(speed)
    return Route(name or path.stem, speed, grade)
