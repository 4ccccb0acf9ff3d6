"""A route: the lead vehicle's 1 Hz speed profile and road grade (paper Section 4.1, 4.3)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from fleet_ray.validation import ConfigError, require

MIN_SAMPLES = 10  # a route shorter than this cannot hold one IDM episode worth simulating
MAX_SPEED_MPS = 70.0  # 252 km/h: anything above is a unit error (km/h passed as m/s, ...)
MAX_GRADE_RAD = 0.35  # 20 degrees: steeper than any public road


@dataclass(eq=False)
class Route:
    """Lead-vehicle speed [m/s] and road grade [rad] sampled at 1 Hz.

    `grade_rad` defaults to zeros. Both arrays are validated and stored as float64.
    """

    name: str
    speed_mps: np.ndarray
    grade_rad: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        require(isinstance(self.name, str) and bool(self.name), "route.name", self.name, "a non-empty string")
        self.speed_mps = _as_profile(f"route[{self.name}].speed_mps", self.speed_mps)
        s = self.speed_mps
        require(s.min() >= 0.0, f"route[{self.name}].speed_mps", f"min {s.min():.4g}", "speeds >= 0 m/s")
        require(s.max() <= MAX_SPEED_MPS, f"route[{self.name}].speed_mps", f"max {s.max():.4g}",
                f"speeds <= {MAX_SPEED_MPS} m/s (is it in km/h?)")
        if self.grade_rad is None:
            self.grade_rad = np.zeros_like(s)
        self.grade_rad = _as_profile(f"route[{self.name}].grade_rad", self.grade_rad)
        g = self.grade_rad
        require(g.shape == s.shape, f"route[{self.name}].grade_rad", f"shape {g.shape}",
                f"the speed profile's shape {s.shape}")
        require(np.abs(g).max() <= MAX_GRADE_RAD, f"route[{self.name}].grade_rad", f"max |grade| {np.abs(g).max():.4g}",
                f"|grade| <= {MAX_GRADE_RAD} rad")

    @property
    def duration_s(self) -> float:
        return float(len(self.speed_mps) - 1)

    @property
    def distance_m(self) -> float:
        return float(np.sum(0.5 * (self.speed_mps[1:] + self.speed_mps[:-1])))

    def __len__(self) -> int:
        return len(self.speed_mps)

    def __repr__(self) -> str:
        return f"Route({self.name!r}, {len(self)} s, {self.distance_m / 1000:.1f} km)"


def _as_profile(name: str, values) -> np.ndarray:
    """A 1-D finite float64 array of at least MIN_SAMPLES values, or ConfigError."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name}={type(values).__name__}: expected a 1-D array of numbers ({exc})") from None
    require(arr.ndim == 1, name, f"shape {arr.shape}", "a 1-D array (one value per second)")
    require(arr.size >= MIN_SAMPLES, name, f"{arr.size} samples", f"at least {MIN_SAMPLES} samples at 1 Hz")
    bad = ~np.isfinite(arr)
    require(not bad.any(), name, f"non-finite value at index {int(np.argmax(bad)) if bad.any() else -1}",
            "finite numbers (no NaN/inf)")
    return arr


def as_route(route: "Route | Sequence[float] | np.ndarray", name: str = "array") -> Route:
    """A Route as it is, or a Route from a 1-D array of lead-vehicle speeds [m/s] at 1 Hz."""
    if isinstance(route, Route):
        return route
    return Route(name, route)


def stop_ramp(speed_mps: float, decel_mps2: float = 1.0) -> np.ndarray:
    """A 1 Hz deceleration ramp from `speed_mps` to standstill (excluding the start, ending at 0)."""
    n = int(np.ceil(speed_mps / decel_mps2))
    return np.maximum(speed_mps - decel_mps2 * np.arange(1, n + 1), 0.0)


def concat_routes(name: str, parts: Sequence[Route], end_at_stop: bool = False) -> Route:
    """Chain routes in order; with end_at_stop each part that ends moving is ramped down to 0 first."""
    require(len(parts) >= 1, "concat_routes.parts", len(parts), "at least one route")
    speeds, grades = [], []
    for part in parts:
        s, g = part.speed_mps, part.grade_rad
        if end_at_stop and s[-1] > 0.0:
            ramp = stop_ramp(float(s[-1]))
            s = np.concatenate([s, ramp])
            g = np.concatenate([g, np.full(len(ramp), g[-1])])
        speeds.append(s)
        grades.append(g)
    return Route(name, np.concatenate(speeds), np.concatenate(grades))


def cut_route(route: Route, n_samples: int, name: str | None = None, end_at_stop: bool = False) -> Route:
    """The first n_samples of a route; with end_at_stop, ramped down to standstill after the cut."""
    part = Route(name or route.name, route.speed_mps[:n_samples], route.grade_rad[:n_samples])
    return concat_routes(part.name, [part], end_at_stop=end_at_stop)
