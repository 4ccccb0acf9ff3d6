"""Sharing without a coordinator (algo=peer; docs/sharing.md, "Peer sharing").

Each vehicle owns a `PeerGroup`: after its learner update it offers its contribution to the other
vehicles and fits its own group policy, with the coordinator's `GroupPolicyLearner` (the same
regression, warm-started), on its own latest contribution and the latest contributions of
`sharing.peers` peers (0 = every peer, else k drawn at random at every fit). It regularises towards
that policy by Eq. (agent), as a shared vehicle does towards the published one. Nothing is
published, and no vehicle waits for another: a peer that is slow, restarting or gone is represented
by the newest copy of its contribution the vehicle holds, or is absent.

Plain classes: `PeerGroup`, `PeerBoard` (the latest offer of every vehicle, kept as given: the
contribution itself in process, an object reference on Ray) and `LocalPeers` (the serial runner's
in-process `PeerExchange`). fleet_ray/fleet/ray_runner.py puts a `PeerBoard` in an actor and gives
each vehicle actor an exchange that moves contributions as object references.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Mapping

import gymnasium as gym
import numpy as np
import torch

from fleet_ray.agents.replay import rng_state_in, rng_state_out
from fleet_ray.core import AgentContribution, GroupPolicy, PeerExchange, PeerOffer

if TYPE_CHECKING:
    from fleet_ray.config import RunConfig


def peer_seed(seed: int, vehicle_id: int) -> int:
    """The seed of vehicle `vehicle_id`'s group learner (its minibatches) and of its draws of k peers:
    a stream of its own, apart from its training streams."""
    return int(np.random.SeedSequence([seed, vehicle_id, 3]).generate_state(1)[0])


class PeerBoard:
    """The latest contribution each vehicle has offered, by vehicle id, as (token, payload): the payload is
    stored as given and never looked into. A vehicle that has left the fleet (`remove`) is dropped and
    refused from then on."""

    def __init__(self) -> None:
        self._entries: dict[int, tuple[str, Any]] = {}
        self._left: set[int] = set()

    def offer(self, vehicle_id: int, token: str, payload: Any) -> None:
        """Vehicle `vehicle_id`'s latest contribution (replaces its previous one)."""
        if vehicle_id not in self._left:
            self._entries[int(vehicle_id)] = (str(token), payload)

    def entries(self, exclude: int) -> tuple[dict[int, tuple[str, Any]], list[int]]:
        """Every vehicle's (token, payload) but `exclude`'s, and the vehicles that have left."""
        return {v: e for v, e in self._entries.items() if v != exclude}, sorted(self._left)

    def remove(self, vehicle_id: int) -> None:
        """Vehicle `vehicle_id` has left the fleet (fleet.leave): its contribution no longer counts."""
        self._left.add(int(vehicle_id))
        self._entries.pop(int(vehicle_id), None)


class LocalPeers:
    """The in-process PeerExchange (the serial runner, benchmarks): every vehicle reads the board at once;
    a token is the offer's sequence number."""

    def __init__(self) -> None:
        self.board = PeerBoard()
        self._offers = 0

    def publish(self, contribution: AgentContribution) -> None:
        self._offers += 1
        self.board.offer(contribution.vehicle_id, str(self._offers), contribution)

    def offered(self, vehicle_id: int) -> PeerOffer:
        entries, left = self.board.entries(vehicle_id)
        return PeerOffer({v: token for v, (token, _) in entries.items()}, frozenset(left))

    def fetch(self, wanted: Mapping[int, str]) -> dict[int, AgentContribution]:
        entries, _ = self.board.entries(-1)
        return {v: entries[v][1] for v, token in wanted.items() if v in entries and entries[v][0] == token}

    def remove(self, vehicle_id: int) -> None:
        self.board.remove(vehicle_id)


