"""Wall time of one MPO learner update at the paper's scale (20 x 3072, M = 30, 3 x 256), with and
without the group-KL term, plus a per-phase profile and the act() latency. Prints one JSON object.

    python benchmarks/learner_update.py                 # paper scale, 2 threads, 3 repeats
    python benchmarks/learner_update.py --num-batches 2 --batch-size 384 --repeats 1   # quick check
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

from fleet_ray.agents import MPOConfig, MPOLearner
from fleet_ray.core import GroupPolicy


def fill(learner: MPOLearner, n: int, episode_len: int, seed: int) -> None:
    """n random hybrid transitions in episodes of episode_len (contiguous, so Retrace traces run)."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n + 1, learner.obs_dim)).astype(np.float32)
    ends = (np.arange(n) % episode_len) == episode_len - 1
    learner.observe_batch({
        "obs": obs[:-1], "next_obs": obs[1:], "a_cont": rng.uniform(-1, 1, (n, learner.spec.n_cont)),
        "a_disc": rng.integers(0, max(learner.spec.n_disc, 1), n), "reward": rng.standard_normal(n),
        "terminated": np.zeros(n, bool), "truncated": ends, "logp": np.full(n, -1.5)})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batch-size", type=int, default=3072)
    p.add_argument("--num-batches", type=int, default=20)
    p.add_argument("--samples", type=int, default=30)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256, 256])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--transitions", type=int, default=50_000)
    p.add_argument("--device", default="cpu")
    p.add_argument("--sample-eval-dtype", default="float32", choices=["float32", "bfloat16"])
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    load_before = os.getloadavg()
    obs_space = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
    act_space = gym.spaces.Tuple((gym.spaces.Box(-1.0, 1.0, (1,), np.float32), gym.spaces.Discrete(3)))
    cfg = MPOConfig(hidden_sizes=a.hidden, batch_size=a.batch_size, num_batches=a.num_batches,
                    num_action_samples=a.samples, device=a.device,
                    sample_eval_dtype=a.sample_eval_dtype)
    learner = MPOLearner(obs_space, act_space, cfg, seed=0)
    fill(learner, a.transitions, 200, seed=0)
    group = GroupPolicy(0, MPOLearner(obs_space, act_space, cfg, seed=1).policy_weights())
    learner.update(num_batches=1)  # warm-up (allocator, kernels)
    learner.update(group, num_batches=1)
    times: dict[str, list[float]] = {"without_group_kl": [], "with_group_kl": []}
    cpu: dict[str, list[float]] = {"without_group_kl": [], "with_group_kl": []}
    for _ in range(a.repeats):  # interleaved so drifting machine load hits both alike
        for key, gp in (("without_group_kl", None), ("with_group_kl", group)):
            c0 = time.process_time()
            times[key].append(learner.update(gp)["update_time_s"])
            cpu[key].append(time.process_time() - c0)
    med = {k: statistics.median(v) for k, v in times.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    learner.profile = {}
    learner.update(group)
    profile = {k: round(v, 4) for k, v in learner.profile.items()}
    load_after = os.getloadavg()
    obs = np.zeros(6, np.float32)
    act_ms = {}
    for threads in (1, a.threads):  # vehicles act with 1 torch thread (Ray actors); 2 shows the contention cost
        torch.set_num_threads(threads)
        for _ in range(200):
            learner.act(obs)
        t0 = time.perf_counter()
        for _ in range(2000):
            learner.act(obs)
        act_ms[f"threads_{threads}"] = round((time.perf_counter() - t0) / 2000 * 1e3, 4)
    print(json.dumps({
        "benchmark": "learner_update", "device": a.device, "sample_eval_dtype": a.sample_eval_dtype, "torch_threads": a.threads,
        "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
        "batch_size": a.batch_size, "num_batches": a.num_batches, "num_action_samples": a.samples,
        "hidden": a.hidden, "repeats": a.repeats,
        "update_s_median": {k: round(v, 3) for k, v in med.items()},
        "update_s_all": {k: [round(x, 3) for x in v] for k, v in times.items()},
        "process_cpu_s_median": {k: round(v, 3) for k, v in med_cpu.items()},
        "group_kl_overhead_pct_cpu": round(100.0 * (med_cpu["with_group_kl"] / med_cpu["without_group_kl"] - 1.0), 2),
        "group_kl_overhead_pct": round(100.0 * (med["with_group_kl"] / med["without_group_kl"] - 1.0), 2),
        "paper_s": {"without_group_kl": 7.35, "with_group_kl": 8.03, "device": "NVIDIA RTX A1000"},
        "profile_one_update_with_group_kl_s": profile,
        "act_ms": act_ms,
        "loadavg_1_5_15_before": [round(x, 2) for x in load_before],
        "loadavg_1_5_15_after_updates": [round(x, 2) for x in load_after],
        "note": "CPU shared with other engineers' jobs while measured; figures are upper bounds",
    }))


if __name__ == "__main__":
    main()
