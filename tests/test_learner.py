"""MPOLearner as one component: spaces, skipped steps, exact save/load, weights API."""
import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from fleet_ray.agents import MPOConfig, MPOLearner
from fleet_ray.core import GroupPolicy
from fleet_ray.validation import ConfigError

OBS = gym.spaces.Box(-5.0, 5.0, (3,), np.float32)
SPACES = {
    "box": gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 10.0], np.float32)),
    "discrete": gym.spaces.Discrete(3),
    "hybrid": gym.spaces.Tuple((gym.spaces.Box(-18.0, 18.0, (1,), np.float32), gym.spaces.Discrete(3))),
}


def small_cfg(**kw) -> MPOConfig:
    base = dict(hidden_sizes=[32, 32], batch_size=48, num_batches=3, num_action_samples=8, min_replay_size=60)
    return MPOConfig(**{**base, **kw})


def fill(learner: MPOLearner, space: gym.Space, n: int = 120, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, 3).astype(np.float32)
    for t in range(n):
        action, logp = learner.act(obs)
        assert space.contains(action)
        nxt = rng.uniform(-1, 1, 3).astype(np.float32)
        learner.observe(obs, action, float(rng.standard_normal()), nxt, t % 40 == 39, False, logp)
        obs = nxt


def all_tensors(learner: MPOLearner) -> dict:
    return learner.state_dict()


def assert_same(a, b, path="") -> None:
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}/{i}")
    else:
        assert a == b, path


@pytest.mark.parametrize("kind", list(SPACES))
def test_every_space_acts_and_learns_on_one_code_path(kind):
    space = SPACES[kind]
    learner = MPOLearner(OBS, space, small_cfg(), seed=0)
    assert learner.update() == {"skipped_update": 1.0, "num_transitions": 0.0}
    fill(learner, space)
    before = learner.policy_weights()
    group = GroupPolicy(3, MPOLearner(OBS, space, small_cfg(), seed=5).policy_weights())
    diag = learner.update(group)
    assert diag["skipped_update"] == 0.0 and diag["skipped_steps"] == 0.0
    assert {"critic_loss", "policy_loss", "update_time_s", "kl_group_c", "kl_group_d"} <= diag.keys()
    assert ("temperature_c" in diag) == (kind != "discrete") and ("temperature_d" in diag) == (kind != "box")
    assert all(np.isfinite(v) for v in diag.values())
    after = learner.policy_weights()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    action, _ = learner.act(np.zeros(3, np.float32), greedy=True)
    assert space.contains(action)
    assert learner.sample_states(7).shape == (7, 3) and learner.num_transitions == 120


def test_greedy_act_is_deterministic_and_logp_matches_distribution():
    learner = MPOLearner(OBS, SPACES["hybrid"], small_cfg(), seed=0)
    obs = np.array([0.3, -0.2, 0.1], np.float32)
    assert learner.act(obs, greedy=True)[0][1] == learner.act(obs, greedy=True)[0][1]
    action, logp = learner.act(obs)
    with torch.no_grad():
        mean, std, logits = learner.policy(torch.as_tensor(obs)[None])
    a_cont, a_disc = learner.spec.from_env(action)
    ref = torch.distributions.Normal(mean[0], std[0]).log_prob(torch.as_tensor(a_cont)).sum() + \
        torch.log_softmax(logits[0], -1)[a_disc]
    assert logp == pytest.approx(ref.item(), abs=1e-4)


def test_non_finite_step_is_skipped_and_weights_bit_identical():
    space = SPACES["hybrid"]
    learner = MPOLearner(OBS, space, small_cfg(), seed=0)
    fill(learner, space)
    learner.update()  # optimisers have state
    learner.buffer.data["obs"][:] = np.nan  # every loss becomes non-finite
    before = learner.state_dict()
    diag = learner.update()
    after = learner.state_dict()
    assert diag["skipped_steps"] == 2 * 3  # a critic and a policy step per batch
    for name in ("policy", "target_policy", "critic", "target_critic", "duals", "critic_opt", "policy_opt",
                 "dual_opt"):
        assert_same(before[name], after[name], name)


