"""fleet_ray's interfaces: read this file first.

The data flow is one way: routes -> environment -> Vehicle (acts, stores, learns) ->
Coordinator (distils) -> Vehicles. Every part below is a plain Python object; only
`fleet_ray.fleet.ray_runner` wraps Vehicle and Coordinator in `ray.remote`.

The loop a runner drives, per vehicle and training route (paper Section 3.3 pseudocode):

    route = scenario.sample_training_route(vehicle_idx, rng)
    for each simulated step:                    # Vehicle.run_route
        action, logp = learner.act(obs)        # VehicleLearner.act
        learner.observe(transition)            # replay buffer
        every update_interval_s: learner.update(group_policy)   # VehicleLearner.update
            -> AgentContribution to the coordinator               (shared scheme: the states and
               either the networks or the values the regression needs at them)
    metrics = evaluate(learner greedy policy, scenario.eval_route)

and, on the coordinator, whenever contributions have arrived:

    group = group_learner.update(contributions)  # advantage-weighted regression
    publish GroupPolicy(version, weights) once    # one ray.put for the whole fleet
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ContextManager, Mapping, Protocol, Sequence

import numpy as np
import torch

class VehicleLearner(Protocol):
    """What a Vehicle needs of its learner (fleet_ray.agents.MPOLearner implements it): acting,
    experience, the update, the start and the anchor, checkpoint state, and the networks its
    contributions are computed with. The agents package's own functions that the vehicle hands its
    learner to (StartingPoint.begin, the critic probe) take the MPOLearner itself."""

    spec: Any  # the action layout (fleet_ray.agents.networks.ActionSpec)
    policy: torch.nn.Module
    critic: torch.nn.Module
    device: torch.device

    def act(self, obs: np.ndarray, greedy: bool = False) -> tuple[Any, float]:
        """An environment action for one observation, and its behaviour log-probability."""

    def acting_with(self, rng: np.random.Generator) -> ContextManager[None]:
        """act() draws its noise from `rng` inside the block; the training stream is back after it."""

    def observe(self, obs: np.ndarray, action: Any, reward: float, next_obs: np.ndarray,
                terminated: bool, truncated: bool, behaviour_logp: float) -> None:
        """Store one transition in the replay buffer."""

    def observe_batch(self, batch: Mapping[str, np.ndarray]) -> None: ...

    def export_transitions(self, since: int = 0) -> tuple[dict[str, np.ndarray], int]: ...

    def sample_states(self, n: int) -> np.ndarray: ...

    @property
    def transitions_added(self) -> int: ...

    @property
    def networks_version(self) -> int: ...

    @property
    def start_policy(self) -> torch.nn.Module: ...

    def update(self, group_policy: "GroupPolicy | None" = None, num_batches: int | None = None,
               policy_step: bool = True) -> dict[str, float]:
        """One learner update (n batches, each a critic then a policy step); diagnostics out."""

    def policy_weights(self) -> dict[str, torch.Tensor]: ...

    def critic_weights(self) -> dict[str, torch.Tensor]: ...

    def load_policy_weights(self, weights: Mapping[str, torch.Tensor]) -> None: ...

    def set_anchor(self, weights: Mapping[str, torch.Tensor] | None) -> None: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...

    def learning_state(self) -> dict[str, Any]:
        """The networks, targets, duals and optimisers: where the learning has got to."""

    def load_learning_state(self, state: Mapping[str, Any]) -> None: ...

    def buffer_state(self) -> dict[str, Any]: ...

    def load_buffer_state(self, state: Mapping[str, Any]) -> None: ...


@dataclass
class GroupPolicy:
    """A published group policy: PolicyNet weights stamped with a version number.

    With subgroups (algo=subgroup, K > 1) it carries every subgroup's policy and which vehicle
    belongs to which; `weights` is then subgroup 0's, and a vehicle takes its own with
    `for_vehicle`. One object for the whole fleet either way (one `ray.put`)."""

    version: int
    weights: dict[str, torch.Tensor]
    subgroups: list[dict[str, torch.Tensor]] = field(default_factory=list)
    assignment: dict[int, int] = field(default_factory=dict)  # vehicle id -> subgroup index

    @property
    def policies(self) -> list[dict[str, torch.Tensor]]:
        """Every policy this message carries (what crosses the network)."""
        return self.subgroups or [self.weights]

    def for_vehicle(self, vehicle_id: int) -> "GroupPolicy":
        """The policy vehicle `vehicle_id` is regularised towards (its subgroup's; a vehicle not yet
        assigned, e.g. one that has just joined, takes subgroup 0's)."""
        if not self.subgroups:
            return self
        return GroupPolicy(self.version, self.subgroups[self.assignment.get(vehicle_id, 0)])


@dataclass
class AgentValues:
    """What the group regression needs from agent i at its B sampled states, computed by the vehicle
    with its own networks (sharing.contribution=values; fleet_ray.sharing.batched.agent_values):
    the regression targets of Eqs. (reg_disc) / (reg_cont) and the two critic values of
    Eq. (advantage). float32 arrays, leading axis B (the contribution's states, in order)."""

    mean: np.ndarray  # pi_i's Gaussian mean (normalised torque), [B, n_cont]
    std: np.ndarray  # pi_i's Gaussian std, [B, n_cont]
    logits: np.ndarray  # pi_i's gear logits, [B, n_disc]
    q_greedy: np.ndarray  # Q_i(s, a_g) at the greedy action, [B]
    v: np.ndarray  # V_i(s) of Eq. (value), [B]

    FIELDS = ("mean", "std", "logits", "q_greedy", "v")

    @property
    def nbytes(self) -> int:
        return int(sum(np.asarray(getattr(self, k)).nbytes for k in self.FIELDS))


@dataclass
class AgentContribution:
    """What a vehicle sends the coordinator after an update (paper Fig. central_framework).

    sharing.contribution=networks (the paper's protocol): pi_i and Q_i weights with the states; the
    coordinator evaluates them. values: the states with `values` (AgentValues), computed on the
    vehicle; policy and critic are None. both: all of it (the coordinator checks the values against
    its own pass over the networks)."""

    vehicle_id: int
    policy: dict[str, torch.Tensor] | None  # pi_i weights (None when only values are sent)
    critic: dict[str, torch.Tensor] | None  # Q_i weights
    states: np.ndarray  # B states sampled at random from its replay buffer, [B, obs_dim]
    group_version_used: int = -1  # the group policy version its last update regularised towards
    meta: dict[str, float] = field(default_factory=dict)
    # Mean observation over everything the vehicle itself has driven (not the clone's experience its
    # buffer was seeded with): what the subgroup scheme clusters vehicles by (docs/sharing.md).
    driven_state_mean: np.ndarray | None = None
    values: AgentValues | None = None  # pi_i, Q_i(s, a_g), V_i(s) at `states` (sharing.contribution=values)
    # The version of the networks that made it (the vehicle learner's update count): values describe
    # those networks, whatever the coordinator has published meanwhile.
    networks_version: int = -1
    # Seeds the M actions of V_i(s), Eq. (value), wherever V_i is computed (vehicle or coordinator), so
    # both protocols draw the same actions; None: the coordinator draws a seed from its own generator.
    sample_seed: int | None = None

    @property
    def nbytes(self) -> int:
        """Bytes of what crosses the network: the networks and/or the values, and the states."""
        return (state_dict_nbytes(self.policy or {}) + state_dict_nbytes(self.critic or {})
                + (self.values.nbytes if self.values is not None else 0) + int(np.asarray(self.states).nbytes))

    def to_state(self) -> dict[str, Any]:
        """As tensors, numbers and dicts (loadable with torch.load(weights_only=True)): what a checkpoint
        holds of a contribution (the coordinator's latest per vehicle, algo=peer's held ones)."""
        return {"vehicle_id": int(self.vehicle_id), "policy": None if self.policy is None else dict(self.policy),
                "critic": None if self.critic is None else dict(self.critic), "states": _tensor(self.states),
                "group_version_used": int(self.group_version_used), "meta": {k: float(v) for k, v in self.meta.items()},
                "driven_state_mean": _tensor(self.driven_state_mean), "networks_version": int(self.networks_version),
                "sample_seed": None if self.sample_seed is None else int(self.sample_seed),
                "values": None if self.values is None else {k: _tensor(getattr(self.values, k)) for k in AgentValues.FIELDS}}

    @classmethod
    def from_state(cls, s: Mapping[str, Any]) -> "AgentContribution":
        """to_state's inverse."""
        values = None if s["values"] is None else AgentValues(**{k: _array(s["values"][k]) for k in AgentValues.FIELDS})
        return cls(vehicle_id=int(s["vehicle_id"]), policy=s["policy"], critic=s["critic"], states=_array(s["states"]),
                   group_version_used=int(s["group_version_used"]), meta=dict(s["meta"]),
                   driven_state_mean=_array(s["driven_state_mean"]), values=values,
                   networks_version=int(s["networks_version"]), sample_seed=s["sample_seed"])


def _tensor(a: Any) -> torch.Tensor | None:
    return None if a is None else torch.as_tensor(np.array(a, copy=True))


def _array(t: torch.Tensor | None) -> np.ndarray | None:
    return None if t is None else t.numpy()


@dataclass
class SegmentOutput:
    """What one segment of a route produced; `contribution` / `experience` go to the coordinator."""

    vehicle_id: int
    steps: int
    route_done: bool
    contribution: AgentContribution | None = None
    experience: dict[str, np.ndarray] | None = None
    learner: dict[str, float] = field(default_factory=dict)
    sim_cpu_s: float = 0.0
    learn_cpu_s: float = 0.0  # the learner update and, with values contributions, the values pass (and algo=peer's group fit)
    bytes_sent: int = 0
    # algo=peer: the diagnostics of the vehicle's own group-policy fit after this segment's update
    # (fleet_ray.fleet.peer.PeerGroup.update; timings.parquet kind "peer_update"); empty otherwise.
    peer: dict[str, float] = field(default_factory=dict)


class Exchange(Protocol):
    """How a vehicle reaches the coordinator (in process, or a Ray actor handle)."""

    def latest(self) -> GroupPolicy | None: ...

    def latest_version(self) -> int: ...

    def submit(self, out: SegmentOutput) -> None: ...


@dataclass
class PeerOffer:
    """What the peer board holds for one vehicle's question (algo=peer): the token of every other
    vehicle's latest contribution on offer (a new token = a new contribution), and the vehicles that
    have left the fleet (fleet.leave), whose contributions no longer count."""

    tokens: dict[int, str]
    left: frozenset[int] = frozenset()


class PeerExchange(Protocol):
    """How a vehicle reaches its peers without a coordinator (algo=peer; in process, or through a Ray
    board actor that stores object references). No call waits for a peer: a slow or dead one is
    simply absent, or represented by the copy of it the vehicle already holds."""

    def publish(self, contribution: "AgentContribution") -> None:
        """Offer this vehicle's latest contribution to its peers (replaces its previous one)."""

    def offered(self, vehicle_id: int) -> PeerOffer | None:
        """The other vehicles' latest contributions on offer; None when the board cannot be reached now."""

    def fetch(self, wanted: Mapping[int, str]) -> dict[int, "AgentContribution"]:
        """The contributions {peer id: token} that arrive within a bounded wait; the others are left out."""


class CoordinatorLearner(Protocol):
    """What the coordinator's learner offers, whatever the scheme (fleet_ray/schemes.py): the group
    policy's distillation (shared) or the central MPO learner (impala, modified_impala)."""

    update_kind: str  # the `kind` of its rows in timings.parquet

    def published(self) -> GroupPolicy:
        """The policy the vehicles get now, stamped with its version."""

    def update(self, contributions: Sequence[AgentContribution],
               experience: Sequence[Mapping[str, np.ndarray]]) -> tuple[GroupPolicy, dict[str, float]]:
        """One update with what has arrived; the new published policy and diagnostics."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...


def state_dict_nbytes(state: Mapping[str, torch.Tensor]) -> int:
    """Bytes of the tensors in a state dict (what crosses the network)."""
    return int(sum(t.numel() * t.element_size() for t in state.values()))
