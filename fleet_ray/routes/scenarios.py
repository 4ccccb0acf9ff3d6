"""The paper's route scenarios (Section 4.3; docs/routes.md, "Scenarios"): training sets and evaluation routes.

| scenario | training set per vehicle | evaluation route |
|---|---|---|
| single_route | the evaluation route | representative suburban cycle |
| s1_diverse | 25 shipped real cycles (S1_CYCLES) | urban + suburban + highway representatives merged |
| s2_suburban | n_synth_routes synthesised from the suburban representative | that representative |
| s3_adaptation | vehicle i: n_synth_routes of type i % 3 (urban, suburban, highway) | composite 10/45/45 % |
| files | the route files (or n_synth_routes synthesised from each) | eval_route_file, else the first file |

A training route is a work shift of `route_length_s` seconds made by chaining cycles drawn at
random from the vehicle's set; noise, driver and mass are randomised by the environment.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet_ray.routes.config import ScenarioConfig
from fleet_ray.routes.cycles import list_cycles, load_cycle
from fleet_ray.routes.files import read_route_file
from fleet_ray.routes.route import Route, concat_routes, cut_route
from fleet_ray.routes.synthesis import synthesize_cycles
from fleet_ray.validation import ConfigError, require

# Representatives of the three route types (VECTO cycles for the 18 t class, inside 8-24 t).
URBAN = "truck_urban_delivery_18t"
SUBURBAN = "truck_regional_delivery_18t"
HIGHWAY = "truck_long_haul_18t"
ROUTE_TYPES = (URBAN, SUBURBAN, HIGHWAY)
# Scenario I's stand-in for 25 telematics routes: every truck cycle plus two bus and two car cycles.
S1_CYCLES = tuple(list_cycles("truck")) + ("bus_urban_13m", "bus_coach_13m", "car_wltc", "car_cadc_urban")
S3_SHARES = (0.10, 0.45, 0.45)  # urban, suburban, highway share of the composite evaluation route


@dataclass(eq=False)
class Scenario:
    """Route sets of a fleet and its deterministic evaluation route."""

    name: str
    eval_route: Route
    route_sets: list[list[Route]]  # distinct training sets
    vehicle_set: list[int]  # vehicle index -> index into route_sets
    route_length_s: float

    def _set_index(self, vehicle_idx: int) -> int:
        n = len(self.vehicle_set)
        require(isinstance(vehicle_idx, (int, np.integer)) and 0 <= vehicle_idx < n,
                "vehicle_idx", vehicle_idx, f"an integer in [0, {n - 1}] (fleet of {n})")
        return self.vehicle_set[int(vehicle_idx)]

    def route_set(self, vehicle_idx: int) -> list[Route]:
        """The cycles this vehicle trains on."""
        return self.route_sets[self._set_index(vehicle_idx)]

    def sample_training_route(self, vehicle_idx: int, rng: np.random.Generator) -> Route:
        """A work shift: cycles of the vehicle's set drawn with `rng`, chained, cut to route_length_s."""
        cycles = self.route_set(vehicle_idx)
        n_samples = int(round(self.route_length_s)) + 1
        parts, total = [], 0
        while total < n_samples:
            part = cycles[int(rng.integers(len(cycles)))]
            parts.append(part)
            total += len(part)
        chained = concat_routes(f"{self.name}_v{vehicle_idx}_shift", parts)
        return cut_route(chained, n_samples)


def _s3_composite() -> Route:
    """Paper Scenario III evaluation route: 10 % urban, 45 % suburban, 45 % highway by duration."""
    reps = [load_cycle(n) for n in ROUTE_TYPES]
    total = reps[1].duration_s / S3_SHARES[1]  # the whole suburban cycle is its 45 %
    parts = [cut_route(r, int(round(share * total)) + 1, end_at_stop=True) for r, share in zip(reps, S3_SHARES)]
    return concat_routes("s3_composite", parts)


def build_scenario(cfg: ScenarioConfig, fleet_size: int) -> Scenario:
    """The route sets and evaluation route of cfg.name for a fleet; deterministic in cfg.synth_seed."""
    require(isinstance(fleet_size, (int, np.integer)) and fleet_size >= 1, "fleet_size", fleet_size,
            "an integer >= 1")
    n_veh, n_syn, seed = int(fleet_size), int(cfg.n_synth_routes), int(cfg.synth_seed)
    if cfg.name == "single_route":
        route = load_cycle(SUBURBAN)
        return Scenario(cfg.name, route, [[route]], [0] * n_veh, cfg.route_length_s)
    if cfg.name == "s1_diverse":
        cycles = [load_cycle(n) for n in S1_CYCLES]
        merged = concat_routes("s1_merged", [load_cycle(n) for n in ROUTE_TYPES])
        return Scenario(cfg.name, merged, [cycles], [0] * n_veh, cfg.route_length_s)
    if cfg.name == "s2_suburban":
        source = load_cycle(SUBURBAN)
        return Scenario(cfg.name, source, [synthesize_cycles(source, n_syn, seed)], [0] * n_veh, cfg.route_length_s)
    if cfg.name == "s3_adaptation":
        sets = [synthesize_cycles(load_cycle(name), n_syn, seed + k) for k, name in enumerate(ROUTE_TYPES)]
        return Scenario(cfg.name, _s3_composite(), sets, [i % 3 for i in range(n_veh)], cfg.route_length_s)
    if cfg.name == "files":
        files = [read_route_file(p, cfg.speed_unit, cfg.max_gap_s) for p in cfg.route_files]
        if not files:
            raise ConfigError("scenario.route_files=[]: expected at least one route file or folder (scenario=files)")
        eval_route = (read_route_file(cfg.eval_route_file, cfg.speed_unit, cfg.max_gap_s) if cfg.eval_route_file
                      else files[0])
        train = ([c for k, f in enumerate(files) for c in synthesize_cycles(f, n_syn, seed + k)] if cfg.synthesize
                 else files)
        return Scenario(cfg.name, eval_route, [train], [0] * n_veh, cfg.route_length_s)
    raise AssertionError(f"unhandled scenario {cfg.name!r}")  # ScenarioConfig validates the name
