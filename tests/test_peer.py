"""Sharing without a coordinator (algo=peer; docs/sharing.md, "Peer sharing").

Each vehicle fits its own group policy with the coordinator's GroupPolicyLearner on its own latest
contribution and the latest of k peers: the fit is the coordinator's regression on exactly those
k + 1 contributions, a peer that cannot be reached is its newest copy held, the vehicle's checkpoint
carries the fit's state, the scheme composes and runs serially, bad sharing.peers values are refused
by name, and on Ray a stopped, then killed, vehicle leaves the others learning.
"""
from __future__ import annotations

import dataclasses
import io
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from fleet_ray.config import SharingConfig
from fleet_ray.core import AgentContribution, AgentValues
from fleet_ray.fleet.peer import LocalPeers, PeerGroup, peer_seed
from fleet_ray.fleet.run import run
from fleet_ray.validation import ConfigError
from fleet_config import tb_tags, tiny_config, train_cli
from test_group_learner import ACT, OBS, SPEC

B = 24


def values_contribution(i: int, rng: np.random.Generator, version: int = 0) -> AgentContribution:
    """A values contribution of vehicle i (sharing.contribution=values) with made-up values at B states."""
    values = AgentValues(mean=rng.uniform(-0.5, 0.5, (B, SPEC.n_cont)).astype(np.float32),
                         std=rng.uniform(0.1, 0.5, (B, SPEC.n_cont)).astype(np.float32),
                         logits=rng.normal(0, 1, (B, SPEC.n_disc)).astype(np.float32),
                         q_greedy=rng.normal(0, 1, B).astype(np.float32), v=rng.normal(0, 1, B).astype(np.float32))
    return AgentContribution(i, None, None, rng.uniform(OBS.low, OBS.high, (B, 6)).astype(np.float32),
                             values=values, networks_version=version, sample_seed=i)


def peer_config(bc_cache: Path, peers: int = 0, size: int = 5, **kw):
    cfg = tiny_config("peer", bc_cache, size=size, **kw)
    return dataclasses.replace(cfg, sharing=dataclasses.replace(cfg.sharing, peers=peers, minibatch_size=16))


class Unreachable:
    """A PeerExchange whose board does not answer (a restarting board actor)."""

    def publish(self, contribution):
        pass

    def offered(self, vehicle_id):
        return None

    def fetch(self, wanted):
        raise AssertionError("nothing is fetched while the board cannot be reached")


class Slow(LocalPeers):
    """The in-process exchange, with vehicle `slow`'s new contributions never arriving in time."""

    def __init__(self, slow: int):
        super().__init__()
        self.slow = slow

    def fetch(self, wanted):
        return {v: c for v, c in super().fetch(wanted).items() if v != self.slow}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("k", [0, 2])
def test_the_fit_is_the_coordinators_regression_on_its_own_and_k_peers_contributions(k, bc_cache):
    """With sharing.peers = k the fit uses exactly k + 1 contributions (own first; k = 0: every peer), and
    it is GroupPolicyLearner.update on them: the same group policy, bit for bit, as a coordinator's
    learner of the same seed fitting the same list."""
    from fleet_ray.sharing import GroupPolicyLearner

    cfg = peer_config(bc_cache, peers=k)
    rng = np.random.default_rng(7)
    peers = LocalPeers()
    for i in range(1, 5):
        peers.publish(values_contribution(i, rng, version=i))
    own = values_contribution(0, rng, version=3)
    group = PeerGroup(0, cfg, None, OBS, ACT)
    start = {n: t.clone() for n, t in group.learner.net.state_dict().items()}
    policy, diag = group.update(own, peers)
    used = group.last_fit
    assert used[0] == 0 and len(used) == (5 if k == 0 else k + 1) and len(set(used)) == len(used)
    assert diag["n_agents"] == len(used) and diag["peers_used"] == len(used) - 1 and diag["peers_missing"] == 0
    assert diag["kind"] == "peer_update" and policy.version == group.version == 1
    fetched = peers.fetch({v: str(v) for v in range(1, 5)})  # tokens 1..4: the offers in order
    assert diag["bytes_received"] == sum(fetched[v].nbytes for v in used[1:]) > 0
    lags = [3 - v for v in used[1:]]  # own networks_version 3, peer i's is i
    assert diag["peer_version_lag_mean"] == pytest.approx(np.mean(lags)) and diag["peer_version_lag_max"] == max(lags)
    reference = GroupPolicyLearner(OBS, ACT, list(cfg.agent.hidden_sizes), cfg.sharing, seed=peer_seed(cfg.seed, 0),
                                   initial_weights=start)
    expected, _ = reference.update([own] + [fetched[v] for v in used[1:]])
    assert _same(policy.weights, expected.weights)


