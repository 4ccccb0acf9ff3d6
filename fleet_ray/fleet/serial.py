"""The serial runner: the whole fleet in one process, in lockstep (tests, debugging).

Every vehicle drives one segment, the coordinator updates once with what arrived, and so on
to the end of the route: the paper's synchronous description (Sec. 2.2). Same Vehicle and
Coordinator objects as the Ray runner; same seed, same metrics.
"""
from __future__ import annotations

from typing import Callable

from fleet_ray.fleet.coordinator import Coordinator
from fleet_ray.fleet.vehicle import Vehicle


def run_serial(vehicles: list[Vehicle], coordinator: Coordinator | None, num_routes: int,
               on_route: Callable, on_coordinator: Callable, save_coordinator: Callable) -> None:
    latest = (lambda: coordinator.latest()) if coordinator else (lambda: None)
    version = (lambda: coordinator.latest_version()) if coordinator else (lambda: -1)
    for r in range(min(v.routes_done for v in vehicles), num_routes):
        active = [v for v in vehicles if v.routes_done == r]
        for v in active:
            v.start_route(latest())
        segments: dict[int, list] = {v.id: [] for v in active}
        running = list(active)
        while running:
            for v in running:
                out = v.run_segment(latest())
                segments[v.id].append(out)
                if coordinator:
                    coordinator.submit(out)
            if coordinator:
                on_coordinator(coordinator.update())
            running = [v for v in running if not segments[v.id][-1].route_done]
        for v in active:
            on_route(v.finish_route(latest(), version()), segments[v.id])
        if coordinator:
            save_coordinator(coordinator)
