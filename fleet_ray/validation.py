"""Shared validation helpers: every bad value is reported by name, value and expectation."""
from __future__ import annotations

from typing import Any, Sequence


class ConfigError(ValueError):
    """A configuration or input value is out of its allowed range."""


def require(condition: bool, name: str, value: Any, expected: str) -> None:
    """Raise ConfigError("<name>=<value>: expected <expected>") unless condition holds."""
    if not condition:
        raise ConfigError(f"{name}={value!r}: expected {expected}")


def require_range(name: str, value: float, low: float, high: float) -> None:
    require(low <= value <= high, name, value, f"a number in [{low}, {high}]")


def require_positive(name: str, value: float) -> None:
    require(value > 0, name, value, "a positive number")


def require_interval(name: str, value: Sequence[float], low: float, high: float) -> None:
    """A [lo, hi] pair inside [low, high] with lo <= hi."""
    ok = len(value) == 2 and low <= value[0] <= value[1] <= high
    require(ok, name, list(value), f"[lo, hi] with {low} <= lo <= hi <= {high}")