def board_of_peers(rng: np.random.Generator, vehicles: range = range(1, 5)) -> LocalPeers:
    """An in-process board on which each of `vehicles` has offered a values contribution."""
    peers = LocalPeers()
    for i in vehicles:
        peers.publish(values_contribution(i, rng))
    return peers


def test_a_random_k_is_drawn_anew_at_every_fit_and_only_new_contributions_are_fetched(bc_cache):
    cfg = peer_config(bc_cache, peers=1)
    rng = np.random.default_rng(3)
    peers = board_of_peers(rng)
    group = PeerGroup(0, cfg, None, OBS, ACT)
    chosen, fetched = set(), []
    for _ in range(12):
        _, diag = group.update(values_contribution(0, rng), peers)
        assert diag["n_agents"] == 2
        chosen.add(group.last_fit[1])
        fetched.append(diag["peers_fetched"])
    assert len(chosen) >= 3  # not the same peer every time
    # a peer's contribution is fetched once: the board's offers did not change
    assert sum(fetched) == len(chosen) and set(group.held) == chosen


def test_a_peer_that_does_not_answer_is_its_newest_copy_held(bc_cache):
    cfg = peer_config(bc_cache)
    rng = np.random.default_rng(5)
    slow = Slow(slow=2)
    first = {i: values_contribution(i, rng, version=0) for i in (1, 2)}
    for c in first.values():
        slow.publish(c)
    group = PeerGroup(0, cfg, None, OBS, ACT)
    _, diag = group.update(values_contribution(0, rng, version=0), slow)
    assert group.last_fit == [0, 1] and diag["peers_missing"] == 1  # vehicle 2 never arrived: absent
    group.held[2] = ("old", first[2])  # as if a copy had arrived before it slowed down
    for i in (1, 2):
        slow.publish(values_contribution(i, rng, version=1))
    _, diag = group.update(values_contribution(0, rng, version=2), slow)
    assert group.last_fit == [0, 1, 2] and diag["peers_missing"] == 0 and diag["peers_fetched"] == 1
    assert group.held[2][1] is first[2] and diag["peer_version_lag_max"] == 2  # the copy held, two updates old
    # the board itself does not answer: the fit goes on with the copies held
    _, diag = group.update(values_contribution(0, rng, version=3), Unreachable())
    assert group.last_fit == [0, 1, 2] and diag["board_reachable"] == 0.0 and group.version == 3


def test_a_vehicle_that_left_no_longer_counts(bc_cache):
    cfg = peer_config(bc_cache)
    rng = np.random.default_rng(9)
    peers = LocalPeers()
    for i in (1, 2):
        peers.publish(values_contribution(i, rng))
    group = PeerGroup(0, cfg, None, OBS, ACT)
    group.update(values_contribution(0, rng), peers)
    assert group.last_fit == [0, 1, 2]
    peers.remove(1)
    peers.publish(values_contribution(1, rng))  # a message still in flight when it left: refused
    group.update(values_contribution(0, rng), peers)
    assert group.last_fit == [0, 2] and 1 not in group.held


def test_the_checkpoint_carries_the_fit_and_the_contributions_held(bc_cache):
    """A PeerGroup restored from its state_dict (through torch.save / torch.load(weights_only=True)) holds
    the same policy, Adam state, draw stream and contributions, and its next fit is the same bit for bit."""
    cfg = peer_config(bc_cache, peers=2)
    rng = np.random.default_rng(11)
    peers = board_of_peers(rng)
    a = PeerGroup(0, cfg, None, OBS, ACT)
    a.update(values_contribution(0, rng), peers)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = PeerGroup(0, cfg, None, OBS, ACT)
    b.load_state_dict(torch.load(buf, weights_only=True))
    assert b.version == a.version == 1 and set(b.held) == set(a.held)
    own = values_contribution(0, rng)
    pa, _ = a.update(own, peers)
    pb, _ = b.update(own, peers)
    assert a.last_fit == b.last_fit and _same(pa.weights, pb.weights)
    c = a.held[a.last_fit[1]][1]
    back = AgentContribution.from_state(c.to_state())
    assert back.nbytes == c.nbytes and back.networks_version == c.networks_version
    assert all(np.array_equal(getattr(back.values, k), getattr(c.values, k)) for k in AgentValues.FIELDS)


def test_the_scheme_row_has_no_coordinator_and_distils_from_peers():
    from fleet_ray.schemes import scheme

    peer = scheme("peer")
    assert not peer.has_coordinator and peer.distils_from_peers and peer.exchanges
    assert peer.learns_locally and peer.regularised_by_group and peer.sends_contribution
    assert not (peer.sends_experience or peer.takes_central_at_route_start or peer.evaluates_central)
    assert not scheme("individual").exchanges and scheme("shared").exchanges and not scheme("shared").distils_from_peers


