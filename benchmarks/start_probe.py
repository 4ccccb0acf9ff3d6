"""How do the starting points of different seeds rate an earlier upshift? (JSON)

Every vehicle of a fleet starts from one StartingPoint: the clone of the shipped controller and a
critic warmed up on the clone's own rollouts (fleet_ray.agents.bc). The starting point is made
with the run's seed, so each seed's fleet inherits its critic's errors. This probe drives the
shipped controller over the hold-out route of benchmarks/learning.py (a synthesised s2_suburban
chain no vehicle trains on; never the evaluation route) and, at every state, compares the
starting critic's Q of an upshift with that of staying in gear, at the clone's mean torque:

- "early" states: the tuned table would upshift here, the shipped table stays (the direction in
  which all the headroom lies, docs/simulator.md), and an upshift is operable;
- "both stay" states: neither table upshifts, but an upshift is operable.

Reported per seed: the mean gap Q(up) - Q(stay) and the share of states where it is positive, the
clone's log p(up) - log p(stay), and the warm-up's own figures (losses, ensemble spread).

    python benchmarks/start_probe.py --out benchmarks/results/ensemble_start/start_probe_default.json
    python benchmarks/start_probe.py --override bc_steps=60000 agent.bc_critic_ensemble=3 --out ...

A starting point not in the cache is made first (minutes per seed at the quick preset).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learning import HOLDOUT_SEED  # noqa: E402

from fleet_ray.agents.learner import MPOLearner  # noqa: E402
from fleet_ray.agents.networks import one_hot  # noqa: E402
from fleet_ray.atomic import write_text_atomic  # noqa: E402
from fleet_ray.env import OEMController  # noqa: E402
from fleet_ray.env.environment import PowertrainEnv  # noqa: E402
from fleet_ray.env.oem import SHIPPED, tuned_calibration  # noqa: E402
from fleet_ray.fleet.run import initial_policy  # noqa: E402
from fleet_ray.routes.cycles import load_cycle  # noqa: E402
from fleet_ray.routes.scenarios import SUBURBAN  # noqa: E402
from fleet_ray.routes.synthesis import synthesize_cycles  # noqa: E402
from fleet_ray.train import CONF_DIR, to_run_config  # noqa: E402

UP, STAY = 2, 1  # gear action indices (down, stay, up)


def probe_seed(seed: int, preset: str, overrides: list[str]) -> dict[str, float]:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=[f"preset={preset}", "ray=serial", f"seed={seed}", *overrides]))
    start = initial_policy(cfg)
    route = synthesize_cycles(load_cycle(SUBURBAN), 1, HOLDOUT_SEED)[0]
    env = PowertrainEnv(route, cfg.env, randomize=False)
    learner = MPOLearner(env.observation_space, env.action_space, cfg.agent, seed=0)
    learner.load_policy_weights(start.policy)
    learner.load_critic_weights(start.critic)
    shipped, tuned = OEMController(cfg.env, SHIPPED), OEMController(cfg.env, tuned_calibration())
    obs, _ = env.reset(seed=0)
    states, shipped_gear, tuned_gear = [], [], []
    done = False
    while not done:
        action = shipped.act(obs)
        states.append(obs.copy())
        shipped_gear.append(action[1])
        tuned_gear.append(tuned.act(obs)[1])
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    s = torch.as_tensor(np.array(states), dtype=torch.float32)
    shipped_gear, tuned_gear = np.array(shipped_gear), np.array(tuned_gear)
    with torch.no_grad():
        mean, _, logits = learner.policy(s)
        logp = torch.log_softmax(logits.double(), -1).numpy()
        q = torch.stack([learner.critic(s, mean, one_hot(torch.full((len(s),), k), 3)) for k in range(3)], -1).numpy()
    up_ok = logp[:, UP] > -50.0  # masked (inoperable) actions have log-probability about -1e4
    out: dict[str, float] = {"states": float(len(s))}
    for name, where in (("early", (tuned_gear == UP) & (shipped_gear == STAY) & up_ok),
                        ("both_stay", (tuned_gear == STAY) & (shipped_gear == STAY) & up_ok)):
        gap = q[where, UP] - q[where, STAY]
        out.update({f"{name}_states": float(where.sum()), f"{name}_q_gap_up_stay": float(gap.mean()),
                    f"{name}_q_gap_positive": float((gap > 0).mean()),
                    f"{name}_logit_gap_up_stay": float(np.mean(logp[where, UP] - logp[where, STAY]))})
    out["q_stay_mean"] = float(q[:, STAY].mean())
    out.update({k: float(v) for k, v in start.report.items() if k.startswith("critic_warmup_")})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--override", nargs="*", default=[], help="Hydra overrides, e.g. agent.bc_critic_ensemble=3")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    torch.set_num_threads(1)
    result = {"benchmark": "start_probe", "preset": args.preset, "overrides": args.override,
              "command": " ".join(["python", "benchmarks/start_probe.py"] + sys.argv[1:]), "seeds": {}}
    for seed in args.seeds:
        result["seeds"][str(seed)] = r = probe_seed(seed, args.preset, args.override)
        print(f"seed {seed}: early Q(up)-Q(stay) {r['early_q_gap_up_stay']:+.3f} (positive {r['early_q_gap_positive']:.2f}), "
              f"both-stay {r['both_stay_q_gap_up_stay']:+.3f} (positive {r['both_stay_q_gap_positive']:.2f})",
              file=sys.stderr, flush=True)
        if args.out:
            write_text_atomic(args.out, json.dumps(result, indent=1))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
