"""Wall time of one MPO learner update at the paper's scale (20 x 3072, M = 30, 3 x 256), with and
without the group-KL term, for each sample-pass variant (float32; bf16; bf16 with the compiled ELU,
agent.fused_elu), round-robin in one process, so drifting load hits every variant alike; a per-phase
profile, the dominant pass's throughput beside this machine's matmul peak measured in the same run,
and the act() latency (p50 / p99). Prints one JSON object.

    python benchmarks/learner_update.py                 # paper scale, 2 threads, 3 repeats, every variant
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
from fleet_ray.agents.networks import AFTERSTATE_FEATURES
from fleet_ray.core import GroupPolicy
from fleet_ray.timing import matmul_peak_gflops


def fill(learner: MPOLearner, n: int, episode_len: int, seed: int) -> None:
    """n random hybrid transitions in episodes of episode_len (contiguous, so Retrace traces run)."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n + 1, learner.obs_dim)).astype(np.float32)
    ends = (np.arange(n) % episode_len) == episode_len - 1
    learner.observe_batch({
        "obs": obs[:-1], "next_obs": obs[1:], "a_cont": rng.uniform(-1, 1, (n, learner.spec.n_cont)),
        "a_disc": rng.integers(0, max(learner.spec.n_disc, 1), n), "reward": rng.standard_normal(n),
        "terminated": np.zeros(n, bool), "truncated": ends, "logp": np.full(n, -1.5)})


