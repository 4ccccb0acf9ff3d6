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


def test_the_group_term_reports_when_and_how_hard_it_acts_in_either_form():
    """A group policy far from the agent's: the penalty form acts at every policy step, the band form
    not at all behind a wide free band; the pull (group gradient over M-step gradient) follows."""
    space = SPACES["hybrid"]
    group = GroupPolicy(3, MPOLearner(OBS, space, small_cfg(), seed=5).policy_weights())
    diags = {}
    for form, tol in (("penalty", 0.05), ("band", 100.0)):
        learner = MPOLearner(OBS, space, small_cfg(group_kl_form=form, group_kl_tolerance_discrete=tol,
                                                   group_kl_tolerance_continuous=tol), seed=0)
        fill(learner, space)
        diags[form] = learner.update(group)
    assert diags["penalty"]["group_active"] == 1.0 and diags["penalty"]["group_pull"] > 0
    assert diags["band"]["group_active"] == 0.0 and diags["band"]["group_pull"] == 0.0
    assert diags["band"]["loss_group"] == 0.0 and diags["penalty"]["loss_group"] > 0



def test_the_anchor_centred_on_the_group_measures_its_kl_to_the_group_policy():
    """agent.anchor_centre=group: the anchor's trust region is around the group policy, so its KLs are the
    group term's; with the start as the centre they are the KLs to the starting policy (here far apart)."""
    space = SPACES["hybrid"]
    group = GroupPolicy(3, MPOLearner(OBS, space, small_cfg(), seed=5).policy_weights())
    diags = {}
    for centre in ("start", "group"):
        learner = MPOLearner(OBS, space, small_cfg(anchor_centre=centre, anchor_kl_continuous=0.01), seed=0)
        learner.set_anchor(learner.policy_weights())
        fill(learner, space)
        diags[centre] = learner.update(group)
    g, s = diags["group"], diags["start"]
    assert g["kl_anchor_c"] == pytest.approx(g["kl_group_c"], rel=1e-5)
    assert g["kl_anchor_d"] == pytest.approx(g["kl_group_d"], rel=1e-5)
    assert s["kl_anchor_c"] < 0.1 * s["kl_group_c"] and s["kl_anchor_d"] < 0.1 * s["kl_group_d"]
    alone = {}  # no group policy (the individual scheme, or before the first one): the start either way
    for centre in ("start", "group"):
        learner = MPOLearner(OBS, space, small_cfg(anchor_centre=centre, anchor_kl_continuous=0.01), seed=0)
        learner.set_anchor(learner.policy_weights())
        fill(learner, space)
        alone[centre] = learner.update()
    assert {k: v for k, v in alone["group"].items() if k != "update_time_s"} == {
        k: v for k, v in alone["start"].items() if k != "update_time_s"}


def test_an_unknown_anchor_centre_is_refused_by_name():
    with pytest.raises(ConfigError, match="agent.anchor_centre"):
        small_cfg(anchor_centre="fleet")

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


def critic_with_afterstate(seed: int = 0):
    from fleet_ray.agents.networks import CriticNet, set_afterstate_features
    from fleet_ray.agents.networks import ActionSpec
    torch.manual_seed(seed)
    net = CriticNet(OBS, ActionSpec.from_space(SPACES["hybrid"]), [32, 32, 32])
    set_afterstate_features(net, [[0, 0, 0], [1, -1, 2]], [[0.5, 0.0, -0.5], [0.0, 1.0, 0.0]])
    return net


def test_critic_scores_broadcast_states_as_the_concatenated_input():
    """Q(s, a) from obs [1, S, d] broadcast against M actions equals the plain W [x, a] + b network on
    M copies of the states: splitting the first layer at the state/action boundary changes nothing."""
    from fleet_ray.agents.networks import one_hot
    net = critic_with_afterstate()
    g = torch.Generator().manual_seed(1)
    s = torch.rand((7, 3), generator=g) * 10 - 5
    a_c = torch.rand((4, 7, 1), generator=g) * 2 - 1
    a_d = one_hot(torch.randint(0, 3, (4, 7), generator=g), 3)
    with torch.no_grad():
        got = net(s[None], a_c, a_d)
        x = ((s - net.obs_centre) / net.obs_half).expand(4, -1, -1)
        # the afterstate block by hand (critic_with_afterstate): feature 0 is obs[0] plus an offset per
        # action; feature 1 is obs[1] (action 0), the offset 1.0 alone (action 1), obs[2] (action 2)
        k = a_d.argmax(-1)
        off0 = torch.tensor([0.5, 0.0, -0.5])[k] / net.obs_half[0]
        f1 = torch.stack([x[..., 1], torch.ones_like(x[..., 1]), x[..., 2]], -1).gather(-1, k[..., None])[..., 0]
        after = torch.stack([x[..., 0] + off0, f1, torch.zeros_like(f1)], -1)
        want = net.q_head(net.torso(torch.cat([x, a_c, a_d, after], -1))).squeeze(-1)
        # a caller that encodes the states once and scores chunks of actions gets the same Q
        enc = net.encode(s[None])
        chunks = torch.cat([net.score(enc, a_c[j:j + 1], a_d[j:j + 1]) for j in range(4)])
    assert got.shape == (4, 7)
    assert torch.allclose(got, want, atol=1e-6)
    assert torch.allclose(chunks, want, atol=1e-6)
    assert (after[..., 1] == 1.0).any() and (want.std(0) > 1e-3).all()  # the actions' afterstates matter


