"""Regression: hybrid MPO started from the OEM clone must not collapse the gear policy in its first route.

Before the data-fitted observation normalisation (docs/learner.md, "Observation normalisation") the
critic could not resolve A / A_des (bounds +-6 m/s^2 squeezed them to ~0.05), learned that less torque
and fewer upshifts are always better, and one 2,500 s route of MPO (4 updates x 20 batches of 512)
turned the greedy policy into up/down hunting (~500 shifts/km, reward/step -0.51 vs -0.19 at the start).
"""
from __future__ import annotations

import numpy as np

from fleet_ray.agents import MPOLearner
from fleet_ray.agents.bc import clone_oem_policy
from fleet_ray.agents.config import MPOConfig
from fleet_ray.env import PowertrainEnv
from fleet_ray.env.config import EnvConfig
from fleet_ray.routes.config import ScenarioConfig
from fleet_ray.routes.scenarios import build_scenario

ROUTE_S = 2500.0
UPDATE_EVERY = 1250  # steps (625 s, the quick preset's update interval)



def greedy_rollout(learner: MPOLearner, route, env_cfg: EnvConfig) -> dict[str, float]:
    """Greedy policy on the deterministic evaluation route: reward/step, shifts/km, highest gear."""
    env = PowertrainEnv(route, env_cfg, randomize=False)
    obs, _ = env.reset(seed=0)
    total, steps, shifts, dist, top = 0.0, 0, 0, 0.0, 1
    done = False
    while not done:
        gear = int(obs[3])
        obs, reward, terminated, truncated, info = env.step(learner.act(obs, greedy=True)[0])
        total, steps, dist = total + reward, steps + 1, dist + info["distance_m"]
        shifts += int(info["gear"] != gear)
        top = max(top, int(info["gear"]))
        done = terminated or truncated
    return {"reward_per_step": total / steps, "shifts_per_km": shifts / max(dist / 1000.0, 1e-9),
            "top_gear": float(top)}


def test_mpo_from_oem_clone_keeps_driving(tmp_path):
    env_cfg = EnvConfig()
    cfg = MPOConfig(hidden_sizes=[128, 128, 128], batch_size=512, num_batches=20, num_action_samples=10,
                    min_replay_size=512, bc_critic_steps=1000)
    start = clone_oem_policy(env_cfg, cfg, seed=0, cache_dir=tmp_path, num_steps=20_000, epochs=20)
    weights = start.policy
    scenario = build_scenario(ScenarioConfig(name="s2_suburban", route_length_s=ROUTE_S, n_synth_routes=20), 1)
    probe = PowertrainEnv(scenario.eval_route, env_cfg, randomize=False)
    learner = MPOLearner(probe.observation_space, probe.action_space, cfg, seed=0)
    learner.load_policy_weights(weights)
    learner.load_critic_weights(start.critic)  # as a Vehicle starts: the warmed-up critic and the anchor
    learner.set_anchor(weights)
    start = greedy_rollout(learner, scenario.eval_route, env_cfg)
    # the clone drives: the shipped controller scores -0.286 with the tuned reward (docs/simulator.md);
    # an untrained policy about -0.37
    assert start["top_gear"] >= 6 and start["reward_per_step"] > -0.30, start

    rng = np.random.default_rng(0)
    env = PowertrainEnv(scenario.sample_training_route(0, rng), env_cfg, randomize=True)
    obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
    steps = int(round(ROUTE_S / env_cfg.dt))
    updates = 0
    for k in range(steps):
        action, logp = learner.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        truncated = truncated or k == steps - 1
        learner.observe(obs, action, reward, next_obs, terminated, truncated, logp)
        obs = env.reset(seed=int(rng.integers(2**31 - 1)))[0] if (terminated or truncated) else next_obs
        if (k + 1) % UPDATE_EVERY == 0:
            out = learner.update()
            updates += int(out["skipped_update"] == 0.0)
    assert updates == 4

    after = greedy_rollout(learner, scenario.eval_route, env_cfg)
    # Stated margins: reward/step within 0.03 of the start (broken: -0.51 vs -0.19), shifting at most
    # 3x the start + 2 per km (broken: ~500/km), and the greedy policy still upshifts past gear 5.
    assert after["reward_per_step"] >= start["reward_per_step"] - 0.03, (start, after)
    assert after["shifts_per_km"] <= 3.0 * start["shifts_per_km"] + 2.0, (start, after)
    assert after["top_gear"] >= 6, (start, after)