def sample_pass_flop(cfg: MPOConfig, obs_dim: int, n_cont: int, n_disc: int) -> float:
    """Multiply-add FLOPs of one update's M-sample target-critic pass (the dominant cost): per batch
    (B / T)(T + 1) states x M samples, each a forward through the critic's linear layers."""
    widths = [obs_dim + n_cont + n_disc + AFTERSTATE_FEATURES] + list(cfg.hidden_sizes) + [1]
    per_row = sum(2 * a * b for a, b in zip(widths[:-1], widths[1:]))
    rows = cfg.batch_size // cfg.retrace_steps * (cfg.retrace_steps + 1) * cfg.num_action_samples
    return float(per_row * rows * cfg.num_batches)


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
    p.add_argument("--sample-eval-dtypes", nargs="+", default=["float32", "bfloat16", "bfloat16_fused_elu"],
                   choices=["float32", "bfloat16", "bfloat16_fused_elu"],
                   help="bfloat16_fused_elu: bf16 with agent.fused_elu (preset=paper's setting)")
    p.add_argument("--chunk-rows", type=int, default=MPOConfig.sample_eval_chunk_rows)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    load_before = os.getloadavg()
    peak_before = matmul_peak_gflops(device=a.device)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
    act_space = gym.spaces.Tuple((gym.spaces.Box(-1.0, 1.0, (1,), np.float32), gym.spaces.Discrete(3)))
    learners, group = {}, None
    for dt in a.sample_eval_dtypes:
        cfg = MPOConfig(hidden_sizes=a.hidden, batch_size=a.batch_size, num_batches=a.num_batches,
                        num_action_samples=a.samples, device=a.device, sample_eval_dtype=dt.removesuffix("_fused_elu"),
                        fused_elu=dt.endswith("_fused_elu"),
                        sample_eval_chunk_rows=a.chunk_rows)
        learners[dt] = MPOLearner(obs_space, act_space, cfg, seed=0)
        fill(learners[dt], a.transitions, 200, seed=0)
        if group is None:
            group = GroupPolicy(0, MPOLearner(obs_space, act_space, cfg, seed=1).policy_weights())
        learners[dt].update(num_batches=1)  # warm-up (allocator, kernels, the fused ELU's compilation)
        learners[dt].update(group, num_batches=1)
    keys = [(dt, kind) for dt in a.sample_eval_dtypes for kind in ("without_group_kl", "with_group_kl")]
    times: dict[tuple[str, str], list[float]] = {k: [] for k in keys}
    cpu: dict[tuple[str, str], list[float]] = {k: [] for k in keys}
    for _ in range(a.repeats):  # interleaved so drifting machine load hits every variant alike
        for dt, kind in keys:
            c0 = time.process_time()
            times[(dt, kind)].append(learners[dt].update(group if kind == "with_group_kl" else None)["update_time_s"])
            cpu[(dt, kind)].append(time.process_time() - c0)
    variants = {}
    first = learners[a.sample_eval_dtypes[0]]
    flop = sample_pass_flop(first.cfg, first.obs_dim, first.spec.n_cont, first.spec.n_disc)
    for dt in a.sample_eval_dtypes:
        learner = learners[dt]
        learner.profile = {}
        learner.update(group)
        profile = {k: round(v, 4) for k, v in learner.profile.items()}
        med = {kind: statistics.median(times[(dt, kind)]) for kind in ("without_group_kl", "with_group_kl")}
        med_cpu = {kind: statistics.median(cpu[(dt, kind)]) for kind in ("without_group_kl", "with_group_kl")}
        gflops = flop / profile["targets"] / 1e9
        variants[dt] = {
            "update_s_median": {k: round(v, 3) for k, v in med.items()},
            "update_s_all": {kind: [round(x, 3) for x in times[(dt, kind)]] for kind in med},
            "process_cpu_s_median": {k: round(v, 3) for k, v in med_cpu.items()},
            "group_kl_overhead_pct": round(100.0 * (med["with_group_kl"] / med["without_group_kl"] - 1.0), 2),
            "group_kl_overhead_pct_cpu": round(100.0 * (med_cpu["with_group_kl"] / med_cpu["without_group_kl"] - 1.0), 2),
            "profile_one_update_with_group_kl_s": profile,
            "sample_pass_gflop": round(flop / 1e9, 1),
            "sample_pass_gflops": round(gflops, 1),
            "sample_pass_share_of_peak": round(gflops / peak_before[dt.removesuffix("_fused_elu")], 3),
        }
    peak_after = matmul_peak_gflops(device=a.device)
    load_after = os.getloadavg()
    learner = learners[a.sample_eval_dtypes[0]]
    obs = np.zeros(6, np.float32)
    act_ms = {}
    for threads in (1, a.threads):  # vehicles act with 1 torch thread (Ray actors); 2 shows the contention cost
        torch.set_num_threads(threads)
        for _ in range(200):
            learner.act(obs)
        lat = []
        for _ in range(5000):
            t0 = time.perf_counter()
            learner.act(obs)
            lat.append(time.perf_counter() - t0)
        q = np.quantile(np.asarray(lat) * 1e3, [0.5, 0.99])
        act_ms[f"threads_{threads}"] = {"p50": round(float(q[0]), 4), "p99": round(float(q[1]), 4),
                                        "mean": round(float(np.mean(lat) * 1e3), 4)}
    def ratio_of(num: str, den: str) -> float | None:
        if {num, den} <= set(variants):
            med = {k: variants[k]["update_s_median"]["with_group_kl"] for k in (num, den)}
            return round(med[num] / med[den], 3)
        return None
    ratio = ratio_of("bfloat16", "float32")
    print(json.dumps({
        "benchmark": "learner_update", "device": a.device, "torch_threads": a.threads,
        "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
        "batch_size": a.batch_size, "num_batches": a.num_batches, "num_action_samples": a.samples,
        "hidden": a.hidden, "repeats": a.repeats, "sample_eval_chunk_rows": a.chunk_rows,
        "matmul_peak_gflops_before": peak_before, "matmul_peak_gflops_after": peak_after,
        "variants": variants, "ratio_bf16_over_fp32_with_group_kl": ratio,
        "ratio_fused_elu_over_bf16_with_group_kl": ratio_of("bfloat16_fused_elu", "bfloat16"),
        "paper_s": {"without_group_kl": 7.35, "with_group_kl": 8.03, "device": "NVIDIA RTX A1000"},
        "act_ms": act_ms,
        "loadavg_1_5_15_before": [round(x, 2) for x in load_before],
        "loadavg_1_5_15_after_updates": [round(x, 2) for x in load_after],
    }))


if __name__ == "__main__":
    main()
