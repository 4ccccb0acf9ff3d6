"""GroupPolicyLearner: the agent pass = plain module calls, convergence, advantage weighting, checkpoints."""
import io
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from fleet_ray.agents.networks import ActionSpec, CriticNet, PolicyNet, one_hot
from fleet_ray.core import AgentContribution, state_dict_nbytes
from fleet_ray.sharing import GroupPolicyLearner, SharingConfig
from fleet_ray.sharing.batched import agent_targets, load_agent, sample_value_actions, value_generator
from fleet_ray.validation import ConfigError

OBS = gym.spaces.Box(np.array([0, -3, -3, 1, -3, 1], np.float32), np.array([30, 3, 3, 10, 3, 10], np.float32))
ACT = gym.spaces.Tuple((gym.spaces.Box(-18e3, 18e3, (1,), np.float32), gym.spaces.Discrete(3)))
SPEC = ActionSpec.from_space(ACT)



def random_contribution(i: int, hidden: list[int], b: int, rng: np.random.Generator) -> AgentContribution:
    torch.manual_seed(100 + i)
    pol, crit = PolicyNet(OBS, SPEC, hidden).state_dict(), CriticNet(OBS, SPEC, hidden).state_dict()
    for sd in (pol, crit):  # agents with their own obs normalisation buffers
        sd["obs_centre"] = sd["obs_centre"] + torch.as_tensor(rng.normal(0, 1, 6), dtype=torch.float32)
        sd["obs_half"] = sd["obs_half"] * float(rng.uniform(0.5, 2.0))
    states = rng.uniform(OBS.low, OBS.high, (b, 6)).astype(np.float32)
    return AgentContribution(i, pol, crit, states)


def constant_policy(hidden: list[int], mean: float, std: float, logits: list[float]) -> dict[str, torch.Tensor]:
    """A PolicyNet whose outputs do not depend on the state: zero torso, heads = their biases."""
    net = PolicyNet(OBS, SPEC, hidden)
    with torch.no_grad():
        for p in net.torso.parameters():
            p.zero_()
        for head in (net.mean_head, net.std_head, net.logit_head):
            head.weight.zero_()
        net.mean_head.bias.fill_(math.atanh(mean))
        net.std_head.bias.fill_(math.log(math.expm1(std - 1e-3)))
        net.logit_head.bias.copy_(torch.tensor(logits))
    return net.state_dict()


def torque_critic(hidden: list[int], scale: float) -> dict[str, torch.Tensor]:
    """Q(s, a) = scale * g(a_torque) with g increasing and odd: higher torque is better."""
    net = CriticNet(OBS, SPEC, hidden)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.torso[0].weight[0, 6] = 1.0  # unit 0 <- the normalised torque
        net.torso[1].weight.fill_(1.0)  # layer norm gain
        for layer in list(net.torso)[3:]:
            if isinstance(layer, torch.nn.Linear):
                layer.weight[0, 0] = 1.0
        net.q_head.weight[0, 0] = scale
    return net.state_dict()


def group_outputs(learner: GroupPolicyLearner, states: np.ndarray):
    with torch.no_grad():
        mean, std, logits = learner.net(torch.as_tensor(states))
    return mean.mean().item(), std.mean().item(), torch.softmax(logits, -1).mean(0)


@pytest.mark.parametrize("mode,dtype,chunk_rows", [("uniform", None, 20), ("policy", None, 20), ("policy", None, 8),
                                                   ("policy", None, 40), ("uniform", torch.bfloat16, 20)])