def test_peer_composes_from_its_config_file():
    from hydra import compose, initialize_config_dir

    from fleet_ray.train import CONF_DIR, to_run_config

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = to_run_config(compose("config", overrides=["algo=peer", "preset=smoke", "sharing.peers=1"]))
    assert cfg.algo == "peer" and cfg.sharing.peers == 1


def test_a_serial_peer_run_fits_every_vehicles_group_policy_from_k_peers(tmp_path, bc_cache):
    """3 vehicles, sharing.peers=1, 2 routes of 2 segments, serial: every vehicle fits its own group
    policy after every update (timings kind peer_update, TensorBoard vehicle_<i>/peer/), from itself
    and exactly one peer once any peer has offered; its group version rises; checkpoints hold the fit;
    bytes moved count what the vehicles fetched; fleet-ray-eval finds the vehicles' group policies."""
    from fleet_ray.evaluation import trained_policies
    from fleet_ray.fleet.checkpoint import CheckpointDir

    cfg = peer_config(bc_cache, peers=1, size=3)
    summary = run(cfg, tmp_path, quiet=True)
    m = pd.read_parquet(tmp_path / "metrics.parquet")
    assert sorted(zip(m.vehicle, m.route_idx)) == [(v, r) for v in range(3) for r in range(2)]
    for _, rows in m.sort_values("route_idx").groupby("vehicle"):
        assert rows.group_version.tolist() == [2, 4]  # two fits per route, one after each update
    t = pd.read_parquet(tmp_path / "timings.parquet")
    fits = t[t.kind == "peer_update"].sort_values(["vehicle", "index"])
    assert len(fits) == 12 and (t.vehicle >= 0).all()  # no coordinator rows
    # Serial lockstep: vehicle 0's first fit comes before anyone has offered; from then on k + 1 = 2.
    assert fits[(fits.vehicle == 0) & (fits["index"] == 0)].n_agents.item() == 1
    later = fits[~((fits.vehicle == 0) & (fits["index"] == 0))]
    assert (later.n_agents == 2).all() and (later.bytes_received > 0).any() and fits.t_total_s.gt(0).all()
    learner_bytes = t[t.kind == "learner_update"].bytes_sent.sum()
    assert summary["bytes_moved"] == learner_bytes + fits.bytes_received.sum()
    tags = tb_tags(tmp_path / "tb")
    assert {f"vehicle_{i}/peer/final_loss" for i in range(3)} <= tags and "vehicle_1/peer/peer_version_lag_mean" in tags
    state = CheckpointDir(tmp_path / "checkpoints" / "vehicle_1").load_latest(buffer=False)[1]
    assert state["peer"]["learner"]["version"] == 4 and state["group"]["version"] == 4
    assert len(state["peer"]["held"]) >= 1 and state["peer"]["own"]["vehicle_id"] == 1
    names = set(trained_policies(tmp_path, cfg, "group"))
    assert names == {f"group_of_vehicle_{i}" for i in range(3)}


def test_a_resumed_serial_peer_run_ends_with_the_rows_of_an_uninterrupted_one(tmp_path, bc_cache):
    """The vehicles' checkpoints carry their group fits and the contributions they hold, and a resumed run
    offers the restored contributions again: 1 route, then resume to 2, gives the 2-route run's rows."""
    cfg = peer_config(bc_cache, size=2, num_routes=2)
    run(cfg, tmp_path / "whole", quiet=True)
    run(dataclasses.replace(cfg, fleet=dataclasses.replace(cfg.fleet, num_routes=1)), tmp_path / "parts", quiet=True)
    run(dataclasses.replace(cfg, resume=True), tmp_path / "parts", quiet=True)
    cols = ["vehicle", "route_idx", "route_name", "reward_per_step", "mpg", "accel_rmse", "group_version"]
    whole, parts = (pd.read_parquet(tmp_path / d / "metrics.parquet")[cols].sort_values(cols[:2]).reset_index(drop=True)
                    for d in ("whole", "parts"))
    pd.testing.assert_frame_equal(parts, whole)


# ----- on Ray ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_runtime():
    import ray

    from fleet_ray.config import RayConfig
    from fleet_ray.fleet.ray_runner import init_ray

    init_ray(RayConfig(mode="local"))
    yield ray
    ray.shutdown()


def _rows(path: Path) -> pd.DataFrame | None:
    try:
        return pd.read_parquet(path)
    except Exception:  # not written yet
        return None