def test_bf16_hidden_layers_keep_float32_q_resolution():
    """With bf16 hidden layers the Q head still runs in float32: a Q near -20 is not rounded to the
    bf16 grid there (spacing 0.125), and it stays within bf16's relative error of the float32 Q."""
    from fleet_ray.agents.networks import one_hot
    net = critic_with_afterstate()
    with torch.no_grad():
        net.q_head.bias.fill_(-20.0)
    g = torch.Generator().manual_seed(2)
    s = torch.rand((200, 3), generator=g) * 10 - 5
    a_c, a_d = torch.rand((200, 1), generator=g) * 2 - 1, one_hot(torch.randint(0, 3, (200,), generator=g), 3)
    with torch.no_grad():
        q32, q16 = net(s, a_c, a_d), net(s, a_c, a_d, torch.bfloat16)
    assert q16.dtype == torch.float32
    assert (q16 - q32).abs().max() < 0.02
    assert (q16 != q16.bfloat16().float()).float().mean() > 0.9  # not on the bf16 grid
    assert q32.std() > 0.05  # the comparison is not between constants


def test_policy_bf16_hidden_layers_train_the_float32_weights():
    from fleet_ray.agents.networks import ActionSpec, PolicyNet
    torch.manual_seed(0)
    net = PolicyNet(OBS, ActionSpec.from_space(SPACES["hybrid"]), [32, 32])
    s = torch.rand((50, 3)) * 10 - 5
    mean32, std32, logits32 = net(s)
    mean16, std16, logits16 = net(s, torch.bfloat16)
    assert all(t.dtype == torch.float32 for t in (mean16, std16, logits16))
    assert torch.allclose(mean16, mean32, atol=0.02) and torch.allclose(logits16, logits32, atol=0.05)
    (mean16.sum() + std16.sum() + logits16.sum()).backward()
    for name, p in net.named_parameters():
        assert p.dtype == torch.float32 and p.grad is not None and p.grad.dtype == torch.float32, name
    assert net.torso[3].weight.grad.abs().sum() > 0  # the bf16 layer got a gradient


def test_auto_sample_dtype_follows_the_hardware(monkeypatch):
    from fleet_ray.agents import networks
    cpu = torch.device("cpu")
    assert networks.resolve_hidden_dtype("float32", cpu) is None
    assert networks.resolve_hidden_dtype("bfloat16", cpu) is torch.bfloat16
    monkeypatch.setattr(networks, "native_bf16", lambda device: True)
    assert networks.resolve_hidden_dtype("auto", cpu) is torch.bfloat16
    assert MPOLearner(OBS, SPACES["hybrid"], small_cfg(sample_eval_dtype="auto")).sample_dtype is torch.bfloat16
    monkeypatch.setattr(networks, "native_bf16", lambda device: False)
    assert networks.resolve_hidden_dtype("auto", cpu) is None
    assert MPOLearner(OBS, SPACES["hybrid"], small_cfg()).sample_dtype is None  # the library default: float32
    with pytest.raises(ConfigError, match="agent.sample_eval_dtype"):
        small_cfg(sample_eval_dtype="float16")


