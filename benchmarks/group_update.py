"""Wall time of one group-policy update (paper Section 4.4, Fig. comptime) for N agents, for each
contribution protocol side by side (sharing.contribution: `networks`, the paper's, where the
coordinator evaluates the agents' networks, and `values`, where each vehicle sends pi_i, Q_i(s, a_g)
and V_i(s) at its states), with the paper's component breakdown, the bytes per contribution, the
vehicle-side cost of the values (one agent's pass at --vehicle-threads), the minibatch-vs-whole-batch
fit, and one IMPALA central update (MPO learner on the pooled data). Prints one JSON object.

One update from a fresh learner is timed: a warm regression (sharing.warm_start) costs the same per
step, so its saving is fewer steps per update (--iterations).

    python benchmarks/group_update.py            # paper scale: 300 its, B=3072, 3x256, M=30; 2 threads
    python benchmarks/group_update.py --agents 1 2 4 --states 256 --iterations 20 --hidden 32 32 \\
        --samples 4 --minibatch 256 --compare-agents 4 --impala-batch-size 96 --impala-batches 2 --repeats 1
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time

import gymnasium as gym
import numpy as np
import torch

from fleet_ray.agents import MPOConfig
from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet
from fleet_ray.core import AgentContribution
from fleet_ray.env.environment import OBS_HIGH, OBS_LOW
from fleet_ray.sharing import CentralLearner, GroupPolicyLearner, SharingConfig
from fleet_ray.sharing.batched import agent_values
from fleet_ray.timing import machine, matmul_peak_gflops

OBS = gym.spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
ACT = gym.spaces.Tuple((gym.spaces.Box(-18e3, 18e3, (1,), np.float32), gym.spaces.Discrete(3)))
COMPONENTS = ("t_batch_sampling_s", "t_agent_targets_s", "t_advantage_weights_s", "t_loss_s", "t_backward_s",
              "t_optimizer_step_s", "t_diagnostics_s", "t_total_s")


MODES = ("networks", "values")


def contributions(n: int, b: int, hidden: list[int]) -> list[AgentContribution]:
    """N agents with their own random networks and B states each from the environment's box (networks)."""
    spec, out = ActionSpec.from_space(ACT), []
    for i in range(n):
        torch.manual_seed(1000 + i)
        rng = np.random.default_rng(i)
        out.append(AgentContribution(i, PolicyNet(OBS, spec, hidden).state_dict(), CriticNet(OBS, spec, hidden).state_dict(),
                                     rng.uniform(OBS_LOW, OBS_HIGH, (b, OBS_LOW.size)).astype(np.float32),
                                     sample_seed=2000 + i))
    return out


def sharing_config(a: argparse.Namespace, minibatch: int, mode: str = "values") -> SharingConfig:
    return SharingConfig(regression_iterations=a.iterations, states_per_agent=a.states, num_action_samples=a.samples,
                         minibatch_size=minibatch, device=a.device, fused_elu=a.elu == "fused",
                         value_action_sampling=a.value_sampling, contribution=mode)


def as_values(cs: list[AgentContribution], a: argparse.Namespace) -> tuple[list[AgentContribution], list[float]]:
    """The contributions as a vehicle sends them with sharing.contribution=values, and the seconds each
    vehicle's values pass took (its own networks at its B states, at --vehicle-threads)."""
    from fleet_ray.agents.networks import resolve_hidden_dtype

    cfg, spec, dev = sharing_config(a, a.minibatch), ActionSpec.from_space(ACT), torch.device(a.device)
    out, seconds = [], []
    threads = torch.get_num_threads()
    torch.set_num_threads(a.vehicle_threads)
    try:
        for c in cs:
            p, q = PolicyNet(OBS, spec, a.hidden).to(dev), CriticNet(OBS, spec, a.hidden).to(dev)
            p.load_state_dict(c.policy), q.load_state_dict(c.critic)
            t0 = time.perf_counter()
            values = agent_values(p, q, c.states, spec, cfg.value_action_sampling, cfg.num_action_samples, c.sample_seed,
                                  cfg.eval_chunk_rows, resolve_hidden_dtype(cfg.eval_dtype, dev), cfg.fused_elu)
            seconds.append(time.perf_counter() - t0)
            out.append(dataclasses.replace(c, policy=None, critic=None, values=values))
    finally:
        torch.set_num_threads(threads)
    return out, seconds


