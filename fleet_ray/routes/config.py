"""Typed configuration of a scenario's route sets (paper Section 4.3; the scenarios: docs/routes.md, "Scenarios")."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

from fleet_ray.validation import require, require_positive

PAPER_SCENARIOS = ("single_route", "s1_diverse", "s2_suburban", "s3_adaptation")  # built from shipped cycles
SCENARIOS = PAPER_SCENARIOS + ("files",)  # files: the fleet's own route files


@dataclass
class ScenarioConfig:
    name: str = "s2_suburban"
    n_synth_routes: int = 50  # synthesised cycles per route type (Scenario II/III; files with synthesize)
    route_length_s: float = 10000.0  # a work shift, paper Section 4.2
    synth_seed: int = 0  # seed of the route synthesis (the route set is shared by the fleet)
    # scenario=files: the fleet's own telematics (fleet_ray.routes.files, docs/routes.md).
    route_files: List[str] = field(default_factory=list)  # CSV / Parquet files or folders of them
    eval_route_file: str = ""  # the evaluation route; "" = the first of route_files
    speed_unit: str = ""  # "m/s", "km/h" or "mph" when the speed column's name does not say
    max_gap_s: float = 10.0  # longest time between two samples a route file may have
    synthesize: bool = False  # train on n_synth_routes Markov-synthesised cycles per file, not the files

    def __post_init__(self) -> None:
        require(self.name in SCENARIOS, "scenario.name", self.name, f"one of {list(SCENARIOS)}")
        require(self.n_synth_routes >= 1, "scenario.n_synth_routes", self.n_synth_routes, "an integer >= 1")
        require_positive("scenario.route_length_s", self.route_length_s)
        require_positive("scenario.max_gap_s", self.max_gap_s)
        uses_files = self.name == "files"
        require(uses_files or not self.route_files, "scenario.route_files", list(self.route_files),
                "empty unless scenario=files")
        require(uses_files or not self.eval_route_file, "scenario.eval_route_file", self.eval_route_file,
                "empty unless scenario=files")
        if uses_files:
            from fleet_ray.routes.files import expand_route_paths

            # Absolute, so that every Ray worker (whatever its working directory) reads the same files.
            self.route_files = [str(p) for p in expand_route_paths(list(self.route_files))]
            if self.eval_route_file:
                self.eval_route_file = str(expand_route_paths([self.eval_route_file], "scenario.eval_route_file")[0])
