"""What a run shows while it starts and trains (stderr, beside tqdm's bar).

Start-up takes seconds to minutes before the first route is driven (the starting policy is cloned
and its critic warmed up unless cached, the reference controllers are evaluated, Ray and the
actors start): each phase gets one line with the seconds since the run began, so nothing sits
silent. Then a bar over vehicle-routes, the unit it counts: one step per (vehicle, training route)
driven, fleet.total_routes in all (a fleet of 3 driving 4 routes each is 12 vehicle-routes).
"""
from __future__ import annotations

import sys
import time
from collections import OrderedDict
from typing import Any, TextIO

from tqdm import tqdm

UNIT = "vehicle-route"
PREFIX = "fleet-ray"


class Progress:
    """A line per start-up phase (`phase`), then, from `training()`, a bar over vehicle-routes
    (`route_done` per finished route). quiet: nothing is printed; every call still works."""

    def __init__(self, total: int, initial: int = 0, desc: str = "", quiet: bool = False,
                 file: TextIO | None = None, training_line: str = "training"):
        self.total, self.initial, self.desc, self.quiet = int(total), int(initial), desc, quiet
        self.training_line = training_line
        self.file = file
        self.t0 = time.perf_counter()
        self.bar: tqdm | None = None
        self.phases: list[str] = []

    def _out(self) -> TextIO:
        return self.file if self.file is not None else sys.stderr

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def phase(self, what: str) -> None:
        """One line: what the run does now, with the seconds since it began."""
        self.phases.append(what)
        if self.quiet:
            return
        line = f"{PREFIX} [{self.elapsed():6.1f} s] {what}"
        if self.bar is not None:
            self.bar.write(line, file=self._out())
        else:
            print(line, file=self._out(), flush=True)

    def training(self) -> None:
        """Start-up is over: the last phase line (training_line), then the bar."""
        if self.bar is not None:
            return
        self.phase(f"{self.training_line} (start-up took {self.elapsed():.1f} s)")
        if self.bar is None:
            self.bar = tqdm(total=self.total, initial=self.initial, unit=UNIT, desc=self.desc, disable=self.quiet,
                            dynamic_ncols=True, file=self._out())

    def route_done(self, row: dict[str, Any]) -> None:
        if self.bar is None:  # a runner that never announced training
            self.training()
        assert self.bar is not None
        self.bar.update(1)
        self.bar.set_postfix(OrderedDict(vehicle=row.get("vehicle"), route=row.get("route_idx"),
                                         reward=f"{row['reward_per_step']:.3f}", mpg=f"{row['mpg']:.2f}"))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def count(n: int, what: str) -> str:
    """'1 vehicle', '3 vehicles'."""
    return f"{n} {what}" if n == 1 else f"{n} {what}s"
