"""Wall time of one group-policy update (paper Section 4.4, Fig. comptime) for N agents, with the
paper's component breakdown, the bytes exchanged per sync, the minibatch-vs-whole-batch fit, and
one IMPALA central update (MPO learner on the pooled data). Prints one JSON object.

    python benchmarks/group_update.py            # paper scale: 300 its, B=3072, 3x256, M=30; 2 threads
    python benchmarks/group_update.py --agents 1 2 4 --states 256 --iterations 20 --hidden 32 32 \\
        --samples 4 --minibatch 256 --compare-agents 4 --impala-batch-size 96 --impala-batches 2 --repeats 1
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

from fleet_ray.agents import MPOConfig
from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet
from fleet_ray.core import AgentContribution
from fleet_ray.env.environment import OBS_HIGH, OBS_LOW
from fleet_ray.sharing import CentralLearner, GroupPolicyLearner, SharingConfig
from fleet_ray.timing import matmul_peak_gflops

OBS = gym.spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
ACT = gym.spaces.Tuple((gym.spaces.Box(-18e3, 18e3, (1,), np.float32), gym.spaces.Discrete(3)))
COMPONENTS = ("t_batch_sampling_s", "t_agent_targets_s", "t_advantage_weights_s", "t_loss_s", "t_backward_s",
              "t_optimizer_step_s", "t_diagnostics_s", "t_total_s")


def contributions(n: int, b: int, hidden: list[int]) -> list[AgentContribution]:
    """N agents with their own random networks and B states each from the environment's box."""
    spec, out = ActionSpec.from_space(ACT), []
    for i in range(n):
        torch.manual_seed(1000 + i)
        rng = np.random.default_rng(i)
        out.append(AgentContribution(i, PolicyNet(OBS, spec, hidden).state_dict(), CriticNet(OBS, spec, hidden).state_dict(),
                                     rng.uniform(OBS_LOW, OBS_HIGH, (b, OBS_LOW.size)).astype(np.float32)))
    return out


def group_update(cs: list[AgentContribution], a: argparse.Namespace, minibatch: int) -> dict[str, float]:
    cfg = SharingConfig(regression_iterations=a.iterations, states_per_agent=a.states, num_action_samples=a.samples,
                        minibatch_size=minibatch, device=a.device, fused_elu=a.elu == "fused")
    return GroupPolicyLearner(OBS, ACT, a.hidden, cfg, seed=0).update(cs)[1]


