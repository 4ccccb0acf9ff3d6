"""The learning schemes, one row each: who acts with what, who learns, what is sent, what the
coordinator does with it and what comes back (paper Section 2, Fig. central_framework).

The vehicle, the coordinator and the runners ask the scheme; none of them compares scheme names.
Adding a scheme is a row here and a `conf/algo/<name>.yaml` (docs/fleet.md, "Schemes").

| scheme | vehicles learn | sent to the coordinator | coordinator | vehicles take the published policy |
|---|---|---|---|---|
| individual | MPO on their own replay | nothing | none | never |
| shared | MPO + KL to the group policy (Eq. agent) | pi_i, Q_i, sampled states | distils the group policy (Eq. group) | as the KL target, whenever a newer version is out |
| subgroup | MPO + KL to its subgroup's policy | pi_i, Q_i, sampled states | clusters the vehicles by the states they visit, distils one group policy per subgroup | its subgroup's, as the KL target |
| impala | no | transitions | one MPO learner on the pooled replay | acts with it: loaded at each route start and for evaluation |
| modified_impala | MPO on their own replay | transitions | as impala | loaded at each route start, then learnt from locally |
| peer | MPO + KL to its own group policy | pi_i, Q_i, sampled states, offered to the other vehicles | none: each vehicle distils its own group policy from its and k peers' latest contributions | never (nothing is published) |
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping

if TYPE_CHECKING:  # the table is read by the config module: no heavy imports at module level
    import gymnasium as gym
    import torch

    from fleet_ray.core import CoordinatorLearner

    from fleet_ray.agents.bc import StartingPoint

    # (run config, the run's start, observation space, action space) -> the coordinator's learner. The
    # start is the common StartingPoint, or policy weights alone. The run config is typed Any:
    # fleet_ray.config imports this table, so this module does not import it.
    CoordinatorFactory = Callable[[Any, "StartingPoint | Mapping[str, torch.Tensor]", gym.spaces.Box, gym.Space],
                                  CoordinatorLearner]
    # The coordinator learner's state_dict (what its checkpoint holds under "learner") -> the published
    # policies' weights, one per group policy.
    PublishedReader = Callable[[Mapping[str, Any]], list[Mapping[str, torch.Tensor]]]


@dataclass(frozen=True)
class Scheme:
    name: str
    learns_locally: bool  # vehicles run MPO updates on their own replay buffer
    regularised_by_group: bool  # ... with the KL term towards the published (group) policy
    sends_contribution: bool  # vehicles send (pi_i, Q_i, sampled states) after each update
    sends_experience: bool  # vehicles send the segment's transitions
    takes_central_at_route_start: bool  # vehicles load the published policy when a route starts
    evaluates_central: bool  # vehicles load the published policy before their evaluation
    coordinator: "CoordinatorFactory | None" = None  # builds the coordinator's learner; None: no coordinator
    published_name: str = ""  # what the published policy is called (eval tables, logs)
    # Reads the published policies out of the coordinator's checkpointed learner state (fleet-ray-eval);
    # None where there is no coordinator.
    published_policies: "PublishedReader | None" = None
    # Each vehicle distils its own group policy (fleet_ray.fleet.peer.PeerGroup) from its own latest
    # contribution and those of sharing.peers peers, offered to each other without a coordinator.
    distils_from_peers: bool = False
    # Reads a vehicle's own group policy out of its checkpoint (what fleet_ray.fleet.peer keeps under
    # "peer"; fleet-ray-eval; None before its first distillation); None where no vehicle keeps one.
    own_group_policy: "Callable[[Mapping[str, Any]], Mapping[str, torch.Tensor] | None] | None" = None

    @property
    def has_coordinator(self) -> bool:
        return self.coordinator is not None

    @property
    def exchanges(self) -> bool:
        """Whether the vehicles exchange anything (through a coordinator or with each other): the serial
        runner does it in lockstep, Ray asynchronously."""
        return self.has_coordinator or self.distils_from_peers

    def published_names(self, count: int) -> list[str]:
        """What `count` published policies are called: the published name, or name_j for one of several
        (algo=subgroup with sharing.num_subgroups > 1)."""
        return [self.published_name] if count == 1 else [f"{self.published_name}_{j}" for j in range(count)]

    @property
    def reads_published(self) -> bool:
        """Whether vehicles ever read the published policy."""
        return self.regularised_by_group or self.takes_central_at_route_start or self.evaluates_central


def _start_policy(start):
    """The policy weights of a start (a StartingPoint, or the weights themselves)."""
    return getattr(start, "policy", start)


def _group_learner(cfg, start, obs_space, action_space):
    from fleet_ray.sharing import GroupPolicyLearner

    return GroupPolicyLearner(obs_space, action_space, list(cfg.agent.hidden_sizes), cfg.sharing, seed=cfg.seed,
                              initial_weights=_start_policy(start))


def _subgroup_learner(cfg, start, obs_space, action_space):
    from fleet_ray.sharing.subgroup import SubgroupLearner

    return SubgroupLearner(obs_space, action_space, list(cfg.agent.hidden_sizes), cfg.sharing, seed=cfg.seed,
                           initial_weights=_start_policy(start))


def _central_learner(cfg, start, obs_space, action_space):
    from fleet_ray.sharing.impala import CentralLearner

    return CentralLearner(obs_space, action_space, cfg.agent, seed=cfg.seed, start=start)


# The published policies in each coordinator learner's state_dict (GroupPolicyLearner, SubgroupLearner,
# CentralLearner: fleet_ray/sharing/).
def _group_policy(state):
    return [state["net"]]


def _subgroup_policies(state):
    return [group["net"] for group in state["groups"]]


def _central_policy(state):
    return [state["learner"]["policy"]]


def _own_group_policy(vehicle_state):
    peer = vehicle_state.get("peer")
    return None if peer is None else peer["learner"]["net"]


SCHEME_TABLE: dict[str, Scheme] = {s.name: s for s in (
    Scheme("individual", learns_locally=True, regularised_by_group=False, sends_contribution=False,
           sends_experience=False, takes_central_at_route_start=False, evaluates_central=False),
    Scheme("shared", learns_locally=True, regularised_by_group=True, sends_contribution=True,
           sends_experience=False, takes_central_at_route_start=False, evaluates_central=False,
           coordinator=_group_learner, published_name="group", published_policies=_group_policy),
    Scheme("subgroup", learns_locally=True, regularised_by_group=True, sends_contribution=True,
           sends_experience=False, takes_central_at_route_start=False, evaluates_central=False,
           coordinator=_subgroup_learner, published_name="group", published_policies=_subgroup_policies),
    Scheme("impala", learns_locally=False, regularised_by_group=False, sends_contribution=False,
           sends_experience=True, takes_central_at_route_start=True, evaluates_central=True,
           coordinator=_central_learner, published_name="central", published_policies=_central_policy),
    Scheme("modified_impala", learns_locally=True, regularised_by_group=False, sends_contribution=False,
           sends_experience=True, takes_central_at_route_start=True, evaluates_central=False,
           coordinator=_central_learner, published_name="central", published_policies=_central_policy),
    Scheme("peer", learns_locally=True, regularised_by_group=True, sends_contribution=True,
           sends_experience=False, takes_central_at_route_start=False, evaluates_central=False,
           distils_from_peers=True, own_group_policy=_own_group_policy),
)}
SCHEMES = tuple(SCHEME_TABLE)


def scheme(name: str) -> Scheme:
    """The scheme called `name` (RunConfig validates cfg.algo against SCHEMES)."""
    from fleet_ray.validation import require

    require(name in SCHEME_TABLE, "algo", name, f"one of {list(SCHEMES)}")
    return SCHEME_TABLE[name]
