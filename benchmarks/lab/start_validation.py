"""The start's greedy score on each vehicle's validation route (Vehicle.validation_score before any
learning: a validated rollback's first best), for the anchor-off screens of the rollback, seeds 0-2,
one vehicle, quick preset. Prints JSON. (benchmarks/learning.py records it in its route -1 row since
the commit after these screens.)

    python benchmarks/lab/start_validation.py > benchmarks/results/lasting/start_validation_anchor0.json
"""
import json
import sys

from hydra import compose, initialize_config_dir

from fleet_ray.fleet.run import initial_policy
from fleet_ray.fleet.vehicle import Vehicle
from fleet_ray.train import CONF_DIR, to_run_config

OVERRIDES = ["preset=quick", "scenario=s2_suburban", "ray=serial", "algo=individual", "fleet.size=1",
             "fleet.num_routes=8", "agent.anchor_kl_continuous=0", "agent.anchor_kl_discrete=0",
             "fleet.validation_every=1", "fleet.rollback_tolerance=0.001"]
out = {"command": "python benchmarks/lab/start_validation.py", "overrides": OVERRIDES, "start_validation_reward_per_step": {}}
for seed in (0, 1, 2):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=OVERRIDES + [f"seed={seed}"]))
    score = Vehicle(0, cfg, initial_policy(cfg), None).validation_score()
    out["start_validation_reward_per_step"][f"seed{seed}"] = score
    print(f"seed {seed}: {score:.4f}", file=sys.stderr)
print(json.dumps(out))
