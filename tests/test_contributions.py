"""Contributions as values (sharing.contribution) and the warm regression (sharing.warm_start).

values and networks give the same group policy from the same seeds: at the learner, over whole
serial runs (shared, subgroup), and at every update of a Ray run (contribution=both: the
coordinator fits from the values the vehicle actors computed and from its own pass over their
networks). The warm start continues the previous fit (its parameters and Adam state), and the
coordinator's checkpoint carries that state.
"""
from __future__ import annotations

import dataclasses
import io

import numpy as np
import pandas as pd
import pytest
import torch

from fleet_ray.core import AgentContribution, SegmentOutput, state_dict_nbytes
from fleet_ray.fleet import run
from fleet_ray.fleet.checkpoint import CheckpointDir
from fleet_ray.fleet.coordinator import Coordinator
from fleet_ray.sharing import GroupPolicyLearner, SharingConfig
from fleet_ray.sharing.batched import agent_values
from fleet_ray.sharing.subgroup import SubgroupLearner
from fleet_config import tiny_config
from test_group_learner import ACT, OBS, SPEC, random_contribution

HIDDEN = [16, 16]
CFG = SharingConfig(regression_iterations=6, minibatch_size=16, num_action_samples=4, value_action_sampling="policy")


def _as_values(c: AgentContribution, cfg: SharingConfig, keep_networks: bool = False) -> AgentContribution:
    """What the vehicle would send with sharing.contribution=values (or both): its values at its states."""
    from fleet_ray.agents.networks import CriticNet, PolicyNet

    p, q = PolicyNet(OBS, SPEC, HIDDEN), CriticNet(OBS, SPEC, HIDDEN)
    p.load_state_dict(c.policy), q.load_state_dict(c.critic)
    values = agent_values(p, q, c.states, SPEC, cfg.value_action_sampling, cfg.num_action_samples, c.sample_seed,
                          cfg.eval_chunk_rows)
    return dataclasses.replace(c, policy=c.policy if keep_networks else None,
                               critic=c.critic if keep_networks else None, values=values)


def _networks(n: int, seed: int, sizes: tuple[int, ...] = ()) -> list[AgentContribution]:
    rng = np.random.default_rng(seed)
    cs = [random_contribution(i, HIDDEN, sizes[i] if sizes else 24, rng) for i in range(n)]
    for i, c in enumerate(cs):
        c.sample_seed = 1000 * seed + i
    return cs


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], atol: float = 0.0) -> bool:
    return all(torch.allclose(a[k].float(), b[k].float(), atol=atol, rtol=0) for k in a)


# ----- the learner ------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["uniform", "policy"])
def test_values_give_the_group_policy_the_networks_give(mode):
    """Two updates of the group learner from the same seeds: the contributions as networks (the
    coordinator evaluates them) and as values (computed as a vehicle does) give the same group
    policy, diagnostics and weights; unequal B is padded alike. Bytes: the values replace the networks."""
    cfg = dataclasses.replace(CFG, value_action_sampling=mode)
    a, b = GroupPolicyLearner(OBS, ACT, HIDDEN, cfg, seed=2), GroupPolicyLearner(OBS, ACT, HIDDEN, cfg, seed=2)
    for update in range(2):
        nets = _networks(3, update, sizes=(24, 17, 30))
        vals = [_as_values(c, cfg) for c in nets]
        ga, da = a.update(nets)
        gb, db = b.update(vals)
        assert _same(ga.weights, gb.weights, atol=1e-6), update
        for k in ("final_loss", "kl_group_agent_mean", "zeta_ess_fraction", "advantage_mean", "zeta_mean_1"):
            assert db[k] == pytest.approx(da[k], rel=1e-5, abs=1e-7), k
        assert (da["contributions_as_values"], db["contributions_as_values"]) == (0.0, 3.0)
        b_total = 24 + 17 + 30
        states_bytes = b_total * 6 * 4
        assert da["bytes_received"] == sum(state_dict_nbytes(c.policy) + state_dict_nbytes(c.critic) for c in nets) \
            + states_bytes
        # per state: mean, std (1 each), 3 gear logits, Q(s, a_g), V(s): 7 floats beside the 6 of the state
        assert db["bytes_received"] == b_total * (6 + 7) * 4 == sum(c.nbytes for c in vals)


