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
    assert np.isnan(res["mc_self_agreement"])  # one rollout: no halves to compare
    res = probe_critic(learner, [probe], horizon=3, rollouts=2)
    assert 0.0 <= res["mc_self_agreement"] <= 1.0


def test_probe_states_are_fixed_and_each_has_a_gear_choice():
    from fleet_ray.agents.probe import critic_values, probe_states
    from fleet_ray.routes import load_cycle

    learner, _ = _learner_and_probe()
    route = load_cycle("truck_regional_delivery_18t")
    make = lambda: PowertrainEnv(route, randomize=False)  # noqa: E731
    a = probe_states(learner.policy, learner.spec, make, 6)
    b = probe_states(learner.policy, learner.spec, make, 6)
    assert 1 <= len(a) <= 6
    assert [p.obs.tolist() for p in a] == [p.obs.tolist() for p in b]
    assert len({p.env._k for p in a}) == len(a)  # distinct steps of the route
    for p in a:
        assert critic_values(learner, p.obs)[1].sum() >= 2


def test_a_run_reports_the_critic_probe_without_touching_learning(tmp_path, bc_cache):
    """fleet.critic_probe_every: finite probe columns on the routes it names, NaN elsewhere, in the
    metrics table and TensorBoard; the learning itself is the same as with the probe off."""
    import dataclasses

    import pandas as pd

    from fleet_ray.fleet import run
    from fleet_config import tb_tags, tiny_config

    cfg = tiny_config("individual", bc_cache, num_routes=2, size=1, scenario="s2_suburban")
    # a clone that drives (the tiny default, 400 states, never leaves first gear: no state has a choice)
    cfg = dataclasses.replace(cfg, bc_steps=2000, bc_epochs=4, agent=dataclasses.replace(cfg.agent, bc_critic_steps=50))
    on = dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, critic_probe_every=2, critic_probe_states=3,
                                                              critic_probe_horizon=10, critic_probe_rollouts=1))
    off = dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, critic_probe_every=0))
    run(on, tmp_path / "on", quiet=True)
    run(off, tmp_path / "off", quiet=True)
    m_on = pd.read_parquet(tmp_path / "on" / "metrics.parquet").sort_values("route_idx")
    m_off = pd.read_parquet(tmp_path / "off" / "metrics.parquet").sort_values("route_idx")
    probe_cols = ["probe_sign_agreement", "probe_gap_mae", "probe_critic_bias", "probe_mc_self_agreement"]
    assert m_on[probe_cols].iloc[0].isna().all()  # route 0: (0 + 1) % 2 != 0
    assert m_on[["probe_gap_mae", "probe_critic_bias"]].iloc[1].notna().all()  # route 1 probed
    assert m_off[probe_cols].isna().all().all()
    cols = ["reward_per_step", "mpg", "accel_rmse", "shifts_per_km", "fuel_g"]
    pd.testing.assert_frame_equal(m_on[cols].reset_index(drop=True), m_off[cols].reset_index(drop=True))
    assert "vehicle_0/critic_probe/critic_bias" in tb_tags(tmp_path / "on" / "tb")


def test_bad_critic_probe_settings_are_refused_by_name():
    import pytest

    from fleet_ray.config import FleetConfig
    from fleet_ray.validation import ConfigError

    with pytest.raises(ConfigError, match=r"fleet.critic_probe_every=-1: expected an integer >= 0 \(0 = off\)"):
        FleetConfig(critic_probe_every=-1)
    with pytest.raises(ConfigError, match=r"fleet.critic_probe_rollouts=0: expected an integer >= 1"):
        FleetConfig(critic_probe_rollouts=0)


def test_torque_probe_pairs_the_rollouts_and_scores_the_cut_against_the_critic():
    """With horizon 1 the Monte-Carlo gap is the one-step reward difference plus gamma times the
    difference of V at the two next states, exactly; the paired rollouts agree with themselves; the
    critic's gap is its own Q at the cut torque minus at the policy's mean."""
    import torch

    from fleet_ray.agents.networks import one_hot
    from fleet_ray.agents.probe import _v, probe_torque
    learner, probe = _learner_and_probe(speed=15.0)
    res = probe_torque(learner, [probe], cut=0.5, horizon=1, rollouts=2)
    row = res["probes"][0]
    with torch.no_grad():
        o = torch.as_tensor(probe.obs, dtype=torch.float32)[None]
        mean, _, logits = learner.policy(o)
    g = int(logits[0].argmax())
    base = mean[0].clamp(-1.0, 1.0).numpy()
    torque = learner.spec.to_env(base, g)[0]
    cut, _ = learner.spec.from_env((torque * 0.5, g))
    by_hand = []
    for a in (cut, base):
        env = copy.deepcopy(probe.env)
        obs, r, *_ = env.step(learner.spec.to_env(a, g))
        by_hand.append(r + learner.cfg.gamma * _v(learner, obs))
    assert np.isclose(row["mc_gap"], by_hand[0] - by_hand[1], atol=1e-5)
    assert res["mc_self_agreement"] == 1.0  # horizon 1: no policy draw, the halves are equal
    with torch.no_grad():
        q = learner.critic(o.expand(2, -1), torch.as_tensor(np.stack([base, cut])), one_hot(torch.full((2,), g), 3))
    assert np.isclose(row["critic_gap"], float(q[1] - q[0]), atol=1e-6)
    assert res["num_gaps"] == 1 and res["sign_agreement"] in (0.0, 1.0)