class PeerGroup:
    """A vehicle's own group policy in algo=peer: a GroupPolicyLearner (the coordinator's class) fitted
    after every learner update on the vehicle's own contribution and its peers' latest ones."""

    update_kind = "peer_update"

    def __init__(self, vehicle_id: int, cfg: "RunConfig", initial_weights: Mapping[str, torch.Tensor] | None,
                 obs_space: gym.spaces.Box, action_space: gym.Space):
        from fleet_ray.sharing.group_learner import GroupPolicyLearner

        self.vehicle_id = int(vehicle_id)
        self.k = int(cfg.sharing.peers)  # 0 = every peer
        seed = peer_seed(cfg.seed, vehicle_id)
        self.learner = GroupPolicyLearner(obs_space, action_space, list(cfg.agent.hidden_sizes), cfg.sharing, seed=seed,
                                          initial_weights=initial_weights)
        self.rng = np.random.default_rng(seed)
        self.own: AgentContribution | None = None  # the vehicle's latest contribution
        self.held: dict[int, tuple[str, AgentContribution]] = {}  # peer id -> (token, its newest contribution held)
        self.last_fit: list[int] = []  # the vehicles whose contributions the last fit used, own first

    @property
    def version(self) -> int:
        return self.learner.version

    def published(self) -> GroupPolicy:
        """The vehicle's current group policy, stamped with its own fit count."""
        return self.learner.published()

    def choose(self, candidates: list[int]) -> list[int]:
        """The peers of one fit: every candidate (sharing.peers = 0, or no more candidates than k), else k
        of them drawn without replacement (the only draw from this stream)."""
        if self.k == 0 or self.k >= len(candidates):
            return list(candidates)
        return sorted(int(v) for v in self.rng.choice(candidates, size=self.k, replace=False))

    def update(self, own: AgentContribution, peers: PeerExchange) -> tuple[GroupPolicy, dict[str, float]]:
        """Fit the group policy on `own` and the chosen peers' latest contributions (a new version); the
        fit's diagnostics with the exchange's: peers chosen / used / missing / fetched, bytes fetched,
        how many updates each peer's networks are behind this vehicle's (peer_version_lag_*)."""
        t0, wall, c0 = time.perf_counter(), time.time(), time.process_time()
        self.own = own
        offer = peers.offered(self.vehicle_id)
        if offer is not None:
            for v in offer.left:
                self.held.pop(v, None)
            candidates = sorted((set(offer.tokens) | set(self.held)) - set(offer.left) - {self.vehicle_id})
        else:  # the board cannot be reached: the copies held
            candidates = sorted(self.held)
        chosen = self.choose(candidates)
        wanted = {v: offer.tokens[v] for v in chosen
                  if offer is not None and v in offer.tokens and self.held.get(v, ("",))[0] != offer.tokens[v]}
        got = peers.fetch(wanted) if wanted else {}
        for v, c in got.items():
            self.held[v] = (wanted[v], c)
        t_exchange = time.perf_counter() - t0
        used = [self.held[v][1] for v in chosen if v in self.held]
        self.last_fit = [own.vehicle_id] + [c.vehicle_id for c in used]
        group, diag = self.learner.update([own] + used)
        lags = [own.networks_version - c.networks_version for c in used]
        diag = dict(diag, kind=self.update_kind, n_agents=float(len(used) + 1), peers_chosen=float(len(chosen)),
                    peers_used=float(len(used)), peers_missing=float(len(chosen) - len(used)),
                    peers_fetched=float(len(got)), board_reachable=float(offer is not None),
                    peer_version_lag_mean=float(np.mean(lags)) if lags else 0.0,
                    peer_version_lag_max=float(max(lags)) if lags else 0.0,
                    bytes_pooled=diag["bytes_received"], bytes_received=float(sum(c.nbytes for c in got.values())),
                    bytes_sent=0.0, t_exchange_s=t_exchange, t_regression_s=diag["t_total_s"],
                    t_total_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0, wall_clock_s=wall)
        return group, diag

    # ----- state ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The group learner (policy, Adam state, generator, version), the draw stream, the vehicle's own
        latest contribution and the peers' held ones: tensors, numbers, strings, lists and dicts only."""
        return {"learner": self.learner.state_dict(), "rng": rng_state_out(self.rng),
                "own": None if self.own is None else self.own.to_state(),
                "held": [{"vehicle": v, "token": token, "contribution": c.to_state()}
                         for v, (token, c) in sorted(self.held.items())]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.learner.load_state_dict(state["learner"])
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = rng_state_in(state["rng"])
        self.own = None if state["own"] is None else AgentContribution.from_state(state["own"])
        self.held = {int(h["vehicle"]): (str(h["token"]), AgentContribution.from_state(h["contribution"]))
                     for h in state["held"]}
