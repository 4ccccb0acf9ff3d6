"""The coordinator actor's memory on local Ray over many group updates, by part (JSON).

The soak (benchmarks/soak.py) saw the coordinator actor's resident set grow about 2.4 MB per fleet
route, and `coordinator_rss.py` found the coordinator flat without Ray. This drives the fleet's own
actor (`CoordinatorWorker`, fleet_ray/fleet/ray_runner.py) from the driver as the vehicles do: every
update, one new values contribution from each of N vehicles (`submit`, an actor call whose arrays
travel through Ray's object store) and one `update` (which checkpoints and `ray.put`s the new group
policy). It samples the actor process's resident set and its anonymous, file-backed and shared-memory
parts (/proc/<pid>/status) and its open descriptors every --every updates and fits each one's slope
after --warmup.

With --replace-every K the contributions come from one feeder actor per vehicle instead of the driver,
and every K updates one feeder (in turn) is killed and a new process takes its place, as the soak's
chaos replaces vehicles: what the coordinator holds per caller process shows as growth with the
number of callers it has seen (`callers_seen` in the series).

    python benchmarks/lab/coordinator_rss_ray.py --updates 200 --vehicles 10 > coordinator_rss_ray.json
    python benchmarks/lab/coordinator_rss_ray.py --updates 200 --vehicles 10 --replace-every 10
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import ray
import torch

from fleet_ray.agents.bc import StartingPoint
from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet
from fleet_ray.config import RunConfig
from fleet_ray.core import SegmentOutput
from fleet_ray.fleet.checkpoint import save_start
from fleet_ray.fleet.ray_runner import CoordinatorWorker

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from coordinator_rss import ACT, HIDDEN, OBS, contributions  # noqa: E402
from soak import process_sample  # noqa: E402

# The resident set, its parts and the descriptors, as the soak samples them (benchmarks/soak.py).
FIGURES = ("rss_mb", "anon_mb", "file_mb", "shmem_mb", "fds")


def parts(pid: int) -> dict[str, float]:
    return {k: round(v, 1) for k, v in process_sample(pid).items()}


class Feeder:
    """A stand-in vehicle process: sends its contribution to the coordinator when asked."""

    def __init__(self, coordinator, contribution):
        self.coordinator, self.contribution = coordinator, contribution

    def send(self, version: int) -> None:
        c = self.contribution
        ray.get(self.coordinator.submit.remote(SegmentOutput(c.vehicle_id, 1, False, contribution=dataclasses.replace(
            c, states=c.states.copy(), networks_version=version))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=200)
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--states", type=int, default=3072)
    ap.add_argument("--iterations", type=int, default=2, help="regression steps per update (memory does not depend on it)")
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--replace-every", type=int, default=0,
                    help="feeder actors send the contributions, one replaced by a new process every K updates (0: the driver sends)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    base = RunConfig()
    cfg = dataclasses.replace(base, algo="shared", agent=dataclasses.replace(base.agent, hidden_sizes=HIDDEN),
                              sharing=dataclasses.replace(base.sharing, states_per_agent=args.states,
                                                          regression_iterations=args.iterations, torch_threads=1))
    spec = ActionSpec.from_space(ACT)
    torch.manual_seed(7)
    start = StartingPoint(PolicyNet(OBS, spec, HIDDEN).state_dict(), CriticNet(OBS, spec, HIDDEN).state_dict(), {}, {}, {})
    made = contributions(args.vehicles, args.states, cfg.sharing)
    ray.init(address="local", include_dashboard=False, _node_ip_address="127.0.0.1", logging_level="WARNING",
             _system_config={"enable_metrics_collection": False})
    with tempfile.TemporaryDirectory() as tmp:
        save_start(start, Path(tmp) / "start.pt")
        actor = ray.remote(num_cpus=0.1)(CoordinatorWorker).remote(cfg, str(Path(tmp) / "start.pt"), OBS, ACT,
                                                                     str(Path(tmp) / "coordinator"))
        pid = ray.get(actor.pid.remote())
        feeder = ray.remote(num_cpus=0.01)(Feeder)
        feeders = [feeder.remote(actor, c) for c in made] if args.replace_every else []
        series, t0, callers = [], time.perf_counter(), len(feeders)
        for u in range(args.updates + 1):
            if feeders and u and u % args.replace_every == 0:
                i = (u // args.replace_every) % len(feeders)
                ray.kill(feeders[i])
                feeders[i], callers = feeder.remote(actor, made[i]), callers + 1
            if feeders:
                ray.get([f.send.remote(u) for f in feeders])
            else:
                ray.get([actor.submit.remote(SegmentOutput(c.vehicle_id, 1, False, contribution=dataclasses.replace(
                    c, states=c.states.copy(), networks_version=u))) for c in made])
            ray.get(actor.update.remote(0.0))
            if u % args.every == 0:
                series.append({"update": u, "callers_seen": callers, **parts(pid)})
                print(f"update {u}: {series[-1]}", file=sys.stderr, flush=True)
        wall = time.perf_counter() - t0
    ray.shutdown()
    late = [s for s in series if s["update"] >= args.warmup]
    slopes = {k: round(float(np.polyfit([s["update"] for s in late], [s[k] for s in late], 1)[0]), 4)
              for k in FIGURES} if len(late) >= 2 else {}
    print(json.dumps({"benchmark": "coordinator_rss_ray",
                      "command": " ".join(["python", "benchmarks/lab/coordinator_rss_ray.py"] + sys.argv[1:]),
                      "vehicles": args.vehicles, "states_per_agent": args.states, "hidden": HIDDEN,
                      "updates": args.updates, "replace_every": args.replace_every, "series": series, "slope_mb_per_update_after_warmup": slopes,
                      "wall_s": round(wall, 1)}))


if __name__ == "__main__":
    main()
