"""The run's typed configuration: one tree of dataclasses, also the Hydra schema.

The entry point (fleet_ray.train) turns Hydra's DictConfig into a RunConfig at the top and
passes typed objects down; nothing below it reads a DictConfig.
"""
from __future__ import annotations

import dataclasses
import difflib
import re
import typing
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

from fleet_ray.agents.config import MPOConfig
from fleet_ray.env.config import EnvConfig, RewardWeights
from fleet_ray.routes.config import SCENARIOS, ScenarioConfig
from fleet_ray.schemes import SCHEME_TABLE, SCHEMES
from fleet_ray.sharing.config import SharingConfig
from fleet_ray.validation import ConfigError, require, require_positive


__all__ = [
    "SCHEMES", "SCENARIOS", "ConfigError", "EnvConfig", "RewardWeights", "ScenarioConfig", "MPOConfig",
    "SharingConfig", "FleetConfig", "RayConfig", "RunConfig", "schema_paths", "unknown_key", "check_known_keys",
]

# What a validated rollback reloads (FleetConfig.rollback_restores).
ROLLBACK_RESTORES = ("policy", "learner")


@dataclass
class FleetConfig:
    size: int = 2  # N vehicles
    num_routes: int = 2  # training routes (work shifts) per vehicle
    update_interval_s: float = 2500.0  # simulated seconds between learner updates (paper: 2500)
    checkpoint_every: int = 1  # routes between checkpoints
    # A fleet that changes while it runs (docs/fleet.md, "Joining and leaving"), by route index, one
    # entry per vehicle (or empty): join[i] = the route vehicle i joins at (from the current group
    # policy; empty: 0), leave[i] = the route it leaves at (it drives routes [join, leave); its
    # contribution stops weighing in the group policy; empty: num_routes). E.g. with fleet.size=3 and
    # fleet.num_routes=20: fleet.join=[0,0,10] fleet.leave=[15,20,20]. (Lists, not {vehicle: route}
    # dicts: Hydra's command line cannot add keys to a config dict.)
    join: list[int] = field(default_factory=list)
    leave: list[int] = field(default_factory=list)
    # Critic probe (docs/outputs.md): every `critic_probe_every` routes (0 = off) each vehicle compares
    # its critic's Q for every operable gear action with Monte-Carlo returns of its own policy, on
    # `critic_probe_states` fixed states of the evaluation route (`critic_probe_rollouts` rollouts of
    # `critic_probe_horizon` steps each, then the critic's bootstrap).
    critic_probe_every: int = 5
    # After every route each vehicle is evaluated on the evaluation route with its greedy policy and,
    # if `eval_stochastic`, once more with its stochastic (acting) policy, from a generator of its own
    # (the stoch_* columns; NaN when off). Off leaves out that second drive and changes nothing else.
    eval_stochastic: bool = True
    critic_probe_states: int = 8
    critic_probe_horizon: int = 100
    critic_probe_rollouts: int = 2
    # Validated rollback (docs/fleet.md, "Validated rollback"): every `validation_every` routes (0 = off)
    # a vehicle that learns its own policy drives it greedily over its own validation route (a work shift
    # drawn once from the routes it trains on); a score above its best so far makes that policy its best,
    # one more than `rollback_tolerance` reward/step below the best reloads the best. What is reloaded
    # (`rollback_restores`): "policy" (the policy, its target and acting copy) or "learner" (also the
    # critics, the duals and the optimisers, as they were when that policy was the best).
    validation_every: int = 0
    rollback_tolerance: float = 0.001
    rollback_restores: str = "policy"

    def __post_init__(self) -> None:
        require(self.size >= 1, "fleet.size", self.size, "an integer >= 1")
        require(self.validation_every >= 0, "fleet.validation_every", self.validation_every, "an integer >= 0 (0 = off)")
        require(self.rollback_tolerance >= 0, "fleet.rollback_tolerance", self.rollback_tolerance,
                "a reward/step margin >= 0")
        require(self.rollback_restores in ROLLBACK_RESTORES, "fleet.rollback_restores", self.rollback_restores,
                f"one of {', '.join(ROLLBACK_RESTORES)}")
        require(self.num_routes >= 1, "fleet.num_routes", self.num_routes, "an integer >= 1")
        require_positive("fleet.update_interval_s", self.update_interval_s)
        require(self.checkpoint_every >= 1, "fleet.checkpoint_every", self.checkpoint_every, "an integer >= 1")
        require(self.critic_probe_every >= 0, "fleet.critic_probe_every", self.critic_probe_every, "an integer >= 0 (0 = off)")
        for name in ("critic_probe_states", "critic_probe_horizon", "critic_probe_rollouts"):
            require(getattr(self, name) >= 1, f"fleet.{name}", getattr(self, name), "an integer >= 1")
        for name in ("join", "leave"):
            given = list(getattr(self, name))
            require(len(given) in (0, self.size), f"fleet.{name}", given,
                    f"one route index per vehicle ({self.size} entries, fleet.size) or none")
        for vid in range(self.size):
            start, end = self.routes_of(vid).start, self.routes_of(vid).stop
            require(0 <= start < end <= self.num_routes, f"fleet.join/leave of vehicle {vid}", f"routes [{start}, {end})",
                    f"0 <= join < leave <= fleet.num_routes ({self.num_routes})")
        require(any(self.routes_of(v).start == 0 for v in range(self.size)), "fleet.join", list(self.join),
                "at least one vehicle that starts at route 0")

    def routes_of(self, vehicle_id: int) -> range:
        """The route indices vehicle `vehicle_id` drives: [join, leave)."""
        return range(int(self.join[vehicle_id]) if self.join else 0,
                     int(self.leave[vehicle_id]) if self.leave else self.num_routes)

    @property
    def total_routes(self) -> int:
        return sum(len(self.routes_of(v)) for v in range(self.size))