def test_chunked_agent_pass_equals_the_plain_module_calls(mode, dtype, chunk_rows):
    """agent_targets (chunked policy and Q_i(s, a_g) calls, V_i through score_samples) equals plain calls of
    the modules per sample in float32; with the critics' hidden layers in bf16 (sharing.eval_dtype) Q and
    V stay within bf16's error of it. chunk_rows 20: one slice of 17 states, one sample per call; 8: three
    slices of an agent's states, each encoded once; 40: two samples per call (the states broadcast)."""
    tol = 1e-5 if dtype is None else 2e-2
    hidden, n, b, m = [32, 32], 3, 17, 5
    rng = np.random.default_rng(0)
    cs = [random_contribution(i, hidden, b, rng) for i in range(n)]
    pt, ct = PolicyNet(OBS, SPEC, hidden), CriticNet(OBS, SPEC, hidden)
    for i, c in enumerate(cs):
        s = torch.as_tensor(c.states)
        got = agent_targets(load_agent(pt, c.policy, "policy"), load_agent(ct, c.critic, "critic"), s, SPEC, mode, m,
                            value_generator(3 + i), chunk_rows=chunk_rows, hidden_dtype=dtype)
        p, q = PolicyNet(OBS, SPEC, hidden), CriticNet(OBS, SPEC, hidden)
        p.load_state_dict(c.policy), q.load_state_dict(c.critic)
        with torch.no_grad():
            mean, std, logits = p(s)
            a_cont, a_disc = sample_value_actions(SPEC, mode, m, mean, std, logits, value_generator(3 + i))
            q_g = q(s, mean, one_hot(logits.argmax(-1), 3))
            v = torch.stack([q(s, a_cont[j], one_hot(a_disc[j], 3)) for j in range(m)]).mean(0)
        assert torch.allclose(got.mean, mean, atol=1e-5) and torch.allclose(got.std, std, atol=1e-5)
        assert torch.allclose(got.logits, logits, atol=1e-5)
        assert torch.allclose(got.q_greedy, q_g, atol=tol) and torch.allclose(got.v, v, atol=tol)


def test_equal_agents_give_that_policy():
    hidden = [16]
    pol = constant_policy(hidden, 0.4, 0.3, [0.5, -1.0, 1.5])
    crit = CriticNet(OBS, SPEC, hidden).state_dict()
    rng = np.random.default_rng(1)
    cs = [AgentContribution(i, pol, crit, rng.uniform(OBS.low, OBS.high, (64, 6)).astype(np.float32)) for i in range(3)]
    learner = GroupPolicyLearner(OBS, ACT, hidden, SharingConfig(regression_iterations=400, group_lr=1e-2,
                                                                 minibatch_size=64), seed=0)
    group, diag = learner.update(cs)
    mean, std, probs = group_outputs(learner, cs[0].states)
    assert mean == pytest.approx(0.4, abs=0.02) and std == pytest.approx(0.3, abs=0.02)
    assert torch.allclose(probs, torch.softmax(torch.tensor([0.5, -1.0, 1.5]), 0), atol=0.02)
    assert diag["kl_group_agent_max"] < 5e-3
    assert group.version == 1 and learner.version == 1


@pytest.mark.parametrize("scale", [2.0, 1e6])
def test_group_moves_towards_the_agent_with_the_better_advantage(scale):
    hidden = [8]
    good = constant_policy(hidden, 0.6, 0.2, [-1.0, 0.0, 1.0])  # high torque: better by the critics
    bad = constant_policy(hidden, -0.6, 0.2, [1.0, 0.0, -1.0])
    crit = torque_critic(hidden, scale)
    rng = np.random.default_rng(2)
    st = lambda: rng.uniform(OBS.low, OBS.high, (128, 6)).astype(np.float32)
    cs = [AgentContribution(0, bad, crit, st()), AgentContribution(1, good, crit, st())]
    learner = GroupPolicyLearner(OBS, ACT, hidden, SharingConfig(regression_iterations=300, group_lr=1e-2), seed=0)
    _, diag = learner.update(cs)
    assert all(math.isfinite(v) for v in diag.values())
    assert all(torch.isfinite(p).all() for p in learner.net.parameters())
    assert diag["zeta_mean_1"] > 20 * diag["zeta_mean_0"]
    mean, _, probs = group_outputs(learner, cs[0].states)
    assert mean > 0.0 and probs[2] > probs[0]
    assert diag["kl_group_agent_1"] < diag["kl_group_agent_0"]
    if scale == 2.0:  # zeta ratio ~ e^4.6: close to the good agent (at 1e6 the weight sits on few states)
        assert mean > 0.5 and probs[2] > 0.5 > probs[0]
        assert diag["kl_group_agent_1"] < 0.1 < diag["kl_group_agent_0"]
        # Kish's effective sample size: the good agent's 128 of the 256 states carry ~99 % of the weight
        assert 0.35 < diag["zeta_ess_fraction"] < 0.65
    else:  # advantages of ~1e6 / beta: all the weight on a handful of the 256 states
        assert diag["zeta_ess_fraction"] < 0.05


