"""Routes: shipped real drive cycles, Markov-chain synthesis, and the paper's scenarios."""
from fleet_ray.routes.config import PAPER_SCENARIOS, SCENARIOS, ScenarioConfig
from fleet_ray.routes.cycles import list_cycles, load_cycle
from fleet_ray.routes.files import read_route_file
from fleet_ray.routes.route import Route, as_route, concat_routes, cut_route
from fleet_ray.routes.scenarios import HIGHWAY, ROUTE_TYPES, SUBURBAN, URBAN, Scenario, build_scenario
from fleet_ray.routes.synthesis import cycle_stats, synthesize_cycles

__all__ = [
    "PAPER_SCENARIOS", "SCENARIOS", "ScenarioConfig", "Route", "as_route", "concat_routes", "cut_route", "list_cycles",
    "load_cycle", "read_route_file", "synthesize_cycles", "cycle_stats", "Scenario", "build_scenario", "URBAN", "SUBURBAN",
    "HIGHWAY", "ROUTE_TYPES",
]
