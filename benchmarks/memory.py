"""Peak memory (RSS) of a vehicle actor, of the coordinator holding 20 contributions, and of a driver (JSON).

Each figure is measured in a fresh Python process (`ru_maxrss`, the peak resident set), so none
inherits another's allocations:

- vehicle: what a vehicle actor holds at paper scale (conf/preset/paper.yaml): the environment, an
  MPO learner with 3x256 networks, target networks, anchor and group policy, Adam states, and a
  replay buffer filled to its 300,000-transition capacity, with the sample pass as the fleet runs
  it at paper scale (`auto`: bf16 where the CPU has AMX; the compiled ELU unless --elu eager), after
  one learner update with a paper batch (3,072 transitions, M = 30; a whole update is 20 such
  batches one after another, so its peak is one batch's);
- coordinator: the group learner at paper scale holding 20 contributions (policy, critic and 3,072
  states each) through one group update (the per-iteration memory does not depend on the number of
  iterations, so 2 are run instead of 300);
- driver: the driver process of a whole `preset=smoke` run on local Ray (outputs, the starting
  point, Ray's client); the actors are other processes.

    python benchmarks/memory.py [--vehicles-target-gb 0.6] [--elu fused|eager] [--skip-driver]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

GB = 1024 ** 3

VEHICLE = r"""
import resource, sys, time, numpy as np, torch
torch.set_num_threads(1)
from fleet_ray.agents import MPOLearner
from fleet_ray.agents.config import MPOConfig
from fleet_ray.core import GroupPolicy
from fleet_ray.env import PowertrainEnv
from fleet_ray.routes import load_cycle
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
env = PowertrainEnv(load_cycle("truck_regional_delivery_18t"), randomize=True)
cfg = MPOConfig(hidden_sizes=[256, 256, 256], batch_size=3072, num_batches=1, num_action_samples=30,
                replay_capacity=300_000, sample_eval_dtype="auto",  # as preset=paper runs it
                fused_elu=sys.argv[1] == "fused")
learner = MPOLearner(env.observation_space, env.action_space, cfg, seed=0)
learner.set_anchor(learner.policy_weights())
rng = np.random.default_rng(0)
n, d = 10_000, env.observation_space.shape[0]
for _ in range(30):  # 300,000 transitions: the buffer full, every page of it written
    obs = rng.uniform(env.observation_space.low, env.observation_space.high, (n + 1, d)).astype(np.float32)
    learner.observe_batch({"obs": obs[:-1], "a_cont": rng.uniform(-1, 1, (n, 1)).astype(np.float32),
                           "a_disc": rng.integers(0, 3, n), "reward": rng.normal(-0.3, 0.1, n).astype(np.float32),
                           "next_obs": obs[1:], "terminated": np.zeros(n, bool), "truncated": np.zeros(n, bool),
                           "logp": np.full(n, -1.0, np.float32)})
buffer_bytes = sum(a.nbytes for a in learner.buffer.data.values()) if hasattr(learner.buffer, "data") else -1
learner.update(group_policy=GroupPolicy(1, learner.policy_weights()))
obs, _ = env.reset(seed=0)
for _ in range(100):
    obs, *_ = env.step(learner.act(obs)[0])
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print({"peak_rss_bytes": peak, "after_imports_rss_bytes": base, "transitions": learner.num_transitions,
       "buffer_bytes": buffer_bytes})
"""

COORDINATOR = r"""
import resource, sys, numpy as np, torch
torch.set_num_threads(1)
from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet
from fleet_ray.core import AgentContribution
from fleet_ray.env import PowertrainEnv
from fleet_ray.routes import load_cycle
from fleet_ray.sharing import GroupPolicyLearner, SharingConfig
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
env = PowertrainEnv(load_cycle("truck_regional_delivery_18t"), randomize=False)
spec, hidden = ActionSpec.from_space(env.action_space), [256, 256, 256]
rng = np.random.default_rng(0)
contributions = []
for i in range(20):
    torch.manual_seed(i)
    contributions.append(AgentContribution(
        i, PolicyNet(env.observation_space, spec, hidden).state_dict(), CriticNet(env.observation_space, spec, hidden).state_dict(),
        rng.uniform(env.observation_space.low, env.observation_space.high, (3072, env.observation_space.shape[0])).astype(np.float32)))
learner = GroupPolicyLearner(env.observation_space, env.action_space, hidden,
                             SharingConfig(regression_iterations=2, fused_elu=sys.argv[1] == "fused"), seed=0)
learner.update(contributions)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print({"peak_rss_bytes": peak, "after_imports_rss_bytes": base, "contributions": len(contributions)})
"""

DRIVER = r"""
import resource, sys
from hydra import compose, initialize_config_dir
from fleet_ray.fleet.run import run
from fleet_ray.train import CONF_DIR, to_run_config
with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
    cfg = to_run_config(compose("config", overrides=["preset=smoke", "ray=local", f"bc_cache_dir={sys.argv[2]}"]))
run(cfg, sys.argv[1], quiet=True)
print({"peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024})
"""


def measure(code: str, *args: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-3000:])
    return eval(proc.stdout.strip().splitlines()[-1])  # the dict the child printed (numbers only)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles-target-gb", type=float, default=0.6)
    ap.add_argument("--skip-driver", action="store_true")
    ap.add_argument("--elu", choices=["fused", "eager"], default="fused",
                    help="fused: the vehicle and coordinator with the compiled ELU (preset=paper's fused_elu); "
                         "eager: F.elu")
    args = ap.parse_args()
    out: dict = {"benchmark": "memory", "command": " ".join(["python", "benchmarks/memory.py"] + sys.argv[1:])}
    out["elu"] = args.elu
    out["vehicle"] = measure(VEHICLE, args.elu)
    out["coordinator_20"] = measure(COORDINATOR, args.elu)
    if not args.skip_driver:
        with tempfile.TemporaryDirectory() as run_dir, tempfile.TemporaryDirectory() as cache:
            out["driver_smoke_local_ray"] = measure(DRIVER, run_dir + "/run", cache)
    for part in ("vehicle", "coordinator_20", "driver_smoke_local_ray"):
        if part in out:
            out[part]["peak_rss_gb"] = round(out[part]["peak_rss_bytes"] / GB, 3)
    out["vehicle_target_gb"] = args.vehicles_target_gb
    out["vehicle_within_target"] = out["vehicle"]["peak_rss_gb"] <= args.vehicles_target_gb
    out["twenty_vehicles_gb"] = round(20 * out["vehicle"]["peak_rss_gb"], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
