"""The fleet coordinator (paper Sec. 3.3, right column; Fig. central_framework).

It keeps the latest contribution of every vehicle (its sampled states with the values the
regression needs there, or with its networks pi_i, Q_i: sharing.contribution) and the experience
that has arrived, and updates its scheme's learner (fleet_ray/schemes.py) with them: the group
policy's distillation (shared) or one central MPO learner on the pooled experience (impala,
modified_impala). Schemes without a coordinator (individual) have none. A plain class;
fleet_ray/fleet/ray_runner.py wraps it in `ray.remote`.
"""
from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import torch

from fleet_ray.config import RunConfig
from fleet_ray.core import AgentContribution, CoordinatorLearner, GroupPolicy, SegmentOutput, state_dict_nbytes
from fleet_ray.schemes import scheme

if TYPE_CHECKING:
    from fleet_ray.agents.bc import StartingPoint


class Coordinator:
    def __init__(self, cfg: RunConfig, start: "StartingPoint | dict[str, torch.Tensor]", obs_space: gym.spaces.Box,
                 action_space: gym.Space):
        """`start`: the run's StartingPoint (IMPALA's central learner begins where each vehicle does),
        or policy weights alone."""
        self.cfg = cfg
        self.scheme = scheme(cfg.algo)
        if self.scheme.coordinator is None:
            raise ValueError(f"algo={cfg.algo!r} has no coordinator")
        self._lock = threading.Lock()
        self._contributions: dict[int, AgentContribution] = {}
        self._new = 0  # contributions / experience chunks since the last update
        self._experience: list[dict] = []  # handed to the learner by update(), never concurrently with learning
        self._left: set[int] = set()  # vehicles that have left the fleet (fleet.leave)
        self.updates = 0
        self.learner: CoordinatorLearner = self.scheme.coordinator(cfg, start, obs_space, action_space)
        self._published = self.learner.published()

    # ----- exchange -------------------------------------------------------------------------
    def submit(self, out: SegmentOutput) -> None:
        with self._lock:
            if out.vehicle_id in self._left:  # a message still in flight when its vehicle left
                return
            if out.contribution is not None:
                self._contributions[out.vehicle_id] = out.contribution
                self._new += 1
            if out.experience is not None:
                self._experience.append(out.experience)
                self._new += 1

    def remove(self, vehicle_id: int) -> None:
        """Vehicle `vehicle_id` has left the fleet: its contribution no longer weighs in any later
        update, and anything it still sends is dropped."""
        with self._lock:
            self._left.add(vehicle_id)
            self._contributions.pop(vehicle_id, None)

    def has_new(self) -> bool:
        return self._new > 0

    def latest(self) -> GroupPolicy:
        return self._published

    def latest_version(self) -> int:
        return self._published.version

    # ----- learning -------------------------------------------------------------------------
    def update(self) -> dict[str, Any] | None:
        """One group (or central) update with what has arrived; None when nothing is new."""
        with self._lock:
            if self._new == 0:
                return None
            self._new = 0
            contributions = list(self._contributions.values())
            experience, self._experience = self._experience, []
        t0, wall = time.perf_counter(), time.time()
        c0 = time.process_time()
        policy, diag = self.learner.update(contributions, experience)
        diag = dict(diag, kind=self.learner.update_kind,
                    n_agents=len(contributions) if self.scheme.sends_contribution else self.cfg.fleet.size)
        if self.scheme.sends_contribution:
            lags = [policy.version - 1 - c.group_version_used for c in contributions if c.group_version_used >= 0]
            diag["mean_policy_lag"] = float(sum(lags) / len(lags)) if lags else 0.0
        diag.setdefault("t_total_s", time.perf_counter() - t0)
        diag["bytes_sent"] = sum(state_dict_nbytes(w) for w in policy.policies)
        diag["cpu_s"] = time.process_time() - c0
        diag["wall_clock_s"] = wall
        diag["version"] = policy.version
        self._published = policy
        self.updates += 1
        return diag

    # ----- state ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The learner, the update count, the vehicles that left and every vehicle's latest contribution
        (each update regresses on all of them, not only on those new since the last)."""
        with self._lock:
            held = [c.to_state() for _, c in sorted(self._contributions.items())]
        return {"learner": self.learner.state_dict(), "updates": self.updates, "left": sorted(self._left),
                "contributions": held}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state["learner"])
        self.updates = int(state["updates"])
        self._left = {int(v) for v in state.get("left", [])}
        # absent in checkpoints written before they were kept: the first update then has the new ones only
        held = (AgentContribution.from_state(c) for c in state.get("contributions", []))
        self._contributions = {c.vehicle_id: c for c in held}
        self._published = self.learner.published()
