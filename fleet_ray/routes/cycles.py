"""The real drive cycles shipped with the package (carculator-utils 1.3.5, BSD-3-Clause).

Files in `data/carculator/` (see SOURCE.md there): `{truck,bus,car}_speed.csv` [km/h] and
`{truck,bus,car}_gradient.csv` at 1 Hz, `;`-separated, first column time. carculator applies
`sin(gradient)` to the values, so they are radians; |grade| <= 0.076 in the truck cycles and
<= 0.137 in the bus cycles (car cycles are flat), where radians and rise/run differ by < 0.7 %.

Cleaning, applied at load time (documented in docs/routes.md):
- the bus "Target speed, ..." columns are step-function set points, not driven traces: left out;
- trailing standstill padding is cut to 2 s after the last moving sample;
- six truck columns carry, after their final stop, the tail of another trace (a jump from 0 to
  12-60 km/h within 1 s, and in "Long haul, 7.5t" a grade of 0.6 rad): a truck trace ends at the
  first 1 s speed change above 1.5 m/s (every real truck-cycle acceleration is <= 1.11 m/s^2);
- truck gradient columns are matched to speed columns by position (the gradient file names
  "Regional delivery, 8.5t" where the speed file names "Regional delivery, 7.5t").
"""
from __future__ import annotations

import csv
import re
from functools import lru_cache
from importlib import resources

import numpy as np

from fleet_ray.routes.route import Route
from fleet_ray.validation import ConfigError

KINDS = ("truck", "bus", "car")
TRUCK_GLITCH_ACCEL = 1.5  # m/s^2: above this, a truck trace has run into padding from another trace
SKIP_COLUMNS = ("Target speed",)


def slug(kind: str, column: str) -> str:
    """'truck', 'Urban delivery, 3.5t' -> 'truck_urban_delivery_3.5t'."""
    text = re.sub(r"[^0-9a-z.]+", "_", column.lower()).strip("_")
    return f"{kind}_{text}"


def _read_csv(kind: str, what: str) -> tuple[list[str], np.ndarray]:
    path = resources.files("fleet_ray.routes").joinpath("data", "carculator", f"{kind}_{what}.csv")
    with path.open("r", encoding="utf-8") as fh:
        rows = list(csv.reader(fh, delimiter=";"))
    header = rows[0][1:]
    values = np.array([[float(x) if x.strip() else np.nan for x in row[1:]] for row in rows[1:] if row],
                      dtype=np.float64)
    return header, values


def _clean(kind: str, speed_kmh: np.ndarray, grade: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok = np.isfinite(speed_kmh)
    speed = speed_kmh[ok] / 3.6
    grade = np.nan_to_num(grade[ok]) if grade is not None else np.zeros_like(speed)
    if kind == "truck":
        jumps = np.nonzero(np.abs(np.diff(speed)) > TRUCK_GLITCH_ACCEL)[0]
        if len(jumps):
            speed, grade = speed[: jumps[0] + 1], grade[: jumps[0] + 1]
    moving = np.nonzero(speed > 0.0)[0]
    end = min(len(speed), int(moving[-1]) + 3) if len(moving) else len(speed)
    return speed[:end], grade[:end]


@lru_cache(maxsize=None)
def _catalogue() -> dict[str, tuple[str, str, np.ndarray, np.ndarray]]:
    """name -> (kind, source column, speed [m/s], grade [rad]), parsed once per process."""
    out: dict[str, tuple[str, str, np.ndarray, np.ndarray]] = {}
    for kind in KINDS:
        s_cols, s_vals = _read_csv(kind, "speed")
        g_cols, g_vals = _read_csv(kind, "gradient")
        for j, col in enumerate(s_cols):
            if col.startswith(SKIP_COLUMNS):
                continue
            if kind == "truck":  # matched by position, see module docstring
                g = g_vals[:, j]
            else:
                g = g_vals[:, g_cols.index(col)] if col in g_cols else None
            speed, grade = _clean(kind, s_vals[:, j], g)
            out[slug(kind, col)] = (kind, col, speed, grade)
    return out


def list_cycles(kind: str | None = None) -> list[str]:
    """Names of the shipped cycles, optionally only one kind ('truck', 'bus' or 'car')."""
    if kind is not None and kind not in KINDS:
        raise ConfigError(f"kind={kind!r}: expected one of {list(KINDS)} or None")
    return [n for n, v in _catalogue().items() if kind is None or v[0] == kind]


def load_cycle(name: str) -> Route:
    """A shipped cycle as a Route (fresh arrays: callers may modify them)."""
    cat = _catalogue()
    if name not in cat:
        raise ConfigError(f"cycle={name!r}: expected one of the shipped cycles {list(cat)}")
    _, _, speed, grade = cat[name]
    return Route(name, speed.copy(), grade.copy())


def cycle_source(name: str) -> tuple[str, str]:
    """(file kind, original column name) a shipped cycle came from."""
    if name not in _catalogue():
        load_cycle(name)  # raises the ConfigError listing the known names
    kind, col, _, _ = _catalogue()[name]
    return kind, col
