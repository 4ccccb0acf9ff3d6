"""algo=subgroup: k-means on hand-made features, the assignment by route, K = 1 == shared, checkpoints."""
from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch

from fleet_ray.core import AgentContribution, GroupPolicy
from fleet_ray.routes import build_scenario
from fleet_ray.routes.config import ScenarioConfig
from fleet_ray.sharing import GroupPolicyLearner, SharingConfig
from fleet_ray.sharing.subgroup import SubgroupLearner, kmeans, route_features
from test_group_learner import ACT, OBS, random_contribution

HIDDEN = [16, 16]
CFG = SharingConfig(regression_iterations=4, states_per_agent=24, num_action_samples=4, minibatch_size=0)


def test_kmeans_finds_the_three_clusters_and_keeps_their_labels():
    f = np.array([[0.0, 0.0], [10.0, 0.0], [0.2, 0.1], [10.1, 0.2], [5.0, 9.0], [5.2, 8.9]])
    labels, centroids = kmeans(f, 3)
    assert labels[0] == labels[2] and labels[1] == labels[3] and labels[4] == labels[5]
    assert len(set(labels)) == 3 and labels[0] == 0  # seeded from row 0
    np.testing.assert_allclose(centroids[labels[1]], [10.05, 0.1])
    # Seeded from the previous centroids, a reordered fleet keeps every cluster's label.
    again, _ = kmeans(f[::-1], 3, centroids)
    np.testing.assert_array_equal(again, labels[::-1])


def test_kmeans_with_fewer_vehicles_than_subgroups_and_identical_vehicles():
    labels, centroids = kmeans(np.array([[1.0], [3.0]]), 3)
    assert list(labels) == [0, 1] and not np.isfinite(centroids[2]).all()  # subgroup 2 is empty
    # A vehicle that arrives later is seeded into the empty subgroup.
    labels, _ = kmeans(np.array([[1.0], [3.0], [20.0]]), 3, centroids)
    assert list(labels) == [0, 1, 2]
    labels, _ = kmeans(np.zeros((4, 2)), 2)
    assert list(labels) == [0, 0, 0, 0]


def test_route_features_group_the_s3_vehicles_by_route_type():
    """Scenario III: vehicle i drives routes of type i % 3 (urban, suburban, highway). States taken
    from each vehicle's own training routes cluster into exactly those three subgroups."""
    from fleet_ray.env import OEMController, PowertrainEnv

    scenario = build_scenario(ScenarioConfig(name="s3_adaptation", n_synth_routes=2, route_length_s=1800.0), 6)
    rng = np.random.default_rng(0)
    states = []
    for i in range(6):
        env = PowertrainEnv(scenario.sample_training_route(i, rng), randomize=True)
        oem, (obs, _), visited = OEMController(env.config), env.reset(seed=i), []
        for _ in range(1800):
            visited.append(obs)
            obs, _, term, trunc, _ = env.step(oem(obs))
            if term or trunc:
                break
        states.append(np.asarray(visited)[rng.choice(len(visited), 200)])
    labels, _ = kmeans(route_features(states, env.observation_space.low, env.observation_space.high), 3)
    assert [labels[i] for i in range(6)] == [labels[i % 3] for i in range(6)]
    assert len(set(labels)) == 3


def _contributions(n: int, rng: np.random.Generator) -> list[AgentContribution]:
    return [random_contribution(i, HIDDEN, 24, rng) for i in range(n)]


def test_one_subgroup_is_the_shared_scheme_bit_for_bit():
    rng = np.random.default_rng(1)
    init = GroupPolicyLearner(OBS, ACT, HIDDEN, CFG, seed=9).published().weights
    shared = GroupPolicyLearner(OBS, ACT, HIDDEN, CFG, seed=3, initial_weights=init)
    sub = SubgroupLearner(OBS, ACT, HIDDEN, dataclasses.replace(CFG, num_subgroups=1), seed=3, initial_weights=init)
    for _ in range(2):
        contributions = _contributions(3, rng)
        g_shared, d_shared = shared.update(contributions)
        g_sub, d_sub = sub.update(contributions)
        assert g_sub.version == g_shared.version and not g_sub.subgroups
        for k, v in g_shared.weights.items():
            assert torch.equal(v, g_sub.weights[k]), k
        assert d_sub["final_loss"] == d_shared["final_loss"]


def test_each_vehicle_gets_its_subgroups_policy():
    rng = np.random.default_rng(2)
    contributions = _contributions(4, rng)
    for c in contributions[2:]:  # vehicles 2, 3 drive somewhere else entirely
        c.states = c.states + np.float32(50.0)
    sub = SubgroupLearner(OBS, ACT, HIDDEN, dataclasses.replace(CFG, num_subgroups=2), seed=0)
    policy, diag = sub.update(contributions)
    assert policy.assignment == {0: 0, 1: 0, 2: 1, 3: 1}
    assert diag["subgroups_used"] == 2.0 and diag["subgroup_of_3"] == 1.0 and diag["n_agents"] == 4.0
    assert len(policy.policies) == 2
    for vid, j in policy.assignment.items():
        mine = policy.for_vehicle(vid)
        assert mine.version == policy.version and not mine.subgroups
        assert all(torch.equal(mine.weights[k], policy.subgroups[j][k]) for k in mine.weights)
    # The two subgroups were fitted on different members: different policies.
    assert not all(torch.equal(policy.subgroups[0][k], policy.subgroups[1][k]) for k in policy.subgroups[0])
    # A vehicle the coordinator has not assigned yet takes subgroup 0's.
    assert policy.for_vehicle(7).weights is policy.subgroups[0]
    # A subgroup without members this update keeps its policy.
    before = {k: v.clone() for k, v in policy.subgroups[1].items()}
    policy, _ = sub.update(contributions[:2])
    assert all(torch.equal(before[k], policy.subgroups[1][k]) for k in before)


def test_checkpoint_round_trip_continues_identically():
    rng = np.random.default_rng(3)
    cfg = dataclasses.replace(CFG, num_subgroups=2)
    a = SubgroupLearner(OBS, ACT, HIDDEN, cfg, seed=0)
    a.update(_contributions(3, rng))
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    b = SubgroupLearner(OBS, ACT, HIDDEN, cfg, seed=5)
    b.load_state_dict(torch.load(io.BytesIO(buf.getvalue()), weights_only=True))
    nxt = _contributions(3, rng)
    pa, _ = a.update(nxt)
    pb, _ = b.update(nxt)
    assert pa.version == pb.version == 2 and pa.assignment == pb.assignment
    for wa, wb in zip(pa.subgroups, pb.subgroups):
        assert all(torch.equal(wa[k], wb[k]) for k in wa)
    with pytest.raises(Exception, match="num_subgroups = 3"):
        SubgroupLearner(OBS, ACT, HIDDEN, dataclasses.replace(CFG, num_subgroups=3)).load_state_dict(a.state_dict())


def test_a_plain_group_policy_is_its_own_view():
    g = GroupPolicy(4, {"w": torch.zeros(1)})
    assert g.for_vehicle(2) is g and g.policies == [g.weights]


def test_num_subgroups_must_be_positive():
    from fleet_ray.validation import ConfigError

    with pytest.raises(ConfigError, match=r"sharing.num_subgroups=0: expected an integer >= 1"):
        SharingConfig(num_subgroups=0)