def fill(central: CentralLearner, n: int, episode_len: int = 200, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(OBS_LOW, OBS_HIGH, (n + 1, OBS_LOW.size)).astype(np.float32)
    central.ingest({"obs": obs[:-1], "next_obs": obs[1:], "a_cont": rng.uniform(-1, 1, (n, 1)).astype(np.float32),
                    "a_disc": rng.integers(0, 3, n), "reward": rng.standard_normal(n).astype(np.float32),
                    "terminated": np.zeros(n, bool), "truncated": np.arange(n) % episode_len == episode_len - 1,
                    "logp": np.full(n, -1.5, np.float32)})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", type=int, nargs="+", default=[1, 2, 5, 10, 15, 20])
    p.add_argument("--states", type=int, default=3072, help="B states per agent")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256, 256])
    p.add_argument("--samples", type=int, default=30, help="M actions for V_i(s)")
    p.add_argument("--minibatch", type=int, default=3072, help="states per regression step (0: whole pool)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--compare-agents", type=int, default=20, help="N for the minibatch vs whole-batch fit (0: skip)")
    p.add_argument("--impala-batches", type=int, default=20, help="0: skip the IMPALA central update")
    p.add_argument("--impala-batch-size", type=int, default=3072)
    p.add_argument("--impala-repeats", type=int, default=2)
    p.add_argument("--elu", choices=["fused", "eager"], default="fused",
                   help="fused: the bf16 passes' ELUs compiled (sharing.fused_elu, agent.fused_elu for the IMPALA "
                        "update: preset=paper's setting); eager: F.elu (the other presets')")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    peak_before = matmul_peak_gflops(device=a.device)
    pools = {n: contributions(n, a.states, a.hidden) for n in a.agents}
    group_update(pools[a.agents[0]], a, a.minibatch)  # warm-up (allocator, kernels)
    runs: dict[int, list[dict[str, float]]] = {n: [] for n in a.agents}
    for _ in range(a.repeats):  # round-robin so drifting machine load hits every N alike
        for n in a.agents:
            runs[n].append(group_update(pools[n], a, a.minibatch))
    per_n = {}
    for n, ds in runs.items():
        per_n[str(n)] = {k: round(statistics.median(d[k] for d in ds), 4) for k in COMPONENTS}
        per_n[str(n)].update(t_total_s_all=[round(d["t_total_s"], 3) for d in ds],
                             bytes_received_per_agent=int(ds[0]["bytes_received_per_agent"]),
                             bytes_received=int(ds[0]["bytes_received"]), bytes_sent=int(ds[0]["bytes_sent"]),
                             final_loss_per_agent=round(ds[0]["final_loss_per_agent"], 5),
                             kl_group_agent_mean=round(ds[0]["kl_group_agent_mean"], 5))
    n_lo, n_hi = min(a.agents), max(a.agents)
    t_lo, t_hi = per_n[str(n_lo)]["t_total_s"], per_n[str(n_hi)]["t_total_s"]
    out = {"benchmark": "group_update", "device": a.device, "torch_threads": a.threads,
           "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
           "states_per_agent": a.states, "iterations": a.iterations, "hidden": a.hidden, "num_action_samples": a.samples,
           "minibatch_size": a.minibatch, "repeats": a.repeats, "per_agents": per_n,
           f"ratio_t{n_hi}_over_t{n_lo}": round(t_hi / t_lo, 3),
           "growth_per_added_agent_pct": round(100.0 * (t_hi / t_lo - 1.0) / max(1, n_hi - n_lo), 2),
           "paper": {"growth_per_added_agent_pct": 25, "ratio_t20_over_t1": 5.75, "device": "NVIDIA RTX A1000"},
           "bytes_per_agent_per_sync": {"received_from_agent": per_n[str(n_lo)]["bytes_received_per_agent"],
                                        "sent_to_agent": per_n[str(n_lo)]["bytes_sent"]}}
    if a.compare_agents:
        cs = pools.get(a.compare_agents) or contributions(a.compare_agents, a.states, a.hidden)
        fit = {}
        for name, mb in (("minibatch", a.minibatch), ("whole_batch", 0)):
            d = group_update(cs, a, mb)
            kls = [d[f"kl_group_agent_{c.vehicle_id}"] for c in cs]
            fit[name] = {"rows_per_step": int(d["minibatch_size"]), "t_total_s": round(d["t_total_s"], 3),
                         "final_loss": round(d["final_loss"], 5), "kl_group_agent_mean": round(d["kl_group_agent_mean"], 5),
                         "kl_group_agent_max": round(d["kl_group_agent_max"], 5), "kl_per_agent": [round(k, 5) for k in kls]}
        fit["final_loss_rel_diff"] = round(fit["minibatch"]["final_loss"] / fit["whole_batch"]["final_loss"] - 1.0, 6)
        fit["kl_mean_rel_diff"] = round(fit["minibatch"]["kl_group_agent_mean"] / fit["whole_batch"]["kl_group_agent_mean"]
                                        - 1.0, 4)
        out["minibatch_vs_whole_batch"] = {"agents": a.compare_agents, **fit}
    if a.impala_batches:
        mcfg = MPOConfig(hidden_sizes=a.hidden, batch_size=a.impala_batch_size, num_batches=a.impala_batches,
                         num_action_samples=a.samples, device=a.device, min_replay_size=a.impala_batch_size,
                         sample_eval_dtype="auto", fused_elu=a.elu == "fused")  # as preset=paper runs it
        central = CentralLearner(OBS, ACT, mcfg, seed=0)
        fill(central, max(20 * a.impala_batch_size, 4 * a.impala_batch_size))
        central.learner.update(num_batches=1)  # warm-up
        times = []
        for _ in range(a.impala_repeats):
            t0 = time.perf_counter()
            central.update()
            times.append(time.perf_counter() - t0)
        t_imp = statistics.median(times)
        out["impala_central_update"] = {"batches": a.impala_batches, "batch_size": a.impala_batch_size,
                                        "t_total_s": round(t_imp, 3), "t_total_s_all": [round(t, 3) for t in times]}
        if "10" in per_n:
            out["ratio_group_n10_over_impala"] = round(per_n["10"]["t_total_s"] / t_imp, 3)
    out["matmul_peak_gflops_before"], out["matmul_peak_gflops_after"] = peak_before, matmul_peak_gflops(device=a.device)
    out["eval_dtype"], out["regression_dtype"] = SharingConfig.eval_dtype, SharingConfig.regression_dtype
    out["impala_sample_eval_dtype"] = "auto"
    out["elu"] = a.elu
    print(json.dumps(out))


if __name__ == "__main__":
    main()
