"""A vehicle: its environment, its MPO learner, its training routes (paper Sec. 3.3, left column).

A plain class. The serial runner calls its methods in lockstep; the Ray runner wraps it in
`ray.remote` (fleet_ray/fleet/ray_runner.py) and calls `run_route`.

One training route (a work shift) is cut into segments of `fleet.update_interval_s` simulated
seconds; after each segment the vehicle runs one learner update (schemes that learn locally)
and hands the coordinator what its scheme shares: for shared and subgroup, its sampled states with
either its networks or, by default, the values the group regression needs at them, computed here
with its own networks (sharing.contribution; docs/sharing.md, "Contributions"). With algo=peer there
is no coordinator: the vehicle offers that contribution to its peers and fits its own group policy
on it and its peers' latest ones (fleet_ray/fleet/peer.py).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fleet_ray.agents.bc import StartingPoint
from fleet_ray.agents.networks import resolve_hidden_dtype
from fleet_ray.agents.probe import Probe, probe_critic, probe_states
from fleet_ray.agents.replay import rng_state_in, rng_state_out
from fleet_ray.config import RunConfig
from fleet_ray.core import AgentContribution, Exchange, GroupPolicy, PeerExchange, SegmentOutput, VehicleLearner
from fleet_ray.env import PowertrainEnv, evaluate
from fleet_ray.fleet.builder import VehicleParts, build_vehicle_parts, vehicle_seed
from fleet_ray.fleet.checkpoint import CheckpointDir
from fleet_ray.fleet.peer import PeerGroup
from fleet_ray.schemes import scheme
from fleet_ray.sharing.batched import agent_values

STOCHASTIC_METRICS = ("reward_per_step", "mpg", "accel_rmse", "shifts_per_km")
# Critic probe columns of a metrics row (NaN on routes without a probe; fleet.critic_probe_every).
PROBE_METRICS = ("probe_sign_agreement", "probe_gap_mae", "probe_critic_bias", "probe_mc_self_agreement")
# Validated rollback columns (fleet.validation_every): the greedy policy's reward/step on the vehicle's
# validation route (NaN on routes without a validation) and whether the best policy was reloaded.
VALIDATION_METRICS = ("validation_reward_per_step", "rolled_back")


def contribution_seed(seed: int, vehicle_id: int, update: int) -> int:
    """The seed of the M value actions of vehicle `vehicle_id`'s contribution after its `update`-th
    update (AgentContribution.sample_seed): its own stream, so computing values on the vehicle
    draws nothing from the training streams, and both protocols draw the same actions."""
    return int(np.random.SeedSequence([seed, vehicle_id, update, 2]).generate_state(1)[0])


class Vehicle:
    def __init__(self, vehicle_id: int, cfg: RunConfig, start: StartingPoint | dict[str, torch.Tensor] | None,
                 checkpoint_dir: str | Path | None = None, *, parts: VehicleParts | None = None):
        """`start`: the common StartingPoint (policy, warmed-up critic, the clone's experience), or
        policy weights alone (a fresh critic and an empty buffer); `build_vehicle_parts` makes the
        vehicle's parts from it. `parts`: parts built elsewhere instead (then `start` is not read)."""
        if parts is None:
            if start is None:
                raise ValueError(f"vehicle {vehicle_id}: give a start or its parts (both None)")
            parts = build_vehicle_parts(vehicle_id, cfg, start)
        self.id = vehicle_id
        self.cfg = cfg
        self.scheme = scheme(cfg.algo)
        self.scenario = parts.scenario
        self.learner: VehicleLearner = parts.learner
        self.peer: PeerGroup | None = parts.peer
        self.rng = parts.rng
        self.routes_done = 0
        self.sim_time_s = 0.0
        self.group: GroupPolicy | None = None
        self.last_row: dict[str, Any] = {}  # the metrics row of the last finished route
        self.driven_obs_sum: np.ndarray | None = None  # sum and count of the observations it has driven through
        self.driven_steps = 0
        self.updates = 0
        self.collisions = 0
        self._ckpt = CheckpointDir(Path(checkpoint_dir)) if checkpoint_dir else None
        self._env: PowertrainEnv | None = None
        self._probes: list[Probe] | None = None  # the critic probe's states, chosen at the first probe
        self._validation_route = None  # drawn at the first validation (fleet.validation_every)
        self.best: tuple[float, dict[str, Any]] | None = None  # (validation score, what a rollback reloads)
        self.rollbacks = 0
        self.restored_from: int | None = self.restore()
        self._cursor = self.learner.transitions_added  # replay-buffer index up to which experience was sent

    # ----- joining a running fleet (fleet.join) ----------------------------------------------
    def join(self, published: GroupPolicy | None, route_idx: int) -> None:
        """Join the fleet at route `route_idx`: a new truck gets the fleet's current controller (the
        published policy, its own subgroup's) where its scheme reads one; otherwise the clone. The
        anchor stays the common start. A vehicle restored from a checkpoint has joined already."""
        if self.routes_done >= route_idx:
            return
        self.routes_done = route_idx
        if published is not None and self.scheme.reads_published:
            mine = published.for_vehicle(self.id)
            self.learner.load_policy_weights(mine.weights)
            if self.scheme.regularised_by_group:
                self.group = mine

    # ----- one training route -------------------------------------------------------------
    def start_route(self, central: GroupPolicy | None = None) -> str:
        """Draw the next work shift; IMPALA schemes reset their policy to the central one."""
        if central is not None and self.scheme.takes_central_at_route_start:
            self.learner.load_policy_weights(central.weights)
            self.group = central
        if self.validates and self.best is None:  # the policy it starts from is the first best
            self.best = (self.validation_score(), self._restorable())
        route = self.scenario.sample_training_route(self.id, self.rng)
        self._env = PowertrainEnv(route, self.cfg.env, randomize=True)
        self._obs, _ = self._env.reset(seed=int(self.rng.integers(2**31 - 1)))
        self._steps_left = int(round(route.duration_s / self.cfg.env.dt))  # as the env counts them
        self._route_name = route.name
        return route.name

    def run_segment(self, group: GroupPolicy | None = None, peers: PeerExchange | None = None) -> SegmentOutput:
        """Drive update_interval_s simulated seconds, then learn and share (paper Alg. 1 left). `peers`:
        algo=peer's exchange, where the contribution is offered and the peers' are fetched."""
        if self.peer is not None and peers is None:
            raise ValueError(f"algo={self.cfg.algo!r}: vehicle {self.id} needs a PeerExchange (peers=None)")
        if group is not None and self.scheme.regularised_by_group and group.version > self.group_version:
            self.group = group.for_vehicle(self.id)
        env, learner, cfg = self._env, self.learner, self.cfg
        n = min(self._steps_left, int(round(cfg.fleet.update_interval_s / cfg.env.dt)))
        obs = self._obs
        c0 = time.process_time()
        driven = np.zeros_like(obs, dtype=np.float64)
        for _ in range(n):
            driven += obs
            action, logp = learner.act(obs)
            next_obs, reward, terminated, truncated, info = env.step(action)
            truncated = truncated or (self._steps_left == 1)
            learner.observe(obs, action, reward, next_obs, terminated, truncated, logp)
            self._steps_left -= 1
            if terminated or truncated:
                self.collisions += int(bool(info.get("collision", False)))
                if self._steps_left <= 0:
                    break
                obs, _ = env.reset(seed=int(self.rng.integers(2**31 - 1)))  # collision: restart the shift
            else:
                obs = next_obs
        self._obs = obs
        self.driven_obs_sum = driven if self.driven_obs_sum is None else self.driven_obs_sum + driven
        self.driven_steps += n
        self.sim_time_s += n * cfg.env.dt
        out = SegmentOutput(self.id, n, self._steps_left <= 0, sim_cpu_s=time.process_time() - c0)
        if self.scheme.sends_experience:  # this segment's transitions, straight from the replay buffer
            out.experience, self._cursor = learner.export_transitions(self._cursor)
            out.bytes_sent += int(sum(a.nbytes for a in out.experience.values()))
        if self.scheme.learns_locally:
            c1 = time.process_time()
            group_policy = self.group if self.scheme.regularised_by_group else None
            out.learner = dict(learner.update(group_policy=group_policy))
            out.learn_cpu_s = time.process_time() - c1
            self.updates += 1
        if self.scheme.sends_contribution:
            c1 = time.process_time()
            out.contribution, values_s = self.contribution()
            if values_s is not None:  # the vehicle-side cost of the values (TensorBoard vehicle_<i>/learner/)
                cpu = time.process_time() - c1
                out.learner.update(contribution_values_s=values_s, contribution_values_cpu_s=cpu)
                out.learn_cpu_s += cpu
            out.bytes_sent += out.contribution.nbytes
            if self.peer is not None:  # offered once, fetched by the peers that choose it
                c1 = time.process_time()
                peers.publish(out.contribution)
                self.group, out.peer = self.peer.update(out.contribution, peers)
                out.learn_cpu_s += time.process_time() - c1
        return out

    def offer_latest(self, peers: PeerExchange) -> None:
        """algo=peer, after a restart or a resume: offer the latest contribution this vehicle's checkpoint
        holds again (the board's copy went with the old process or run), unless its routes are done."""
        if self.peer is not None and self.peer.own is not None and self.routes_done < self.cfg.fleet.routes_of(self.id).stop:
            peers.publish(self.peer.own)

    def contribution(self) -> tuple[AgentContribution, float | None]:
        """What this vehicle sends the coordinator now (sharing.contribution): B states sampled from its
        replay buffer with its networks ("networks", the paper's protocol), with pi_i, Q_i(s, a_g) and
        V_i(s) there computed with those networks ("values"), or both; and the seconds the values took
        (None when none were computed)."""
        cfg, learner, sh = self.cfg, self.learner, self.cfg.sharing
        states = learner.sample_states(sh.states_per_agent)
        c = AgentContribution(
            vehicle_id=self.id, policy=None, critic=None, states=states, group_version_used=self.group_version,
            driven_state_mean=(self.driven_obs_sum / max(self.driven_steps, 1)).astype(np.float32),
            networks_version=learner.networks_version,
            sample_seed=contribution_seed(cfg.seed, self.id, self.updates))
        if sh.contribution in ("networks", "both"):
            c.policy, c.critic = learner.policy_weights(), learner.critic_weights()
        if sh.contribution not in ("values", "both"):
            return c, None
        t0 = time.perf_counter()
        c.values = agent_values(learner.policy, learner.critic, states, learner.spec, sh.value_action_sampling,
                                sh.num_action_samples, c.sample_seed, sh.eval_chunk_rows,
                                resolve_hidden_dtype(sh.eval_dtype, learner.device), sh.fused_elu)
        return c, time.perf_counter() - t0

    def finish_route(self, central: GroupPolicy | None = None, latest_version: int = -1) -> dict[str, Any]:
        """Evaluate greedily on the deterministic evaluation route; checkpoint; one metrics row."""
        if central is not None and self.scheme.evaluates_central:
            self.learner.load_policy_weights(central.weights)  # IMPALA acts with the central policy
            self.group = central
        c0 = time.process_time()
        validation = self.validate()  # before the evaluation: a reloaded best policy is the one evaluated
        row = dict(evaluate(lambda o: self.learner.act(o, greedy=True)[0], self.scenario.eval_route, self.cfg.env))
        # The stochastic policy beside the greedy one (it is what drives and what the critic judges); its
        # own generator, so the evaluation leaves the training stream of random numbers untouched.
        # fleet.eval_stochastic=false: not driven, NaN columns.
        stoch: dict[str, Any] = {k: float("nan") for k in STOCHASTIC_METRICS}
        if self.cfg.fleet.eval_stochastic:
            eval_rng = np.random.default_rng([vehicle_seed(self.cfg.seed, self.id), self.routes_done])
            with self.learner.acting_with(eval_rng):
                stoch = evaluate(lambda o: self.learner.act(o)[0], self.scenario.eval_route, self.cfg.env)
        row.update({f"stoch_{k}": float(stoch[k]) for k in STOCHASTIC_METRICS})
        row.update(self.critic_probe(), **validation)
        used = self.group_version
        row.update(eval_cpu_s=time.process_time() - c0, vehicle=self.id, route_idx=self.routes_done, route_name=self._route_name,
                   sim_time_s=self.sim_time_s, group_version=used,
                   policy_lag=max(0, latest_version - used) if used >= 0 else 0)
        self.routes_done += 1
        self._env = None
        # The row travels in the checkpoint too: a driver stopped after the checkpoint was written but
        # before it wrote the row gets it back on resume (fleet_ray/fleet/run.py).
        self.last_row = {k: v.item() if isinstance(v, np.generic) else v for k, v in row.items()
                         if isinstance(v, (int, float, str, np.generic))}
        if self._ckpt is not None and self.routes_done % self.cfg.fleet.checkpoint_every == 0:
            self._ckpt.save(self.routes_done, self.state_dict())
        return row

    @property
    def validates(self) -> bool:
        """Whether this vehicle validates its policy (fleet.validation_every): only where it learns the
        policy it drives (not the IMPALA schemes, whose vehicles take the central policy)."""
        s = self.scheme
        return bool(self.cfg.fleet.validation_every) and s.learns_locally and not s.takes_central_at_route_start

    def validation_score(self) -> float:
        """The greedy policy's reward/step over the vehicle's validation route: one work shift drawn once,
        with its own generator, from the routes it trains on (never the evaluation route)."""
        if self._validation_route is None:
            rng = np.random.default_rng(np.random.SeedSequence([vehicle_seed(self.cfg.seed, self.id), 3]))
            self._validation_route = self.scenario.sample_training_route(self.id, rng)
        policy = lambda o: self.learner.act(o, greedy=True)[0]  # noqa: E731
        return float(evaluate(policy, self._validation_route, self.cfg.env)["reward_per_step"])

    def validate(self) -> dict[str, float]:
        """Every fleet.validation_every routes: score the policy; above the best it becomes the best, more
        than fleet.rollback_tolerance below it the best is reloaded (fleet.rollback_restores: the policy,
        target policy and acting copy, or also the critics, duals and optimisers; the buffer goes on). The
        VALIDATION_METRICS columns of the route's row."""
        f = self.cfg.fleet
        if not self.validates or (self.routes_done + 1) % f.validation_every or self.best is None:
            return {"validation_reward_per_step": float("nan"), "rolled_back": 0}
        score, rolled = self.validation_score(), 0
        if score > self.best[0]:
            self.best = (score, self._restorable())
        elif score < self.best[0] - f.rollback_tolerance:
            if f.rollback_restores == "learner":
                self.learner.load_learning_state(self.best[1])
            else:
                self.learner.load_policy_weights(self.best[1])
            self.rollbacks, rolled = self.rollbacks + 1, 1
        return {"validation_reward_per_step": score, "rolled_back": rolled}

    def _restorable(self) -> dict[str, Any]:
        """What a rollback reloads (fleet.rollback_restores): the policy's weights, or the learner's
        networks, targets, duals and optimisers."""
        if self.cfg.fleet.rollback_restores == "learner":
            return self.learner.learning_state()
        return self.learner.policy_weights()

    def critic_probe(self) -> dict[str, float]:
        """Every fleet.critic_probe_every routes: the critic's Q per operable gear action against
        Monte-Carlo returns of the current policy (fleet_ray/agents/probe.py) on fixed states of the
        evaluation route (a greedy rollout of the starting policy); NaN columns on other routes. Its
        own generator: the training stream of random numbers is untouched."""
        f = self.cfg.fleet
        if not f.critic_probe_every or (self.routes_done + 1) % f.critic_probe_every:
            return {k: float("nan") for k in PROBE_METRICS}
        if self._probes is None:
            route, env_cfg = self.scenario.eval_route, self.cfg.env
            self._probes = probe_states(self.learner.start_policy, self.learner.spec, lambda: PowertrainEnv(route, env_cfg, randomize=False),
                                        f.critic_probe_states)
        res = probe_critic(self.learner, self._probes, f.critic_probe_horizon, f.critic_probe_rollouts,
                           seed=int(np.random.SeedSequence([vehicle_seed(self.cfg.seed, self.id), self.routes_done, 1])
                                    .generate_state(1)[0]))
        return {"probe_sign_agreement": res["sign_agreement"], "probe_gap_mae": res["gap_mae"],
                "probe_critic_bias": res["critic_bias"], "probe_mc_self_agreement": res["mc_self_agreement"]}

    def run_route(self, exchange: Exchange, peers: PeerExchange | None = None
                  ) -> tuple[dict[str, Any], list[SegmentOutput]]:
        """A whole route against an exchange, and the peers' (algo=peer) (used by the Ray actor;
        asynchronous sharing)."""
        central = exchange.latest() if self.scheme.takes_central_at_route_start else None
        self.start_route(central)
        outs = []
        while True:
            group = exchange.latest() if self.scheme.regularised_by_group else None
            out = self.run_segment(group, peers)
            exchange.submit(out)
            outs.append(out)
            if out.route_done:
                break
        central = exchange.latest() if self.scheme.evaluates_central else None
        return self.finish_route(central, exchange.latest_version()), outs

    # ----- state ----------------------------------------------------------------------------
    @property
    def group_version(self) -> int:
        return self.group.version if self.group is not None else -1

    def state_dict(self) -> dict[str, Any]:
        state = {
            "learner": self.learner.state_dict(), "routes_done": self.routes_done,
            "sim_time_s": self.sim_time_s, "updates": self.updates, "collisions": self.collisions,
            "rng": rng_state_out(self.rng),
            "group": None if self.group is None else {"version": self.group.version, "weights": self.group.weights},
            "last_row": dict(self.last_row),
            "peer": None if self.peer is None else self.peer.state_dict(),
            "best": None if self.best is None else {"score": self.best[0], "reload": self.best[1],
                                                    "rollbacks": self.rollbacks},
            "driven": {"steps": self.driven_steps,
                       "obs_sum": None if self.driven_obs_sum is None else torch.as_tensor(self.driven_obs_sum)},
        }
        state["buffer"] = self.learner.buffer_state()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state["learner"])
        if "buffer" in state:
            self.learner.load_buffer_state(state["buffer"])
        self.routes_done = int(state["routes_done"])
        self.sim_time_s = float(state["sim_time_s"])
        self.updates = int(state["updates"])
        self.collisions = int(state["collisions"])
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = rng_state_in(state["rng"])
        self.last_row = dict(state.get("last_row", {}))
        driven = state.get("driven", {"steps": 0, "obs_sum": None})
        self.driven_steps = int(driven["steps"])
        self.driven_obs_sum = None if driven["obs_sum"] is None else driven["obs_sum"].numpy()
        g = state["group"]
        self.group = None if g is None else GroupPolicy(int(g["version"]), dict(g["weights"]))
        if self.peer is not None and state.get("peer") is not None:
            self.peer.load_state_dict(state["peer"])
        best = state.get("best")  # absent in checkpoints of runs before fleet.validation_every
        # what a rollback reloads ("policy": policy weights, in checkpoints before fleet.rollback_restores)
        self.best = None if best is None else (float(best["score"]), dict(best.get("reload", best.get("policy"))))
        self.rollbacks = 0 if best is None else int(best["rollbacks"])

    def restore(self) -> int | None:
        """Load the newest readable checkpoint, if any; returns the routes it had done."""
        if self._ckpt is None:
            return None
        found = self._ckpt.load_latest()
        if found is None:
            return None
        self.load_state_dict(found[1])
        return self.routes_done

    def pid(self) -> int:
        import os

        return os.getpid()