def test_a_stopped_then_killed_vehicle_leaves_the_others_learning(tmp_path, bc_cache, ray_runtime):
    """Ray, 3 vehicles, 3 routes. Once vehicle 0 has checkpointed its first route it is stopped (SIGSTOP:
    a slow vehicle that answers nothing) until vehicles 1 and 2 have each fitted their group policy
    (a peer_update row timed after the stop) and finished another route, then killed (SIGKILL; Ray
    restarts it from its checkpoint). The third route leaves them a fit to make after the stop even
    when they run a route ahead of vehicle 0. Meanwhile their rows keep coming, their group
    versions rise, and their fits still pool vehicle 0's newest copy they hold (its networks falling
    behind theirs); the run completes with every row once."""
    cfg = peer_config(bc_cache, size=3, num_routes=3, mode="local")
    ckpt, metrics = tmp_path / "checkpoints" / "vehicle_0", tmp_path / "metrics.parquet"
    timings = tmp_path / "timings.parquet"
    seen: dict = {}

    def progress(rows: pd.DataFrame | None) -> dict[int, tuple[int, int]]:
        """Vehicles 1 and 2: (rows, newest group version) in the metrics table so far."""
        return {v: (0, -1) if rows is None or not (rows.vehicle == v).any() else
                (int((rows.vehicle == v).sum()), int(rows[rows.vehicle == v].group_version.max())) for v in (1, 2)}

    def stop_then_kill():
        deadline = time.time() + 1500  # generous: the 2 cores are shared (the test's timeout ends it first)
        while time.time() < deadline and not ((ckpt / "ckpt_000001.pt").exists() and (ckpt / "actor.pid").exists()):
            time.sleep(0.05)
        if not (ckpt / "ckpt_000001.pt").exists():
            return
        pid = int((ckpt / "actor.pid").read_text())
        os.kill(pid, signal.SIGSTOP)
        seen.update(pid=pid, t_stop=time.time(), before=progress(_rows(metrics)))
        deadline = time.time() + 600
        while time.time() < deadline:
            now, fits = progress(_rows(metrics)), _rows(timings)
            fitted = fits is not None and all(((fits.kind == "peer_update") & (fits.vehicle == v)
                                               & (fits.wall_clock_s > seen["t_stop"])).any() for v in (1, 2))
            if fitted and all(now[v][0] > seen["before"][v][0] for v in (1, 2)):
                seen["during"] = now
                break
            time.sleep(0.2)
        seen["t_kill"] = time.time()
        os.kill(pid, signal.SIGKILL)

    fault = threading.Thread(target=stop_then_kill, daemon=True)
    fault.start()
    summary = run(cfg, tmp_path, quiet=True)
    fault.join(timeout=5)
    assert "during" in seen, f"vehicles 1 and 2 made no progress while vehicle 0 was stopped: {seen}"
    stopped_s = seen["t_kill"] - seen["t_stop"]
    print(f"vehicle 0 stopped {stopped_s:.1f} s: rows/group versions of vehicles 1, 2 {seen['before']} -> "
          f"{seen['during']}; restarted in {summary['max_recovery_s']:.1f} s")
    for v in (1, 2):  # rows kept coming and group versions rose while vehicle 0 answered nothing
        assert seen["during"][v][0] > seen["before"][v][0] and seen["during"][v][1] > seen["before"][v][1]
    t = pd.read_parquet(tmp_path / "timings.parquet")
    fits = t[t.kind == "peer_update"]
    for v in (1, 2):
        mine = fits[fits.vehicle == v].sort_values("index")
        window = mine[(mine.wall_clock_s > seen["t_stop"]) & (mine.wall_clock_s < seen["t_kill"])]
        assert len(window) >= 1 and (window.n_agents == 3).all()  # vehicle 0's copy held still counts
    m = pd.read_parquet(metrics)
    assert sorted(zip(m.vehicle, m.route_idx)) == [(v, r) for v in range(3) for r in range(3)]
    assert summary["actor_restarts"] >= 1 and int((ckpt / "actor.pid").read_text()) != seen["pid"]
    for _, rows in m.sort_values("route_idx").groupby("vehicle"):
        assert rows.group_version.is_monotonic_increasing


# Last in the file: fleet-ray-train in process leaves Hydra's log handlers on the test's captured stream.
def test_sharing_peers_out_of_range_is_refused_by_name(tmp_path, bc_cache, monkeypatch, capsys):
    with pytest.raises(ConfigError, match=r"sharing.peers=-1: expected an integer >= 0 \(0 = every peer\)"):
        SharingConfig(peers=-1)
    with pytest.raises(ConfigError, match=r"sharing.peers=5: expected an integer in \[0, 4\] \(fleet.size=5"):
        peer_config(bc_cache, peers=5)
    status, err = train_cli(monkeypatch, capsys, "algo=peer", "preset=smoke", "ray=serial", "fleet.size=3",
                            "sharing.peers=3", f"hydra.run.dir={tmp_path / 'run'}")
    assert status == 2 and "sharing.peers=3: expected an integer in [0, 2]" in err
    assert not (tmp_path / "run").exists()