def test_fused_bf16_elu_rounds_as_elu_does():
    """The fused ELU of the bf16 sample passes (exp(x) - 1 in float32, rounded to bf16) against F.elu in
    float32 rounded to bf16, over every finite bf16 value in [-20, 20]: the same value wherever
    |x| >= 6e-5, and within exp(x) - 1's absolute error (1.2e-7) of it below that."""
    from fleet_ray.agents.networks import reduced_precision_elu
    bits = torch.arange(-2 ** 15, 2 ** 15, dtype=torch.int32).to(torch.int16)
    x = bits.view(torch.bfloat16)
    x = x[torch.isfinite(x) & (x.float().abs() <= 20)]
    got = reduced_precision_elu(x)
    want = torch.nn.functional.elu(x.float()).bfloat16()
    assert got.dtype == torch.bfloat16 and got.shape == x.shape
    large = x.float().abs() >= 6e-5
    assert large.sum() > 4000 and (x.float()[large] < 0).sum() > 2000
    assert torch.equal(got[large], want[large])
    assert (got.float() - want.float())[~large].abs().max() <= 1.2e-7
    # the torso's last ELU writes float32 (after_first_layer): within exp(x) - 1's error of F.elu in float32
    got32 = reduced_precision_elu(x, torch.float32)
    assert got32.dtype == torch.float32
    assert (got32 - torch.nn.functional.elu(x.float())).abs().max() <= 1.2e-7


def test_fused_elu_only_outside_autograd_and_same_q(monkeypatch):
    """The bf16 critic pass is the same with the fused ELU as with F.elu (within bf16's rounding); it
    runs only when asked for, and under autograd the plain ELU runs, so gradients are F.elu's."""
    from fleet_ray.agents import networks
    net = critic_with_afterstate()
    g = torch.Generator().manual_seed(3)
    s = torch.rand((300, 3), generator=g) * 10 - 5
    a_c, a_d = torch.rand((300, 1), generator=g) * 2 - 1, networks.one_hot(torch.randint(0, 3, (300,), generator=g), 3)
    calls = []
    real = networks.reduced_precision_elu
    monkeypatch.setattr(networks, "reduced_precision_elu",
                        lambda x, out_dtype=None: calls.append(out_dtype) or real(x, out_dtype))
    with torch.no_grad():
        eager = net(s, a_c, a_d, torch.bfloat16)
        assert not calls  # off unless asked for (agent.fused_elu / sharing.fused_elu)
        fused = net(s, a_c, a_d, torch.bfloat16, fused_elu=True)
    assert calls == [None, torch.float32]  # two ELU layers; the last writes float32 for the Q head
    plain = net(s, a_c, a_d, torch.bfloat16, fused_elu=True)
    assert len(calls) == 2  # not under autograd
    assert (fused - eager).abs().max() < 1e-3
    assert (fused - plain.detach()).abs().max() < 1e-3
    plain.sum().backward()
    assert net.torso[3].weight.grad.abs().sum() > 0


def test_fused_elu_falls_back_to_f_elu_where_it_cannot_compile(monkeypatch, caplog):
    from fleet_ray.agents import networks

    def broken(fn, **kw):
        def call(x, out_dtype):
            raise RuntimeError("no C++ compiler found")
        return call
    monkeypatch.setattr(networks, "_fused_elu", None)
    monkeypatch.setattr(torch, "compile", broken)
    x = torch.linspace(-3, 3, 101).bfloat16()
    with caplog.at_level("WARNING"):
        got = networks.reduced_precision_elu(x)
    assert torch.equal(got, torch.nn.functional.elu(x))
    assert "no C++ compiler found" in caplog.text and "F.elu" in caplog.text
    assert networks._fused_elu is torch.nn.functional.elu  # decided once


def test_fused_elu_leaves_the_update_unchanged():
    """Five updates with the compiled ELU give the policy that five updates with F.elu give (same seed,
    bf16 sample pass): the compiled ELU changes no value that the bf16 pass keeps (bit-identical on the
    development machine; the bound leaves room for another CPU's rounding of values below 6e-5)."""
    weights = {}
    for fused in (False, True):
        cfg = small_cfg(sample_eval_dtype="bfloat16", fused_elu=fused, hidden_sizes=[64, 64, 64])
        learner = MPOLearner(OBS, SPACES["hybrid"], cfg, seed=0)
        start = learner.policy_weights()
        fill(learner, SPACES["hybrid"], 300)
        for _ in range(5):
            learner.update()
        weights[fused] = learner.policy_weights()
    assert max((weights[True][k] - weights[False][k]).abs().max().item() for k in weights[True]) < 1e-5
    assert max((weights[True][k] - start[k]).abs().max().item() for k in start) > 1e-3  # the updates moved it