def test_values_give_the_subgroup_policies_the_networks_give():
    cfg = dataclasses.replace(CFG, num_subgroups=2)
    a, b = SubgroupLearner(OBS, ACT, HIDDEN, cfg, seed=1), SubgroupLearner(OBS, ACT, HIDDEN, cfg, seed=1)
    for update in range(2):
        nets = _networks(4, 10 + update)
        for c in nets[2:]:
            c.states = c.states + np.float32(40.0)  # two kinds of vehicle: two subgroups
        pa, _ = a.update(nets)
        pb, db = b.update([_as_values(c, cfg) for c in nets])
        assert pa.assignment == pb.assignment and len(set(pa.assignment.values())) == 2
        for wa, wb in zip(pa.subgroups, pb.subgroups):
            assert _same(wa, wb, atol=1e-6)
        assert db["contributions_as_values"] == 4.0


def test_both_checks_the_values_against_the_networks_and_fits_from_the_values():
    """contribution=both: the coordinator reports how far the sent values and the group policy fitted
    from them are from its own pass over the networks, and publishes the fit from the values (the same
    as a values-only learner's); a forged value shows."""
    a, b = GroupPolicyLearner(OBS, ACT, HIDDEN, CFG, seed=0), GroupPolicyLearner(OBS, ACT, HIDDEN, CFG, seed=0)
    nets = _networks(2, 5)
    both = [_as_values(c, CFG, keep_networks=True) for c in nets]
    ga, da = a.update(both)
    gb, _ = b.update([_as_values(c, CFG) for c in nets])
    assert da["values_max_abs_diff"] <= 1e-6 and da["values_group_max_abs_diff"] <= 1e-6
    assert _same(ga.weights, gb.weights)  # the check's extra fit leaves no trace
    both[1].values.v[:] += 0.5
    _, d = a.update(both)
    assert d["values_max_abs_diff"] == pytest.approx(0.5, abs=1e-5) and d["values_group_max_abs_diff"] > 0


def test_bad_values_are_refused_by_name():
    from fleet_ray.validation import ConfigError

    learner = GroupPolicyLearner(OBS, ACT, HIDDEN, CFG)
    c = _as_values(_networks(1, 0)[0], CFG)
    with pytest.raises(ConfigError, match=r"contributions\[0\]\.values\.logits\.shape"):
        learner.update([dataclasses.replace(c, values=dataclasses.replace(c.values, logits=c.values.logits[:, :2]))])
    bad = dataclasses.replace(c.values, q_greedy=c.values.q_greedy.copy())
    bad.q_greedy[3] = np.nan
    with pytest.raises(ConfigError, match=r"contributions\[0\]\.values\.q_greedy"):
        learner.update([dataclasses.replace(c, values=bad)])
    with pytest.raises(ConfigError, match=r"contributions\[0\]\.policy"):  # neither values nor networks
        learner.update([dataclasses.replace(c, values=None)])
    with pytest.raises(ConfigError, match="sharing.contribution"):
        SharingConfig(contribution="weights")


# ----- whole serial runs --------------------------------------------------------------------------
def _scalars(tb_dir, prefix: str) -> dict[str, list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[float]] = {}
    for events in tb_dir.glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            if tag.startswith(prefix):
                out.setdefault(tag, []).extend(e.value for e in sorted(acc.Scalars(tag), key=lambda e: e.step))
    return out


