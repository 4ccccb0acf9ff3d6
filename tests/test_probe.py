"""The critic probe: Monte-Carlo returns per gear action against the critic (fleet_ray.agents.probe)."""
from __future__ import annotations

import copy

import numpy as np

from fleet_ray.agents import MPOConfig, MPOLearner
from fleet_ray.agents.networks import set_action_mask_index
from fleet_ray.agents.probe import Probe, mc_return, probe_critic
from fleet_ray.env import PowertrainEnv
from fleet_ray.env.environment import GEAR_ACTION_MASK_OBS
from fleet_ray.routes.route import Route

CFG = MPOConfig(hidden_sizes=[16], batch_size=64, num_action_samples=4)


def _learner_and_probe(speed: float = 15.0):
    env = PowertrainEnv(Route("flat", np.full(120, speed)), randomize=False)
    learner = MPOLearner(env.observation_space, env.action_space, CFG, seed=0)
    for net in (learner.policy, learner.target_policy):
        set_action_mask_index(net, GEAR_ACTION_MASK_OBS)
    obs, _ = env.reset(seed=0)
    return learner, Probe(copy.deepcopy(env), obs)


def test_mc_return_is_the_discounted_sum_of_the_rewards_actually_collected():
    learner, probe = _learner_and_probe()
    rng = np.random.default_rng(1)
    horizon = 5
    ret = mc_return(learner, probe, 1, horizon, 0.9, np.random.default_rng(1))
    # replay by hand with the same generator: the first action is the mean torque and "stay"
    env = copy.deepcopy(probe.env)
    learner.act_rng, saved = rng, learner.act_rng
    import torch
    with torch.no_grad():
        mean, _, _ = learner.policy(torch.as_tensor(probe.obs)[None])
    action, total, disc = learner.spec.to_env(mean[0].numpy(), 1), 0.0, 1.0
    for _ in range(horizon):
        obs, r, *_ = env.step(action)
        total, disc = total + disc * r, disc * 0.9
        action, _ = learner.act(obs)
    learner.act_rng = saved
    from fleet_ray.agents.probe import _v
    assert np.isclose(ret, total + disc * _v(learner, obs))
    assert probe.env._k == 0, "the snapshot itself is never stepped"


def test_probe_reports_gaps_only_for_operable_actions():
    learner, probe = _learner_and_probe(speed=0.0)  # standing in gear 1: neither shift is operable
    res = probe_critic(learner, [probe], horizon=3, rollouts=1)
    row = res["probes"][0]
    assert np.isnan(row["mc_q"][0]) and np.isnan(row["mc_q"][2]) and np.isfinite(row["mc_q"][1])
    assert res["num_gaps"] == 0 and np.isnan(res["sign_agreement"])
    learner, probe = _learner_and_probe(speed=15.0)
    res = probe_critic(learner, [probe], horizon=3, rollouts=1)
    assert res["num_gaps"] >= 1 and 0.0 <= res["sign_agreement"] <= 1.0