def test_without_advantage_weighting_the_group_is_the_plain_average():
    """sharing.advantage_weighting=false (the zeta = 1 ablation): the critics no longer matter, so the
    good and the bad agent of the test above weigh equally and the group sits between them."""
    hidden = [8]
    good = constant_policy(hidden, 0.6, 0.2, [-1.0, 0.0, 1.0])
    bad = constant_policy(hidden, -0.6, 0.2, [1.0, 0.0, -1.0])
    rng = np.random.default_rng(2)
    st = lambda: rng.uniform(OBS.low, OBS.high, (128, 6)).astype(np.float32)
    states = [st(), st()]
    results = []
    for scale in (2.0, -2.0):  # the critics flip which agent is better
        crit = torque_critic(hidden, scale)
        cs = [AgentContribution(0, bad, crit, states[0]), AgentContribution(1, good, crit, states[1])]
        learner = GroupPolicyLearner(OBS, ACT, hidden, SharingConfig(regression_iterations=300, group_lr=1e-2,
                                                                     advantage_weighting=False), seed=0)
        _, diag = learner.update(cs)
        assert diag["zeta_mean_0"] == pytest.approx(1.0) and diag["zeta_mean_1"] == pytest.approx(1.0)
        assert diag["zeta_ess_fraction"] == pytest.approx(1.0)  # every state counts alike
        results.append(group_outputs(learner, states[0]))
    (m1, _, p1), (m2, _, p2) = results
    assert m1 == pytest.approx(m2, abs=1e-6) and torch.allclose(p1, p2, atol=1e-6)
    assert abs(m1) < 0.5  # between the agents (with the weights, scale 2 gives > 0.5: the test above)


def test_update_reports_times_bytes_and_versions():
    hidden = [16, 16]
    rng = np.random.default_rng(3)
    cs = [random_contribution(i, hidden, b, rng) for i, b in enumerate((40, 25))]  # unequal B is padded
    learner = GroupPolicyLearner(OBS, ACT, hidden, SharingConfig(regression_iterations=3, minibatch_size=16,
                                                                 num_action_samples=4))
    g1, d = learner.update(cs)
    g2, _ = learner.update(cs)
    assert (g1.version, g2.version, learner.published().version) == (1, 2, 2)
    for k in ("t_batch_sampling_s", "t_agent_targets_s", "t_advantage_weights_s", "t_loss_s", "t_backward_s",
              "t_optimizer_step_s", "t_total_s"):
        assert 0.0 <= d[k] <= d["t_total_s"]
    received = [state_dict_nbytes(c.policy) + state_dict_nbytes(c.critic) + c.states.nbytes for c in cs]
    assert d["bytes_received"] == sum(received) and d["bytes_received_per_agent"] == np.mean(received)
    assert d["bytes_sent"] == state_dict_nbytes(g1.weights)
    assert d["n_agents"] == 2 and d["pooled_states"] == 65
    assert set(g1.weights) == set(PolicyNet(OBS, SPEC, hidden).state_dict())


