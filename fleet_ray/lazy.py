"""Packages that import their heavy members on first use (PEP 562 module `__getattr__` / `__dir__`).

`fleet_ray.config` reads the typed configs of `fleet_ray.agents` and `fleet_ray.sharing` and must not
pull in torch or gymnasium with them; each package names its other members here instead.
"""
from __future__ import annotations

import importlib
import sys
from typing import Any, Callable, Mapping, Sequence


def lazy_members(package: str, where: Mapping[str, str], names: Sequence[str]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """(`__getattr__`, `__dir__`) for `package`: a name in `where` (name -> the module defining it) is
    imported from that module on first use and kept in the package; `names` is the package's `__all__`."""
    def __getattr__(name: str) -> Any:
        if name in where:
            value = getattr(importlib.import_module(where[name]), name)
            setattr(sys.modules[package], name, value)  # imported once
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__