@pytest.mark.parametrize("algo", ["shared", "subgroup"])
def test_serial_runs_give_the_same_group_policy_in_both_protocols(algo, tmp_path, bc_cache, monkeypatch):
    """The same seeds, sharing.contribution=networks and =values: the same group policy at every update
    (final loss, KLs, weights), the same vehicles' figures and the same final group policy; every
    contribution carries the version of the networks that made it; the bytes are the protocol's."""
    sent: dict[str, list[AgentContribution]] = {}
    submit = Coordinator.submit

    def record(self, out):
        if out.contribution is not None:
            sent.setdefault(self.cfg.sharing.contribution, []).append(out.contribution)
        submit(self, out)

    monkeypatch.setattr(Coordinator, "submit", record)
    for mode in ("networks", "values"):
        # the evaluation route cut short: what the test compares is learnt on the same training routes
        cfg = tiny_config(algo, bc_cache, mode="serial", short_eval=True)
        cfg.sharing.contribution = mode
        run(cfg, tmp_path / mode, quiet=True)
    coord = {mode: _scalars(tmp_path / mode / "tb", "coordinator/") for mode in ("networks", "values")}
    for tag in ("coordinator/final_loss", "coordinator/kl_group_agent_mean", "coordinator/kl_group_agent_0",
                "coordinator/zeta_mean_1", "coordinator/group_version"):
        a, b = coord["networks"][tag], coord["values"][tag]
        assert len(a) == len(b) == 4 and np.allclose(a, b, rtol=1e-5, atol=1e-7), (tag, a, b)
    assert coord["values"]["coordinator/contributions_as_values"] == [2.0] * 4
    assert coord["networks"]["coordinator/contributions_as_values"] == [0.0] * 4
    cols = ["vehicle", "route_idx", "group_version", "reward_per_step", "mpg", "accel_rmse", "shifts_per_km",
            "stoch_reward_per_step"]
    ma, mb = (pd.read_parquet(tmp_path / mode / "metrics.parquet")[cols].sort_values(["vehicle", "route_idx"])
              .reset_index(drop=True) for mode in ("networks", "values"))
    pd.testing.assert_frame_equal(ma, mb, rtol=1e-5)
    final = {mode: CheckpointDir(tmp_path / mode / "checkpoints" / "coordinator").load_latest()[1]["learner"]
             for mode in ("networks", "values")}
    groups = lambda s: s["groups"] if "groups" in s else [s]  # noqa: E731 (subgroup: K learners)
    for ga, gb in zip(groups(final["networks"]), groups(final["values"])):
        assert _same(ga["net"], gb["net"], atol=1e-6)
    # what crossed the network: the networks or the values, with the same states
    ta, tb = (pd.read_parquet(tmp_path / mode / "timings.parquet") for mode in ("networks", "values"))
    ra, rb = (t[t.kind == "group_update"].bytes_received.to_numpy() for t in (ta, tb))
    assert (rb < ra / 5).all()
    for mode, cs in sent.items():
        assert len(cs) == 8  # 2 vehicles x 2 routes x 2 segments
        for c in cs:
            assert (c.values is not None) == (mode == "values") and (c.policy is not None) == (mode == "networks")
        for v in (0, 1):  # one learner update before each contribution: the networks' version counts them
            assert [c.networks_version for c in cs if c.vehicle_id == v] == [1, 2, 3, 4]
    assert rb.tolist() == [float(sum(c.nbytes for c in sent["values"][2 * k:2 * k + 2])) for k in range(4)]
    # the vehicle-side cost of the values, beside the learner update (TensorBoard and timings.parquet)
    assert "vehicle_0/learner/contribution_values_s" in _scalars(tmp_path / "values" / "tb", "vehicle_0/learner/")
    ua, ub = (t[t.kind == "learner_update"].t_contribution_values_s for t in (ta, tb))
    assert ua.isna().all() and len(ub) == 8 and (ub > 0).all()


# ----- the Ray runner -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_runtime():
    """One embedded runtime for the module's Ray runs (run() reuses a runtime that is already up)."""
    import ray

    from fleet_ray.config import RayConfig
    from fleet_ray.fleet.ray_runner import init_ray

    init_ray(RayConfig(mode="local"))
    yield ray
    ray.shutdown()


@pytest.mark.ray
@pytest.mark.parametrize("algo", ["shared", "subgroup"])
def test_ray_runner_group_policy_from_values_is_the_one_from_networks(algo, tmp_path, bc_cache, ray_runtime):
    """On Ray the updates meet whatever has arrived, so two runs are not the same run; what is compared
    is every update: with contribution=both each vehicle actor sends its values and its networks, and the
    coordinator actor fits the group policy from both (same net, Adam and generator state)."""
    cfg = tiny_config(algo, bc_cache, mode="local")
    cfg.sharing.contribution = "both"
    run(cfg, tmp_path, quiet=True)
    coord = _scalars(tmp_path / "tb", "coordinator/")
    diffs, group = coord["coordinator/values_max_abs_diff"], coord["coordinator/values_group_max_abs_diff"]
    print(f"{algo}: {len(diffs)} updates, values max |diff| {max(diffs):.3g}, group policy max |diff| {max(group):.3g}")
    assert len(diffs) >= 2 and max(diffs) <= 1e-5 and max(group) <= 1e-5