def test_non_finite_reward_skips_only_the_critic_step():
    space = SPACES["box"]
    learner = MPOLearner(OBS, space, small_cfg(), seed=0)
    fill(learner, space)
    learner.buffer.data["reward"][:] = np.inf
    before = learner.state_dict()
    diag = learner.update()
    after = learner.state_dict()
    assert diag["skipped_steps"] == 3
    assert_same(before["critic"], after["critic"])
    assert_same(before["target_critic"], after["target_critic"])
    assert not torch.equal(before["policy"]["torso.0.weight"], after["policy"]["torso.0.weight"])


def test_state_dict_saves_and_loads_exactly():
    space = SPACES["hybrid"]
    a = MPOLearner(OBS, space, small_cfg(), seed=0)
    fill(a, space)
    a.update()
    f = io.BytesIO()
    torch.save({"learner": a.state_dict(), "buffer": a.buffer.state_dict()}, f)
    f.seek(0)
    state = torch.load(f, weights_only=True)
    b = MPOLearner(OBS, space, small_cfg(), seed=123)
    b.load_state_dict(state["learner"])
    b.buffer.load_state_dict(state["buffer"])
    da, db = a.update(), b.update()
    assert da.pop("update_time_s") > 0 and db.pop("update_time_s") > 0
    assert da == db
    assert_same(a.state_dict(), b.state_dict())
    obs = np.zeros(3, np.float32)
    assert a.act(obs)[1] == b.act(obs)[1]


def test_load_policy_weights_resets_target_and_weights_are_copies():
    space = SPACES["hybrid"]
    a = MPOLearner(OBS, space, small_cfg(), seed=0)
    w = MPOLearner(OBS, space, small_cfg(), seed=1).policy_weights()
    a.load_policy_weights(w)
    assert_same(a.policy_weights(), w)
    assert_same({k: v for k, v in a.target_policy.state_dict().items()}, w)
    got = a.policy_weights()
    got["torso.0.weight"].add_(1.0)
    assert not torch.equal(a.policy.state_dict()["torso.0.weight"], got["torso.0.weight"])
    assert all(v.device.type == "cpu" for v in a.critic_weights().values())


def test_observe_batch_and_export_round_trip():
    space = SPACES["hybrid"]
    a = MPOLearner(OBS, space, small_cfg(), seed=0)
    fill(a, space, n=30)
    batch, cursor = a.export_transitions(0)
    assert cursor == 30 and set(batch) == {"obs", "a_cont", "a_disc", "reward", "next_obs", "terminated",
                                           "truncated", "logp"}
    central = MPOLearner(OBS, space, small_cfg(), seed=1)
    central.observe_batch(batch)
    assert central.num_transitions == 30
    assert np.array_equal(central.buffer.data["a_cont"][:30], a.buffer.data["a_cont"][:30])


def test_cuda_requested_but_absent_is_a_clear_error():
    if torch.cuda.is_available():
        pytest.skip("CUDA present")
    with pytest.raises(ConfigError, match="agent.device"):
        MPOLearner(OBS, SPACES["box"], small_cfg(device="cuda"))


def test_bf16_sample_eval_runs_and_stays_close():
    space = SPACES["hybrid"]
    a = MPOLearner(OBS, space, small_cfg(), seed=0)
    b = MPOLearner(OBS, space, small_cfg(sample_eval_dtype="bfloat16"), seed=0)
    fill(a, space)
    fill(b, space)
    da, db = a.update(num_batches=1), b.update(num_batches=1)
    assert db["skipped_steps"] == 0
    assert db["target_mean"] == pytest.approx(da["target_mean"], abs=0.05)


def test_sample_pass_in_chunks_is_the_same_update():
    """sample_eval_chunk_rows only bounds memory: the M samples scored a few at a time give the same
    targets, and so the same update, as one pass (up to float rounding)."""
    space = SPACES["hybrid"]
    a = MPOLearner(OBS, space, small_cfg(), seed=0)
    b = MPOLearner(OBS, space, small_cfg(sample_eval_chunk_rows=50), seed=0)  # 8 states/sequence x 8: several chunks
    fill(a, space)
    fill(b, space)
    da, db = a.update(num_batches=2), b.update(num_batches=2)
    assert db["target_mean"] == pytest.approx(da["target_mean"], rel=1e-5, abs=1e-6)
    for (k, va), vb in zip(a.critic.state_dict().items(), b.critic.state_dict().values()):
        torch.testing.assert_close(va, vb, rtol=1e-4, atol=1e-6, msg=k)
