"""Typed configuration of a scenario's route sets (paper Section 4.3, DESIGN.md table)."""
from __future__ import annotations

from dataclasses import dataclass

from fleet_ray.validation import require, require_positive

SCENARIOS = ("single_route", "s1_diverse", "s2_suburban", "s3_adaptation")


@dataclass
class ScenarioConfig:
    name: str = "s2_suburban"
    n_synth_routes: int = 50  # synthesised cycles per route type (Scenario II/III)
    route_length_s: float = 10000.0  # a work shift, paper Section 4.2
    synth_seed: int = 0  # seed of the route synthesis (the route set is shared by the fleet)

    def __post_init__(self) -> None:
        require(self.name in SCENARIOS, "scenario.name", self.name, f"one of {list(SCENARIOS)}")
        require(self.n_synth_routes >= 1, "scenario.n_synth_routes", self.n_synth_routes, "an integer >= 1")
        require_positive("scenario.route_length_s", self.route_length_s)