@dataclass
class RayConfig:
    mode: str = "local"  # "local": embedded runtime; "cluster": connect to `address`; "serial": no Ray
    address: str = ""  # e.g. "auto" or "ray://head:10001" when mode=cluster
    # CPU shares. None (the default): 0.1 each, or on a local runtime less, so that the whole fleet
    # fits the CPUs there are (fleet_ray.fleet.ray_runner.cpu_shares). A number is used as given
    # and a local fleet that does not fit is refused.
    num_cpus_per_vehicle: Optional[float] = None
    num_gpus_per_vehicle: float = 0.0
    num_cpus_coordinator: Optional[float] = None
    num_gpus_coordinator: float = 0.0
    max_restarts: int = 3
    # mode=local only. false (default): the embedded runtime records no metrics and its agent samples
    # the processes once a minute, not every 5 s: nothing shows them without a dashboard, and they cost
    # CPU (docs/fleet.md, "Overhead"). true: Ray's defaults (for a Prometheus that scrapes a local run).
    local_metrics: bool = False

    def __post_init__(self) -> None:
        require(self.mode in ("local", "cluster", "serial"), "ray.mode", self.mode,
                "one of ['local', 'cluster', 'serial']")
        require(self.mode != "cluster" or bool(self.address), "ray.address", self.address,
                "a cluster address when ray.mode=cluster")
        for name in ("num_cpus_per_vehicle", "num_gpus_per_vehicle", "num_cpus_coordinator", "num_gpus_coordinator"):
            value = getattr(self, name)
            require(value is None or value >= 0, f"ray.{name}", value, "a number >= 0 (or null: automatic)")
        require(self.max_restarts >= 0, "ray.max_restarts", self.max_restarts, "an integer >= 0")


