"""K group policies instead of one (the paper's future work, Sec. 6: "subgroups of agents").

The coordinator assigns the contributing vehicles to K subgroups by what they drive, then distils
one group policy per subgroup from its members' contributions exactly as the shared scheme does
(`GroupPolicyLearner`, paper Eq. regression); each vehicle is regularised towards its subgroup's
policy (Eq. agent). K = 1 is the shared scheme: the same learner, seeded the same, fitted on the
same contributions, so the same group policy bit for bit (tested).

Assignment (docs/sharing.md, "Subgroups"): each vehicle is described by the mean observation over
everything it has driven itself (`AgentContribution.driven_state_mean`; a contribution without it
falls back to the mean of its B replay states), scaled by the observation bounds; the vehicles are
clustered with k-means. Not the replay states alone: every buffer starts with the
same clone rollouts, which dominate the samples for the first routes and hide the route type. The states a
vehicle visits are a function of its routes (speed, demanded acceleration, gear), so this is a
clustering by route statistics that needs no route metadata. The alternative, the divergence
between the vehicles' policies on pooled states, says nothing at the start (every vehicle starts
from the same clone) and chases the policies' own noise later. Clusters are seeded from the
previous update's centroids, so a subgroup keeps its label (and its policy) from one update to
the next; the first update seeds them by farthest-point selection from the first contribution
(vehicle 0 in the serial runner, the first to arrive on Ray).
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
import torch

from fleet_ray.core import AgentContribution, GroupPolicy
from fleet_ray.sharing.config import SharingConfig
from fleet_ray.sharing.group_learner import GroupPolicyLearner
from fleet_ray.validation import require

KMEANS_ITERATIONS = 50


def route_features(states: Sequence[np.ndarray], low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """[N, d]: each vehicle's mean state scaled by the observation bounds, (mean - low) / (high - low).
    The bounds are fixed, so centroids carried from one update to the next stay meaningful, and no
    dimension is blown up: the clone's state std (the networks' normalisation) is ~0 for flags that are
    nearly always set, which would make their 1 % differences outweigh a 10 m/s difference in speed."""
    means = np.stack([np.asarray(s, dtype=np.float64).mean(0) for s in states])
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    return (means - low) / np.where(high > low, high - low, 1.0)


def kmeans(features: np.ndarray, k: int, init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(labels [N], centroids [k, d]): Lloyd's algorithm, deterministic. `init` seeds the centroids
    (the previous update's); without it, farthest-point seeding from row 0. A centroid that loses
    every member stays where it was (its subgroup is empty this update)."""
    n, d = features.shape
    require(k >= 1, "k", k, "an integer >= 1")
    centroids = np.full((k, d), np.inf) if init is None else np.asarray(init, dtype=np.float64).copy()
    # Unseeded centroids (the first update, or fewer vehicles than subgroups so far): farthest-point
    # picks among the vehicles, starting from row 0; left at infinity (empty) when none are left.
    for j in range(k):
        if np.isfinite(centroids[j]).all():
            continue
        seeds = [c for c in centroids if np.isfinite(c).all()]
        if not seeds:
            centroids[j] = features[0]
            continue
        dist = np.min(((features[:, None, :] - np.stack(seeds)[None]) ** 2).sum(-1), axis=1)
        if dist.max() > 0:
            centroids[j] = features[int(np.argmax(dist))]
    labels = np.full(n, -1)
    for _ in range(KMEANS_ITERATIONS):
        new = np.argmin(((features[:, None, :] - centroids[None]) ** 2).sum(-1), axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            if np.any(labels == j):
                centroids[j] = features[labels == j].mean(0)
    return labels, centroids


class SubgroupLearner:
    """K `GroupPolicyLearner`s and the assignment of vehicles to them (the coordinator's learner
    protocol, fleet_ray.core.CoordinatorLearner)."""

    update_kind = "group_update"

    def __init__(self, obs_space: gym.spaces.Box, action_space: gym.Space, hidden: list[int],
                 cfg: SharingConfig, seed: int = 0, initial_weights: Mapping[str, torch.Tensor] | None = None):
        self.k = cfg.num_subgroups
        self.obs_low, self.obs_high = (np.asarray(b, dtype=np.float64).ravel() for b in (obs_space.low, obs_space.high))
        # Subgroup 0 is seeded as the shared scheme's single group learner: K = 1 is that scheme.
        seeds = [seed] + [int(np.random.SeedSequence([seed, j]).generate_state(1)[0]) for j in range(1, self.k)]
        self.groups = [GroupPolicyLearner(obs_space, action_space, hidden, cfg, seed=s, initial_weights=initial_weights)
                       for s in seeds]
        self.assignment: dict[int, int] = {}
        self.centroids: np.ndarray | None = None
        self._version = 0

    def published(self) -> GroupPolicy:
        if self.k == 1:
            return GroupPolicy(self._version, self.groups[0].published().weights)
        subs = [g.published().weights for g in self.groups]
        return GroupPolicy(self._version, subs[0], subs, dict(self.assignment))

    def update(self, contributions: Sequence[AgentContribution],
               experience: Sequence[Mapping[str, Any]] = ()) -> tuple[GroupPolicy, dict[str, float]]:
        require(len(contributions) >= 1, "contributions", len(contributions), "at least one AgentContribution")
        driven = [c.driven_state_mean if c.driven_state_mean is not None else np.asarray(c.states).mean(0)
                  for c in contributions]
        features = route_features([np.asarray(d)[None] for d in driven], self.obs_low, self.obs_high)
        labels, self.centroids = kmeans(features, self.k, self.centroids)
        self.assignment = {c.vehicle_id: int(j) for c, j in zip(contributions, labels)}
        diag: dict[str, float] = {}
        for j, group in enumerate(self.groups):
            members = [c for c in contributions if self.assignment[c.vehicle_id] == j]
            if not members:
                continue
            _, d = group.update(members)
            for key, value in d.items():
                if key.startswith("t_") or key in ("final_loss", "pooled_states", "bytes_received",
                                                   "contributions_as_values"):
                    diag[key] = diag.get(key, 0.0) + float(value)  # summed over subgroups
                elif key in ("values_max_abs_diff", "values_group_max_abs_diff"):
                    diag[key] = max(diag.get(key, 0.0), float(value))  # the worst subgroup (contribution=both)
                elif key.startswith(("kl_group_agent_", "zeta_mean_")) and key[-1].isdigit():
                    diag[key] = float(value)  # per vehicle: each vehicle is in one subgroup
                else:
                    diag[f"subgroup_{j}/{key}"] = float(value)
        self._version += 1
        policy = self.published()
        kls = [diag[f"kl_group_agent_{c.vehicle_id}"] for c in contributions]
        diag.update({f"subgroup_of_{vid}": float(j) for vid, j in self.assignment.items()},
                    n_agents=float(len(contributions)), subgroups_used=float(len(set(self.assignment.values()))),
                    bytes_received_per_agent=diag["bytes_received"] / len(contributions),
                    kl_group_agent_mean=float(np.mean(kls)), kl_group_agent_max=float(np.max(kls)),
                    group_version=float(self._version))
        return policy, diag

    def state_dict(self) -> dict[str, Any]:
        return {"version": self._version, "groups": [g.state_dict() for g in self.groups],
                "assignment": {str(v): j for v, j in self.assignment.items()},
                "centroids": None if self.centroids is None else torch.as_tensor(self.centroids)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        require(len(state["groups"]) == self.k, "checkpoint subgroups", len(state["groups"]),
                f"sharing.num_subgroups = {self.k}")
        for g, s in zip(self.groups, state["groups"]):
            g.load_state_dict(s)
        self.assignment = {int(v): int(j) for v, j in state["assignment"].items()}
        self.centroids = None if state["centroids"] is None else state["centroids"].double().numpy()
        self._version = int(state["version"])