def test_the_vehicle_uses_its_learner_through_the_vehicle_learner_interface_only():
    """Every member of core.VehicleLearner exists on an MPOLearner, and fleet_ray/fleet/vehicle.py reads
    no attribute of its learner outside that interface (checked on the source: `self.learner.X` and
    `learner.X` where the vehicle binds `learner = self.learner`)."""
    import ast
    import inspect

    from fleet_ray import core
    from fleet_ray.fleet import vehicle

    members = {n for n in vars(core.VehicleLearner) if not n.startswith("_")} | set(
        core.VehicleLearner.__annotations__)
    learner = MPOLearner(OBS, SPACES["hybrid"], small_cfg(), seed=0)
    assert {"act", "update", "acting_with", "buffer_state", "transitions_added"} <= members
    assert [m for m in sorted(members) if not hasattr(learner, m)] == []
    used = set()
    for node in ast.walk(ast.parse(inspect.getsource(vehicle))):
        if isinstance(node, ast.Attribute):
            base = node.value
            if isinstance(base, ast.Attribute) and base.attr == "learner" and isinstance(base.value, ast.Name) \
                    and base.value.id == "self":
                used.add(node.attr)
            elif isinstance(base, ast.Name) and base.id == "learner":
                used.add(node.attr)
    assert used and used <= members, sorted(used - members)


@pytest.mark.parametrize("halflife, scales", [(0.0, [1.0, 1.0, 1.0]), (3.0, [1.0, 0.75, 0.6])])
def test_the_policy_step_schedule_scales_every_policy_kl_bound(monkeypatch, halflife, scales):
    """After n policy steps each E-step and M-step bound the losses receive is the configured one times
    1 / (1 + n / H); H = 0 leaves them constant. The anchor's bounds are not scheduled."""
    from fleet_ray.agents import mpo
    seen: dict[str, list[float]] = {}

    def spy(name, fn, *positions):
        def wrapped(*args):
            seen.setdefault(name, []).append(tuple(float(args[i]) for i in positions))
            return fn(*args)
        monkeypatch.setattr(mpo, name, wrapped)
    spy("estep_weights", mpo.estep_weights, 2)
    spy("categorical_estep_exact", mpo.categorical_estep_exact, 3)
    spy("gaussian_mstep_loss", mpo.gaussian_mstep_loss, 8, 9)
    spy("categorical_mstep_loss", mpo.categorical_mstep_loss, 5)
    spy("anchor_kl_loss", mpo.anchor_kl_loss, 8, 9)
    cfg = small_cfg(policy_step_halflife=halflife, discrete_estep="exact")
    learner = MPOLearner(OBS, SPACES["hybrid"], cfg, seed=0)
    learner.set_anchor(learner.policy_weights())
    fill(learner, SPACES["hybrid"])
    diag = learner.update()
    assert diag["bound_scale"] == pytest.approx(sum(scales) / 3)

    def scheduled(*bounds):
        return [tuple(pytest.approx(s * b) for b in bounds) for s in scales]
    assert seen["estep_weights"] == scheduled(cfg.xi_continuous)
    assert seen["categorical_estep_exact"] == scheduled(cfg.xi_discrete)
    assert seen["gaussian_mstep_loss"] == scheduled(cfg.epsilon_mean, cfg.epsilon_stddev)
    assert seen["categorical_mstep_loss"] == scheduled(cfg.epsilon_discrete)
    assert seen["anchor_kl_loss"] == [(cfg.anchor_kl_continuous, cfg.anchor_kl_discrete)] * 3
    with pytest.raises(ConfigError, match="agent.policy_step_halflife"):
        small_cfg(policy_step_halflife=-1.0)


def test_learners_begun_from_one_start_and_a_reloaded_learning_state_keep_their_own_adam_moments():
    """Optimizer.load_state_dict keeps the tensors it is given and Adam steps them in place: two vehicles
    begun from one start (the serial runner's fleet) must not share their critic's moments, and a rollback's
    saved learning state must not move with the learner that reloaded it."""
    import copy

    from fleet_ray.agents.bc import StartingPoint

    space = SPACES["hybrid"]
    donor = MPOLearner(OBS, space, small_cfg(), seed=0)
    fill(donor, space)
    donor.update()
    experience, _ = donor.export_transitions(0)
    start = StartingPoint(donor.policy_weights(), donor.critic_weights(), experience, {},
                          copy.deepcopy(donor.critic_opt.state_dict()))
    kept_start = copy.deepcopy(start.critic_opt)
    a, b = MPOLearner(OBS, space, small_cfg(), seed=1), MPOLearner(OBS, space, small_cfg(), seed=2)
    start.begin(a)
    start.begin(b)
    b_before = copy.deepcopy(b.critic_opt.state_dict())
    a.update()
    assert a.counters["critic_steps"] > 0
    assert_same(b.critic_opt.state_dict(), b_before)
    assert_same(start.critic_opt, kept_start)
    saved = a.learning_state()
    a.load_learning_state(saved)
    kept = copy.deepcopy(saved)
    a.update()
    assert_same(saved, kept)