@dataclass
class RunConfig:
    algo: str = "shared"  # learning scheme, one of SCHEMES
    seed: int = 0
    # A name for a variant of the scheme (an ablation, e.g. "zeta1"): written to metrics.parquet, and
    # the report shows the scheme as "<algo>/<variant>" apart from the plain scheme. "" = none.
    variant: str = ""
    env: EnvConfig = field(default_factory=EnvConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    agent: MPOConfig = field(default_factory=MPOConfig)
    sharing: SharingConfig = field(default_factory=SharingConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    ray: RayConfig = field(default_factory=RayConfig)
    resume: bool = False
    bc_cache_dir: str = ""  # where the cloned OEM policy is cached ("" = ~/.cache/fleet_ray)
    bc_steps: int = 20000  # OEM-controller steps collected for behaviour cloning
    bc_epochs: int = 20
    # Seed of the starting point (the clone and its warmed-up critic); null = the run seed.
    bc_seed: Optional[int] = None

    def __post_init__(self) -> None:
        require(self.algo in SCHEMES, "algo", self.algo, f"one of {list(SCHEMES)}")
        require(self.seed >= 0, "seed", self.seed, "an integer >= 0")
        if SCHEME_TABLE[self.algo].distils_from_peers:
            n = self.fleet.size
            require(self.sharing.peers <= n - 1, "sharing.peers", self.sharing.peers,
                    f"an integer in [0, {n - 1}] (fleet.size={n} leaves {n - 1} peers per vehicle; 0 = every peer)")
        require(re.fullmatch(r"[A-Za-z0-9_.=-]*", self.variant) is not None, "variant", self.variant,
                "letters, digits and _ . = - only (or empty)")
        require(self.bc_steps >= 1, "bc_steps", self.bc_steps, "an integer >= 1")
        require(self.bc_epochs >= 1, "bc_epochs", self.bc_epochs, "an integer >= 1")
        require(self.bc_seed is None or self.bc_seed >= 0, "bc_seed", self.bc_seed, "an integer >= 0 (or null: the run seed)")


# ----- keys the schema knows --------------------------------------------------------------------
# Hydra refuses `fleet.sizee=3` with its own message (exit 1) but lets `+fleet.sizee=3` add the key,
# and OmegaConf.to_object then drops it: the typo would run ignored. Every key is checked here
# against the dataclasses, whichever way it came in (fleet_ray/train.py checks the command line
# before Hydra composes, and to_run_config the composed tree).

def _children(cls: Any) -> dict[str, Any]:
    """name -> the dataclass below it (its own keys are checked) or None (a leaf: a value, list or dict)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if typing.get_origin(hint) is typing.Union and len(args) == 1:  # Optional[X]
            hint = args[0]
        out[f.name] = hint if dataclasses.is_dataclass(hint) else None
    return out


def schema_paths(cls: Any = None, prefix: str = "") -> list[str]:
    """Every dotted key of the schema (RunConfig by default), nodes and leaves."""
    out = []
    for name, sub in _children(RunConfig if cls is None else cls).items():
        out.append(prefix + name)
        if sub is not None:
            out += schema_paths(sub, f"{prefix}{name}.")
    return out


def unknown_key(path: str, cls: Any = None) -> Optional[str]:
    """The first prefix of dotted `path` that the schema does not know (None: all of it is known).
    Below a leaf (a list or dict value) nothing is checked: OmegaConf types those."""
    node, parts = RunConfig if cls is None else cls, path.split(".")
    for i, part in enumerate(parts):
        children = _children(node)
        if part not in children:
            return ".".join(parts[:i + 1])
        node = children[part]
        if node is None:
            return None
    return None


def unknown_key_error(key: str, source: str = "") -> ConfigError:
    """One line: the unknown key, where it came from, and the nearest key the schema has (difflib)."""
    nearest = difflib.get_close_matches(key, schema_paths(), n=1, cutoff=0.0)
    where = f" (from {source})" if source else ""
    return ConfigError(f"unknown key {key}{where}: expected a key of the schema fleet_ray.config.RunConfig; "
                       f"the nearest one is {nearest[0]}")


def check_known_keys(tree: Mapping[str, Any], cls: Any = None, prefix: str = "") -> None:
    """ConfigError naming the first key of the nested mapping `tree` (a composed config as plain
    dicts) that the schema does not know."""
    children = _children(RunConfig if cls is None else cls)
    for name, value in tree.items():
        key = f"{prefix}{name}"
        if name not in children:
            raise unknown_key_error(key)
        if children[name] is not None and isinstance(value, Mapping):
            check_known_keys(value, children[name], f"{key}.")