def test_state_dict_round_trip_with_weights_only_load():
    hidden = [16]
    rng = np.random.default_rng(4)
    cs = [random_contribution(i, hidden, 32, rng) for i in range(2)]
    cfg = SharingConfig(regression_iterations=5, minibatch_size=16, num_action_samples=3)
    a = GroupPolicyLearner(OBS, ACT, hidden, cfg, seed=1)
    a.update(cs)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = GroupPolicyLearner(OBS, ACT, hidden, cfg, seed=99)
    b.load_state_dict(torch.load(buf, weights_only=True))
    ga, gb = a.update(cs)[0], b.update(cs)[0]
    assert ga.version == gb.version == 2
    assert all(torch.equal(ga.weights[k], gb.weights[k]) for k in ga.weights)


def test_initial_weights_are_the_published_version_zero():
    hidden = [16]
    w = constant_policy(hidden, 0.1, 0.5, [0.0, 0.0, 0.0])
    learner = GroupPolicyLearner(OBS, ACT, hidden, SharingConfig(), initial_weights=w)
    g = learner.published()
    assert g.version == 0 and all(torch.equal(g.weights[k], w[k]) for k in w)


def test_bad_contributions_are_rejected_by_name():
    hidden = [16]
    rng = np.random.default_rng(5)
    c = random_contribution(0, hidden, 8, rng)
    learner = GroupPolicyLearner(OBS, ACT, hidden, SharingConfig(regression_iterations=1))
    with pytest.raises(ConfigError, match="contributions"):
        learner.update([])
    with pytest.raises(ConfigError, match=r"states\.shape"):
        learner.update([AgentContribution(0, c.policy, c.critic, c.states[:, :5])])
    with pytest.raises(ConfigError, match="critic"):
        learner.update([AgentContribution(0, c.policy, {"x": torch.zeros(1)}, c.states)])
    with pytest.raises(ConfigError, match="sharing.value_action_sampling"):
        SharingConfig(value_action_sampling="greedy")


@pytest.mark.parametrize("space", [gym.spaces.Box(-1, 1, (2,), np.float32), gym.spaces.Discrete(4)])
def test_single_part_action_spaces(space):
    spec, hidden = ActionSpec.from_space(space), [16]
    torch.manual_seed(0)
    cs = [AgentContribution(i, PolicyNet(OBS, spec, hidden).state_dict(), CriticNet(OBS, spec, hidden).state_dict(),
                            np.random.default_rng(i).uniform(OBS.low, OBS.high, (16, 6)).astype(np.float32))
          for i in range(2)]
    _, d = GroupPolicyLearner(OBS, space, hidden, SharingConfig(regression_iterations=2, num_action_samples=3)).update(cs)
    assert math.isfinite(d["final_loss"]) and math.isfinite(d["kl_group_agent_mean"])


def test_minibatch_fit_is_no_worse_than_the_whole_batch():
    """Paper settings (300 Adam steps, lr 5e-4) at a small size: minibatch = one agent's B vs all N*B."""
    hidden, n, b = [64, 64], 6, 256
    rng = np.random.default_rng(6)
    cs = [random_contribution(i, hidden, b, rng) for i in range(n)]
    fits = {}
    for mb in (0, b):
        learner = GroupPolicyLearner(OBS, ACT, hidden, SharingConfig(minibatch_size=mb, num_action_samples=8), seed=0)
        fits[mb] = learner.update(cs)[1]
    whole, mini = fits[0], fits[b]
    assert mini["minibatch_size"] == (b // n) * n and whole["minibatch_size"] == n * b
    assert mini["final_loss"] <= whole["final_loss"] * 1.001
    assert mini["kl_group_agent_mean"] <= whole["kl_group_agent_mean"] * 1.05


@pytest.mark.parametrize("name", ["eval_dtype", "regression_dtype"])
def test_bad_dtype_settings_are_refused_by_name(name):
    with pytest.raises(ConfigError, match=rf"sharing\.{name}.*'auto', 'float32' or 'bfloat16'"):
        SharingConfig(**{name: "float16"})