def group_update(cs: list[AgentContribution], a: argparse.Namespace, minibatch: int) -> dict[str, float]:
    return GroupPolicyLearner(OBS, ACT, a.hidden, sharing_config(a, minibatch), seed=0).update(cs)[1]


def fill(central: CentralLearner, n: int, episode_len: int = 200, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(OBS_LOW, OBS_HIGH, (n + 1, OBS_LOW.size)).astype(np.float32)
    central.ingest({"obs": obs[:-1], "next_obs": obs[1:], "a_cont": rng.uniform(-1, 1, (n, 1)).astype(np.float32),
                    "a_disc": rng.integers(0, 3, n), "reward": rng.standard_normal(n).astype(np.float32),
                    "terminated": np.zeros(n, bool), "truncated": np.arange(n) % episode_len == episode_len - 1,
                    "logp": np.full(n, -1.5, np.float32)})


def progress(t0: float, what: str) -> None:
    """One line on stderr per phase (stdout holds only the JSON): a long run shows where it is."""
    print(f"group_update [{time.perf_counter() - t0:7.1f} s] {what}", file=sys.stderr, flush=True)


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
    p.add_argument("--contributions", nargs="+", choices=MODES, default=list(MODES),
                   help="the protocols to time side by side (sharing.contribution)")
    p.add_argument("--vehicle-threads", type=int, default=1, help="torch threads of the vehicle-side values pass "
                   "(agent.torch_threads, 1 in every preset)")
    p.add_argument("--value-sampling", choices=["uniform", "policy"], default="policy",
                   help="sharing.value_action_sampling (policy: the fleet's configuration)")
    p.add_argument("--peak-n", type=int, default=4096, help="size of the matrix products of the machine's peak "
                   "GFLOP/s printed before and after (0: skip; a bf16 product is emulated, and slow, on CPUs without it)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    t_start = time.perf_counter()
    progress(t_start, f"agents {a.agents}, {a.states} states each, {a.iterations} regression steps, "
                      f"hidden {a.hidden}, M={a.samples}, protocols {a.contributions}")
    peak = (lambda: matmul_peak_gflops(n=a.peak_n, device=a.device)) if a.peak_n else (lambda: None)
    peak_before = peak()
    pools = {n: contributions(n, a.states, a.hidden) for n in a.agents}
    value_pass: list[float] = []
    by_mode: dict[str, dict[int, list[AgentContribution]]] = {"networks": pools}
    if "values" in a.contributions:
        by_mode["values"] = {}
        for n in a.agents:
            by_mode["values"][n], secs = as_values(pools[n], a)
            value_pass += secs
        progress(t_start, f"values computed for {sum(a.agents)} agents (median {statistics.median(value_pass):.3f} s each)")
    group_update(by_mode[a.contributions[0]][a.agents[0]], a, a.minibatch)  # warm-up (allocator, kernels)
    runs = {m: {n: [] for n in a.agents} for m in a.contributions}
    for _ in range(a.repeats):  # round-robin so drifting machine load hits every N and protocol alike
        for n in a.agents:
            for m in a.contributions:
                runs[m][n].append(group_update(by_mode[m][n], a, a.minibatch))
                progress(t_start, f"repeat {_ + 1}/{a.repeats}: N={n} {m}: {runs[m][n][-1]['t_total_s']:.3f} s")
    n_lo, n_hi = min(a.agents), max(a.agents)
    modes = {}
    for m in a.contributions:
        per_n = {}
        for n, ds in runs[m].items():
            per_n[str(n)] = {k: round(statistics.median(d[k] for d in ds), 4) for k in COMPONENTS}
            per_n[str(n)].update(t_total_s_all=[round(d["t_total_s"], 3) for d in ds],
                                 bytes_received_per_agent=int(ds[0]["bytes_received_per_agent"]),
                                 bytes_received=int(ds[0]["bytes_received"]), bytes_sent=int(ds[0]["bytes_sent"]),
                                 final_loss_per_agent=round(ds[0]["final_loss_per_agent"], 5),
                                 kl_group_agent_mean=round(ds[0]["kl_group_agent_mean"], 5))
        t_lo, t_hi = per_n[str(n_lo)]["t_total_s"], per_n[str(n_hi)]["t_total_s"]
        modes[m] = {"per_agents": per_n, f"ratio_t{n_hi}_over_t{n_lo}": round(t_hi / t_lo, 3),
                    "growth_per_added_agent_pct": round(100.0 * (t_hi / t_lo - 1.0) / max(1, n_hi - n_lo), 2),
                    "bytes_per_contribution": per_n[str(n_lo)]["bytes_received_per_agent"]}
    if value_pass:
        modes["values"]["vehicle_value_pass_s"] = {"median": round(statistics.median(value_pass), 4),
                                                   "min": round(min(value_pass), 4), "max": round(max(value_pass), 4),
                                                   "agents_timed": len(value_pass), "torch_threads": a.vehicle_threads}
    out = {"benchmark": "group_update", "device": a.device, "torch_threads": a.threads,
           "machine": machine(), "torch": torch.__version__,
           "states_per_agent": a.states, "iterations": a.iterations, "hidden": a.hidden, "num_action_samples": a.samples,
           "value_action_sampling": a.value_sampling, "minibatch_size": a.minibatch, "repeats": a.repeats,
           "contributions": modes,
           "bytes_per_contribution": {m: modes[m]["bytes_per_contribution"] for m in a.contributions},
           "bytes_sent_to_agent": modes[a.contributions[0]]["per_agents"][str(n_lo)]["bytes_sent"],
           "paper": {"growth_per_added_agent_pct": 25, "ratio_t20_over_t1": 5.75, "device": "NVIDIA RTX A1000"}}
    if a.compare_agents:
        cs = by_mode[a.contributions[-1]].get(a.compare_agents)
        if cs is None:
            cs = contributions(a.compare_agents, a.states, a.hidden)
            cs = as_values(cs, a)[0] if a.contributions[-1] == "values" else cs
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
        out["minibatch_vs_whole_batch"] = {"agents": a.compare_agents, "contribution": a.contributions[-1], **fit}
    if a.impala_batches:
        mcfg = MPOConfig(hidden_sizes=a.hidden, batch_size=a.impala_batch_size, num_batches=a.impala_batches,
                         num_action_samples=a.samples, device=a.device, min_replay_size=a.impala_batch_size,
                         sample_eval_dtype="auto", fused_elu=a.elu == "fused")  # as preset=paper runs it
        central = CentralLearner(OBS, ACT, mcfg, seed=0)
        fill(central, max(20 * a.impala_batch_size, 4 * a.impala_batch_size))
        central.learner.update(num_batches=1)  # warm-up
        progress(t_start, f"IMPALA central update: {a.impala_batches} batches of {a.impala_batch_size}, "
                          f"{a.impala_repeats} repeats")
        times = []
        for _ in range(a.impala_repeats):
            t0 = time.perf_counter()
            central.update()
            times.append(time.perf_counter() - t0)
        t_imp = statistics.median(times)
        out["impala_central_update"] = {"batches": a.impala_batches, "batch_size": a.impala_batch_size,
                                        "t_total_s": round(t_imp, 3), "t_total_s_all": [round(t, 3) for t in times]}
        for m in a.contributions:
            if "10" in modes[m]["per_agents"]:
                modes[m]["ratio_group_n10_over_impala"] = round(modes[m]["per_agents"]["10"]["t_total_s"] / t_imp, 3)
    out["matmul_peak_gflops_before"], out["matmul_peak_gflops_after"] = peak_before, peak()
    out["eval_dtype"], out["regression_dtype"] = SharingConfig.eval_dtype, SharingConfig.regression_dtype
    out["impala_sample_eval_dtype"] = "auto"
    out["elu"] = a.elu
    print(json.dumps(out))


if __name__ == "__main__":
    main()
