"""The fleet coordinator (paper Sec. 3.3, right column; Fig. central_framework).

`shared`: keeps the latest contribution (pi_i, Q_i, sampled states) of every vehicle and
distils the group policy from whatever has arrived. `impala` / `modified_impala`: one
central MPO learner trained on the pooled experience. `individual`: no coordinator.
A plain class; fleet_ray/fleet/ray_runner.py wraps it in `ray.remote`.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import gymnasium as gym
import torch

from fleet_ray.config import RunConfig
from fleet_ray.core import AgentContribution, GroupPolicy, state_dict_nbytes
from fleet_ray.fleet.vehicle import SegmentOutput
from fleet_ray.sharing import GroupPolicyLearner
from fleet_ray.sharing.impala import CentralLearner


class Coordinator:
    def __init__(self, cfg: RunConfig, init_policy: dict[str, torch.Tensor], obs_space: gym.spaces.Box,
                 action_space: gym.Space):
        self.cfg = cfg
        self.scheme = cfg.algo
        self._lock = threading.Lock()
        self._contributions: dict[int, AgentContribution] = {}
        self._new = 0  # contributions / experience chunks since the last update
        self._experience: list[dict] = []  # ingested by update(), never concurrently with learning
        self.updates = 0
        if self.scheme == "shared":
            self.learner: Any = GroupPolicyLearner(obs_space, action_space, list(cfg.agent.hidden_sizes),
                                                   cfg.sharing, seed=cfg.seed, initial_weights=init_policy)
        elif self.scheme in ("impala", "modified_impala"):
            self.learner = CentralLearner(obs_space, action_space, cfg.agent, seed=cfg.seed,
                                          initial_weights=init_policy)
        else:
            raise ValueError(f"algo={self.scheme!r} has no coordinator")
        self._published = self._policy()

    def _policy(self) -> GroupPolicy:
        return self.learner.group_policy() if self.scheme == "shared" else self.learner.policy()

    # ----- exchange -------------------------------------------------------------------------
    def submit(self, out: SegmentOutput) -> None:
        with self._lock:
            if out.contribution is not None:
                self._contributions[out.vehicle_id] = out.contribution
                self._new += 1
            if out.experience is not None:
                self._experience.append(out.experience)
                self._new += 1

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
        if self.scheme == "shared":
            policy, diag = self.learner.update(contributions)
            lags = [policy.version - 1 - c.group_version_used for c in contributions if c.group_version_used >= 0]
            diag = dict(diag, kind="group_update", n_agents=len(contributions),
                        mean_policy_lag=float(sum(lags) / len(lags)) if lags else 0.0)
        else:
            for batch in experience:
                self.learner.ingest(batch)
            diag = dict(self.learner.update(), kind="central_update", n_agents=self.cfg.fleet.size)
            policy = self.learner.policy()
        diag.setdefault("t_total_s", time.perf_counter() - t0)
        diag["bytes_sent"] = state_dict_nbytes(policy.weights)
        diag["cpu_s"] = time.process_time() - c0
        diag["wall_clock_s"] = wall
        diag["version"] = policy.version
        self._published = policy
        self.updates += 1
        return diag

    # ----- state ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"learner": self.learner.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state["learner"])
        self.updates = int(state["updates"])
        self._published = self._policy()
