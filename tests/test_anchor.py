"""The anchor trust region and the transmission rules (docs/learner.md): a wrong critic cannot trap the policy.

The collapse of issue "Learning that pays off" was MPO following a critic that was wrong about
gear actions until the greedy policy hunted and then stayed in gear 1. Here the critic is made
wrong on purpose, and fixed: it rates every downshift +5 above the alternatives (the trap's
direction). Without the transmission's rules and the anchor the greedy policy hunts into the trap
within a few updates (the test shows it can fail); with the defaults it still drives like the clone.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from fleet_ray.agents import MPOConfig, MPOLearner
from fleet_ray.agents.bc import clone_oem_policy
from fleet_ray.agents.mpo import anchor_kl_loss
from fleet_ray.env import EnvConfig, evaluate, make_env
from fleet_ray.routes import load_cycle

CFG = MPOConfig(hidden_sizes=[64, 64], batch_size=240, num_batches=10, num_action_samples=10, bc_critic_steps=0,
                min_replay_size=240)
UPDATES = 20
# The transmission's reversal inhibit also stops the hunting trap (docs/simulator.md); off here, so
# that the test shows what the anchor alone does.
ENV = EnvConfig(shift_reversal_inhibit_s=0.0)


class DownshiftLovingCritic(nn.Module):
    """Q(s, a) = 5 if the gear action is a downshift else 0 (no parameters: it never learns)."""

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return obs

    def score(self, states: torch.Tensor, a_cont: torch.Tensor, a_disc_onehot: torch.Tensor,
              hidden_dtype: torch.dtype | None = None, fused_elu: bool = False) -> torch.Tensor:
        return 5.0 * a_disc_onehot[..., 0]

    def score_samples(self, obs: torch.Tensor, a_cont: torch.Tensor, a_disc: torch.Tensor, chunk_rows: int,
                      hidden_dtype: torch.dtype | None = None, fused_elu: bool = False) -> torch.Tensor:
        return 5.0 * (a_disc == 0).float()

    def forward(self, obs: torch.Tensor, a_cont: torch.Tensor, a_disc_onehot: torch.Tensor,
                hidden_dtype: torch.dtype | None = None, fused_elu: bool = False) -> torch.Tensor:
        return self.score(self.encode(obs), a_cont, a_disc_onehot)


def test_anchor_loss_is_zero_gradient_inside_and_pulls_outside():
    mean, std = torch.zeros(4, 1, requires_grad=True), torch.full((4, 1), 0.1)
    logits = torch.zeros(4, 3, requires_grad=True)
    a_mean, a_std, a_logits = torch.full((4, 1), 0.5), torch.full((4, 1), 0.1), torch.tensor([[0.0, 3.0, 0.0]] * 4)
    mask = torch.ones(4)
    loss, d = anchor_kl_loss(mean, std, logits, a_mean, a_std, a_logits, torch.tensor(2.0), torch.tensor(3.0),
                             0.01, 0.02, mask)
    assert d["kl_anchor_c"] == pytest.approx(0.5 * (0.5 / 0.1) ** 2)  # KL of two Gaussians, same std
    loss.backward()
    assert mean.grad.sum() < 0  # pulled towards the anchor's mean (0.5)
    assert logits.grad[:, 1].sum() < 0  # towards the anchor's favourite gear action
    off, d_off = anchor_kl_loss(mean, std, logits, a_mean, a_std, a_logits, torch.tensor(2.0), torch.tensor(3.0),
                                0.0, 0.0, mask)
    assert float(off.detach()) == 0.0 and d_off == {}


def _drive_with_wrong_critic(weights, cfg: MPOConfig, route, monkeypatch, env_cfg: EnvConfig = ENV) -> tuple[dict, dict]:
    import fleet_ray.agents.learner as learner_module

    polyak = learner_module._polyak
    # the fixed critic has no parameters to track; the target policy's update is untouched
    monkeypatch.setattr(learner_module, "_polyak",
                        lambda t, o, r: None if isinstance(t, DownshiftLovingCritic) else polyak(t, o, r))
    env = make_env(route, env_cfg, randomize=True, seed=0)
    learner = MPOLearner(env.observation_space, env.action_space, cfg, seed=0)
    learner.load_policy_weights(weights)
    learner.set_anchor(weights)
    learner.target_critic = DownshiftLovingCritic()
    obs, _ = env.reset(seed=0)
    for _ in range(1000):
        action, logp = learner.act(obs)
        nxt, r, term, trunc, _ = env.step(action)
        learner.observe(obs, action, r, nxt, term, trunc, logp)
        obs = nxt if not (term or trunc) else env.reset()[0]
    diag = {}
    for _ in range(UPDATES):
        diag = learner.update()
    return evaluate(lambda o: learner.act(o, greedy=True)[0], route, env_cfg), diag


def test_a_wrong_critic_traps_plain_mpo_but_not_the_defaults(bc_cache, monkeypatch):
    start_point = clone_oem_policy(ENV, CFG, seed=0, cache_dir=bc_cache, num_steps=20_000, epochs=12)
    weights, report = start_point.policy, start_point.report
    route = load_cycle(report["eval_route"])
    start, start_shifts = report["clone_reward_per_step"], report["clone_shifts_per_km"]
    plain_cfg = dataclasses.replace(CFG, anchor_kl_continuous=0.0, anchor_kl_discrete=0.0)
    plain, _ = _drive_with_wrong_critic(weights, plain_cfg, route, monkeypatch)
    assert plain["reward_per_step"] < start - 0.05, (plain, start)  # the trap: the check can fail
    # the defaults: the transmission's reversal inhibit and rev-limit upshift on, the anchor at its bound
    # (the library's 0.3 and the quick and paper presets' wider 1.0)
    for cfg in (CFG, dataclasses.replace(CFG, anchor_kl_discrete=1.0)):
        held, diag = _drive_with_wrong_critic(weights, cfg, route, monkeypatch, EnvConfig())
        assert held["reward_per_step"] >= start - 0.02, (cfg.anchor_kl_discrete, held, start)
        assert held["shifts_per_km"] <= 3.0 * start_shifts + 1.0, (cfg.anchor_kl_discrete, held)
        assert np.isfinite(diag["alpha_anchor_d"]) and diag["alpha_anchor_d"] > 0.0
        assert diag["kl_anchor_d"] < 3.0 * cfg.anchor_kl_discrete, diag