# ----- the warm regression ------------------------------------------------------------------------
def test_warm_start_continues_the_previous_fit():
    """sharing.warm_start=true: two updates of K Adam steps on the same contributions are one fit of 2K
    steps (whole pool: no minibatch draws), bit for bit: the second starts from the first's parameters and
    Adam state (its step count included). false: every update starts afresh from the version-0 policy."""
    k = 5
    cfg = dataclasses.replace(CFG, regression_iterations=k, minibatch_size=0)
    cs = [_as_values(c, cfg) for c in _networks(2, 3)]
    warm = GroupPolicyLearner(OBS, ACT, HIDDEN, cfg, seed=4)
    g1, _ = warm.update(cs)
    after_first = {k_: v.clone() for k_, v in warm.optimizer.state_dict()["state"][0].items()}
    g2, d2 = warm.update(cs)
    once = GroupPolicyLearner(OBS, ACT, HIDDEN, dataclasses.replace(cfg, regression_iterations=2 * k), seed=4)
    g_once, d_once = once.update(cs)
    assert _same(g2.weights, g_once.weights) and not _same(g1.weights, g2.weights)
    assert d2["final_loss"] == d_once["final_loss"] < warm.cold_fit(cs)["final_loss"]
    state = warm.optimizer.state_dict()["state"][0]
    assert float(after_first["step"]) == k and float(state["step"]) == 2 * k
    cold = GroupPolicyLearner(OBS, ACT, HIDDEN, dataclasses.replace(cfg, warm_start=False), seed=4)
    c1, dc1 = cold.update(cs)
    c2, dc2 = cold.update(cs)
    assert _same(c1.weights, g1.weights) and _same(c2.weights, c1.weights) and c2.version == 2
    assert float(cold.optimizer.state_dict()["state"][0]["step"]) == k
    assert dc2["final_loss"] == dc1["final_loss"] == warm.cold_fit(cs, k)["final_loss"]
    assert (d2["warm_start"], dc2["warm_start"]) == (1.0, 0.0)


@pytest.mark.parametrize("algo", ["shared", "subgroup"])
def test_coordinator_checkpoint_carries_the_warm_regression(algo, tmp_path, bc_cache):
    """A coordinator restored from its checkpoint (CheckpointDir, weights_only) holds the group policy and
    the Adam state of the one it was saved from and every vehicle's latest contribution, and its next
    update is the same, bit for bit, also when only one vehicle has sent a new one (each update regresses
    on the latest contribution of every vehicle)."""
    cfg = tiny_config(algo, bc_cache)
    cfg.agent.hidden_sizes = HIDDEN
    cfg.sharing = dataclasses.replace(CFG, num_subgroups=2)
    init = GroupPolicyLearner(OBS, ACT, HIDDEN, CFG, seed=7).published().weights
    a = Coordinator(cfg, init, OBS, ACT)

    def feed(coordinator, seed, vehicles=(0, 1)):
        for c in _networks(2, seed):
            if c.vehicle_id in vehicles:
                coordinator.submit(SegmentOutput(c.vehicle_id, 1, False, contribution=_as_values(c, CFG)))
        return coordinator.update()

    feed(a, 0)
    ckpt = CheckpointDir(tmp_path / "coordinator")
    ckpt.save(a.updates, a.state_dict())
    b = Coordinator(cfg, init, OBS, ACT)
    b.load_state_dict(CheckpointDir(tmp_path / "coordinator").load_latest()[1])
    learners = lambda c: c.learner.groups if algo == "subgroup" else [c.learner]  # noqa: E731
    for la, lb in zip(learners(a), learners(b)):
        sa, sb = la.optimizer.state_dict()["state"], lb.optimizer.state_dict()["state"]
        assert sa.keys() == sb.keys()
        for p in sa:
            assert all(torch.equal(sa[p][k], sb[p][k]) for k in sa[p])
        assert _same(la.net.state_dict(), lb.net.state_dict())
    da, db = feed(a, 1, vehicles=(0,)), feed(b, 1, vehicles=(0,))
    assert da["version"] == db["version"] == 2 and da["final_loss"] == db["final_loss"]
    assert _same(a.latest().weights, b.latest().weights)
    for pa, pb in zip(a.latest().policies, b.latest().policies):
        assert _same(pa, pb)


def test_checkpoint_of_the_learner_is_a_copy():
    """state_dict() is a snapshot: later steps do not change a checkpoint held in memory."""
    learner = GroupPolicyLearner(OBS, ACT, HIDDEN, CFG, seed=0)
    cs = [_as_values(c, CFG) for c in _networks(2, 1)]
    learner.update(cs)
    state = learner.state_dict()
    buf = io.BytesIO()
    torch.save(state, buf)
    learner.update(cs)
    saved = torch.load(io.BytesIO(buf.getvalue()), weights_only=True)
    for p, s in state["optimizer"]["state"].items():
        assert all(torch.equal(s[k], saved["optimizer"]["state"][p][k]) for k in s)
