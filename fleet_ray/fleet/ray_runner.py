"""The Ray runner: the only place Vehicle and Coordinator become actors.

Exchange is asynchronous (docs/fleet.md, "Asynchronous exchange on Ray"): vehicles push what their scheme shares
after each update (fire-and-forget), the coordinator distils with whatever has arrived and
publishes each group-policy version once with `ray.put`; vehicles fetch the newest version's
reference and pull the weights only when the version changed. Vehicle actors restart after a
crash (`max_restarts`) and reload their last checkpoint; the driver re-submits the route. An actor
that ran out of memory is restarted the same way; one that Ray will not restart again stops the run
with ActorLost, one line that says why (docs/fleet.md, "Memory pressure").
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import os
import signal
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping

import ray
import torch
from ray.exceptions import ActorUnavailableError, OutOfMemoryError, RayActorError, RayTaskError

from fleet_ray.atomic import write_text_atomic
from fleet_ray.config import RayConfig, RunConfig
from fleet_ray.core import GroupPolicy
from fleet_ray.fleet.checkpoint import CheckpointDir, load_start, save_start
from fleet_ray.fleet.coordinator import Coordinator
from fleet_ray.fleet.peer import PeerBoard
from fleet_ray.core import PeerOffer, SegmentOutput
from fleet_ray.faults import ActorLost
from fleet_ray.fleet.progress import Progress, count
from fleet_ray.fleet.vehicle import Vehicle
from fleet_ray.schemes import scheme
from fleet_ray.validation import ConfigError

log = logging.getLogger(__name__)


def init_ray(rc: RayConfig) -> bool:
    """Start (local) or join (cluster) a Ray runtime; True when this call started it."""
    if ray.is_initialized():
        return False
    # Ray's core worker installs its own SIGTERM handler (it exits at once); the driver's (fleet/run.py:
    # stop cleanly, flush the outputs) is put back after ray.init.
    sigterm = signal.getsignal(signal.SIGTERM)
    try:
        _ray_init(rc)
    finally:
        if callable(sigterm) and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, sigterm)
    return True


# An embedded runtime has no dashboard to show node statistics or metrics: unless ray.local_metrics,
# its agent's reporter samples the processes once a minute instead of every 5 s, and the runtime
# records no metrics (docs/fleet.md, "Overhead"). A reporter interval the user exported is kept.
QUIET_LOCAL_ENV = {"REPORTER_UPDATE_INTERVAL_MS": "60000"}
QUIET_LOCAL_SYSTEM_CONFIG = {"enable_metrics_collection": False}


def _ray_init(rc: RayConfig) -> None:
    if rc.mode == "cluster":
        ray.init(address=rc.address, log_to_driver=True)
        return
    system_config: dict[str, Any] = {}
    if not rc.local_metrics:
        for key, value in QUIET_LOCAL_ENV.items():
            os.environ.setdefault(key, value)
        system_config = dict(QUIET_LOCAL_SYSTEM_CONFIG)
    # embedded, loopback only; token authentication stays on (Ray's default). address="local" always
    # starts a new runtime: with no address Ray would join RAY_ADDRESS, or the cluster named in
    # /tmp/ray/ray_current_cluster (a `ray start` on the laptop, or a stale file a killed run left),
    # and refuse the _system_config.
    ray.init(address="local", include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=True,
             configure_logging=True, logging_level=logging.WARNING, _system_config=system_config)


class _RayExchange:
    """A vehicle's view of the coordinator actor; pulls a version's weights once.

    While the coordinator is down (restarting from its checkpoint) the vehicle keeps driving and
    learning with the last group policy it holds: a call that fails or does not answer within
    COORDINATOR_WAIT_S falls back to it, and a message that could not be delivered is counted as
    dropped (never half-applied: the coordinator takes a contribution whole or not at all)."""

    COORDINATOR_WAIT_S = 2.0

    def __init__(self, coordinator: Any):
        self.coordinator = coordinator
        self._cached: GroupPolicy | None = None
        self._pending: list = []
        self.dropped = 0

    def _ask(self, call: Any, timeout_s: float | None = None) -> Any:
        """ray.get(call), or None when the coordinator is down, its objects went with it, or it has
        not answered within timeout_s (default COORDINATOR_WAIT_S)."""
        try:
            return ray.get(call, timeout=self.COORDINATOR_WAIT_S if timeout_s is None else timeout_s)
        except (RayActorError, OutOfMemoryError, ray.exceptions.ObjectLostError, ray.exceptions.GetTimeoutError):
            return None

    def latest(self) -> GroupPolicy | None:
        if self.coordinator is None:
            return None
        answer = self._ask(self.coordinator.latest_ref.remote())
        if answer is not None:
            version, ref = answer
            if self._cached is None or version > self._cached.version:
                policy = self._ask(ref[0], timeout_s=60.0)  # a transfer, not a liveness question
                self._cached = policy if policy is not None else self._cached
        return self._cached

    def latest_version(self) -> int:
        if self.coordinator is None:
            return -1
        version = self._ask(self.coordinator.latest_version.remote())
        return version if version is not None else (self._cached.version if self._cached is not None else -1)

    def submit(self, out: SegmentOutput) -> None:
        if self.coordinator is None or (out.contribution is None and out.experience is None):
            return
        self._settle()  # at most one message in flight per vehicle
        self._pending = [self.coordinator.submit.remote(out)]

    def _settle(self) -> None:
        if not self._pending:
            return
        ray.wait(self._pending)
        try:
            ray.get(self._pending[0])
        except (RayActorError, OutOfMemoryError):
            self.dropped += 1  # the coordinator died before it took the message
        self._pending = []


class _RayPeers:
    """A vehicle's PeerExchange on Ray (algo=peer): its contribution goes into the object store once
    (`ray.put`, owned by the vehicle) and the board actor keeps only the reference; a peer's contribution
    is fetched by reference when its token (the reference's id) is new. Nothing waits on a peer: the
    board's answer is awaited BOARD_WAIT_S at most (None: ask again at the next fit), a newly offered
    contribution FETCH_WAIT_S at most, all of them together, and never again once it has had its wait
    (a slow or stopped owner); one whose owner died is left out. PeerGroup then uses the copy it holds."""

    BOARD_WAIT_S = 2.0
    FETCH_WAIT_S = 2.0

    def __init__(self, board: Any):
        self.board = board
        self._own: Any = None  # the reference the board holds, kept alive here too
        self._refs: dict[int, tuple[str, Any]] = {}  # the board's last answer: peer -> (token, reference)
        self._waited: set[str] = set()  # tokens that have had their wait

    def publish(self, contribution: Any) -> None:
        self._own = ray.put(contribution)
        self.board.offer.remote(contribution.vehicle_id, self._own.hex(), [self._own])  # no wait

    def offered(self, vehicle_id: int) -> PeerOffer | None:
        try:
            entries, left = ray.get(self.board.entries.remote(vehicle_id), timeout=self.BOARD_WAIT_S)
        except ray.exceptions.RayError:  # restarting, dead, or not answering now
            return None
        self._refs = {int(v): (token, box[0]) for v, (token, box) in entries.items()}
        self._waited &= {token for token, _ in self._refs.values()}
        return PeerOffer({v: token for v, (token, _) in self._refs.items()}, frozenset(left))

    def fetch(self, wanted: Mapping[int, str]) -> dict[int, Any]:
        refs = {v: self._refs[v][1] for v, token in wanted.items() if v in self._refs and self._refs[v][0] == token}
        if not refs:
            return {}
        first = any(wanted[v] not in self._waited for v in refs)
        self._waited |= {wanted[v] for v in refs}
        ready, _ = ray.wait(list(refs.values()), num_returns=len(refs), timeout=self.FETCH_WAIT_S if first else 0.0)
        out = {}
        for v, ref in refs.items():
            if ref in ready:
                try:  # a copy: the object store's arrays are read-only and would stay pinned while held
                    out[v] = copy.deepcopy(ray.get(ref, timeout=self.FETCH_WAIT_S))
                    self._waited.discard(wanted[v])
                except ray.exceptions.RayError:  # its owner died (ObjectLostError) or it did not come
                    pass
        return out


class VehicleWorker:
    """Actor body: a Vehicle with its own torch thread count and a coordinator handle."""

    def __init__(self, vehicle_id: int, cfg: RunConfig, start_file: str, checkpoint_dir: str,
                 coordinator_name: str | None, peers_name: str | None = None):
        torch.set_num_threads(cfg.agent.torch_threads)
        # The common start comes from the run folder (a restart needs nothing from the object store).
        self.vehicle = Vehicle(vehicle_id, cfg, load_start(Path(start_file)), checkpoint_dir)
        # The coordinator by name, not as a handle argument: a handle argument lives in the object store,
        # and a restart fails once it is lost (Ray warns so).
        self.exchange = _RayExchange(ray.get_actor(coordinator_name) if coordinator_name else None)
        # algo=peer: the peer board by name, as the coordinator; a restarted vehicle offers its checkpoint's
        # latest contribution again (the old one went with the old process)
        self.peers = _RayPeers(ray.get_actor(peers_name)) if peers_name else None
        if self.peers is not None:
            self.vehicle.offer_latest(self.peers)
        # Which process holds this vehicle now (operators, and the crash-recovery test, read it).
        pid_file = Path(checkpoint_dir) / "actor.pid"
        write_text_atomic(pid_file, str(self.vehicle.pid()))

    def routes_done(self) -> int:
        return self.vehicle.routes_done

    def last_row(self) -> dict:
        """The metrics row of the last route in this vehicle's state (its checkpoint's, after a restart)."""
        return dict(self.vehicle.last_row)

    def join(self, route_idx: int) -> int:
        """Join the running fleet at route_idx from the newest published policy (fleet.join)."""
        self.vehicle.join(self.exchange.latest(), route_idx)
        return self.vehicle.routes_done

    def pid(self) -> int:
        return self.vehicle.pid()

    def dropped_messages(self) -> int:
        """Messages to the coordinator lost while it was down (counted, never half-applied)."""
        self.exchange._settle()
        return self.exchange.dropped

    def run_route(self) -> tuple[dict, list[SegmentOutput]]:
        row, outs = self.vehicle.run_route(self.exchange, self.peers)
        for o in outs:  # the payloads already went to the coordinator (or the peer board)
            o.contribution, o.experience = None, None
        return row, outs


class CoordinatorWorker:
    """Actor body: a Coordinator that publishes each version once and checkpoints itself."""

    def __init__(self, cfg: RunConfig, start_file: str, obs_space, action_space, checkpoint_dir: str):
        torch.set_num_threads(cfg.sharing.torch_threads)
        self.coordinator = Coordinator(cfg, load_start(Path(start_file)), obs_space, action_space)
        self.ckpt = CheckpointDir(Path(checkpoint_dir))
        found = self.ckpt.load_latest()  # a restarted coordinator continues from its last update
        if found is not None:
            self.coordinator.load_state_dict(found[1])
        self._new = threading.Condition()
        self._publish()
        write_text_atomic(Path(checkpoint_dir) / "actor.pid", str(os.getpid()))

    def pid(self) -> int:
        return os.getpid()

    def _publish(self) -> None:
        policy = self.coordinator.latest()
        self._ref = (policy.version, [ray.put(policy)])  # one object for the whole fleet

    def submit(self, out: SegmentOutput) -> None:
        self.coordinator.submit(out)
        with self._new:
            self._new.notify_all()

    def remove(self, vehicle_id: int) -> None:
        self.coordinator.remove(vehicle_id)

    def latest_ref(self) -> tuple[int, list]:
        return self._ref

    def latest_version(self) -> int:
        return self._ref[0]

    def update(self, wait_s: float) -> dict | None:
        """Wait up to wait_s for something new, then one update with what has arrived."""
        with self._new:
            self._new.wait_for(self.coordinator.has_new, timeout=wait_s)
        diag = self.coordinator.update()
        if diag is not None:
            # Checkpoint first, then publish: a version a vehicle has seen is always on disk, so a
            # restarted coordinator never publishes that version number again.
            self.ckpt.save(self.coordinator.updates, self.coordinator.state_dict())
            self._publish()
        return diag


def cpu_snapshot() -> dict[str, Any] | None:
    """The machine's busy and idle CPU seconds so far and every process's (name, CPU seconds), through
    psutil (Ray's own copy, on the path once ray is imported; None where it cannot read them): two of
    them tell where a local fleet's CPU went (cpu_spent). Busy is user, nice, system, irq, softirq and
    steal time; idle is idle and I/O wait."""
    import psutil

    try:
        t = psutil.cpu_times()
    except (OSError, NotImplementedError):
        return None
    busy = sum(getattr(t, f, 0.0) for f in ("user", "nice", "system", "irq", "softirq", "steal"))
    procs = {}
    for proc in psutil.process_iter(["name", "cpu_times"]):
        times = proc.info["cpu_times"]
        if times is None:  # gone meanwhile, or not ours to read
            continue
        procs[proc.pid] = (proc.info["name"] or "", times.user + times.system)
    return {"machine_busy": busy, "idle": t.idle + getattr(t, "iowait", 0.0), "procs": procs}


def cpu_spent(start: dict[str, Any] | None, end: dict[str, Any] | None, groups: dict[str, list[int]],
              top: int = 5) -> tuple[dict[str, float], dict[str, float]]:
    """CPU seconds between two cpu_snapshot()s: per group of pids, other_processes (the machine's
    busy time in no group: Ray's daemons, the kernel, anything else running) and idle; and the `top`
    other processes by name. A process counts only while it lives in both snapshots, so a restarted
    actor's new process, or one gone in between, lands in other_processes."""
    if start is None or end is None:
        return {}, {}
    before, after = start["procs"], end["procs"]
    spent = {g: sum(after[p][1] - before[p][1] for p in members if p in before and p in after)
             for g, members in groups.items()}
    spent["idle"] = end["idle"] - start["idle"]
    spent["other_processes"] = end["machine_busy"] - start["machine_busy"] - sum(spent[g] for g in groups)
    grouped = {p for members in groups.values() for p in members}
    by_name: dict[str, float] = {}
    for pid, (name, cpu) in after.items():
        if pid not in grouped:
            by_name[name] = by_name.get(name, 0.0) + cpu - before.get(pid, (name, 0.0))[1]
    busiest = sorted(((k, round(v, 3)) for k, v in by_name.items() if v > 0), key=lambda kv: -kv[1])[:top]
    return spent, dict(busiest)


# What a failed call's text holds when the actor's process could not allocate: torch's CPU allocator
# ("DefaultCPUAllocator: can't allocate memory"), and a MemoryError in its constructor (creation task).
ALLOCATION_FAILED = ("can't allocate memory", "MemoryError")


def out_of_memory(err: BaseException) -> bool:
    """Whether an actor call failed because the actor's process ran out of memory: Ray's memory monitor
    killed it (OutOfMemoryError; Ray raises it once the actor is dead for good, while a kill it restarts
    from arrives as ActorUnavailableError, like any crash), or an allocation failed at the process's own
    limit (a MemoryError raised in the actor, torch's "can't allocate memory")."""
    if isinstance(err, (OutOfMemoryError, MemoryError)):
        return True
    if not isinstance(err, (RayTaskError, RayActorError)):
        return False
    text = f"{err} {getattr(err, 'cause', None) or ''}"  # a RayTaskError's text is the actor's traceback
    return any(m in text for m in ALLOCATION_FAILED)


def actor_fault(err: BaseException) -> bool:
    """Whether a failed actor call is one the fleet recovers from by restarting the actor from its
    checkpoint: the actor died (RayActorError, OutOfMemoryError) or ran out of memory while alive."""
    return isinstance(err, (RayActorError, OutOfMemoryError)) or out_of_memory(err)


def first_line(err: BaseException, limit: int = 240) -> str:
    """What a failed call says, in one line: a RayTaskError's cause, the "The actor is dead because ..."
    line of an ActorDiedError, else the first line of Ray's text (tracebacks and tables left out)."""
    text = str(getattr(err, "cause", None) or err) if isinstance(err, RayTaskError) else str(err)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    why = next((line for line in lines if line.startswith("The actor is dead because")), None)
    line = (why or (lines[0] if lines else type(err).__name__)).split(" Some common causes")[0]
    return line if len(line) <= limit else line[:limit - 3] + "..."


class _ActorGone(Exception):
    """An actor Ray will not restart again (its restarts used up); args[0] is the error that said so."""


def actor_state(actor: Any) -> str | None:
    """The GCS's state of an actor ("ALIVE", "RESTARTING", "DEAD", ...), or None where it cannot be asked.
    Ray's public state API (ray.util.state) goes through the dashboard, which an embedded runtime does
    not start; this reads the GCS actor table it serves from."""
    try:
        from ray._private import state

        return state.actors(actor._actor_id.hex()).get("State")
    except Exception:  # a Ray without this table: the caller waits for its deadline instead
        return None


def _await_restart(actor: Any, timeout_s: float = 300.0, probe: str = "routes_done", old_pid: int | None = None) -> int:
    """Block until a restarted actor answers `probe` again (it reloads its checkpoint on the way). With
    `old_pid`, first until it answers from another process (one killed by the driver may still answer
    from the old one for a moment). _ActorGone once the GCS says it is dead for good."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if old_pid is None or ray.get(actor.pid.remote(), timeout=60) != old_pid:
                return ray.get(getattr(actor, probe).remote(), timeout=60)
        except (ActorUnavailableError, ray.exceptions.GetTimeoutError):
            pass
        except (RayActorError, OutOfMemoryError) as err:  # dead for good (restarts used up) or still going down
            if actor_state(actor) == "DEAD":
                raise _ActorGone(err) from err
            if time.monotonic() > deadline:
                raise _ActorGone(err) from err
        if time.monotonic() > deadline:
            raise TimeoutError(f"actor did not come back within {timeout_s:.0f} s")
        time.sleep(0.5)


def restart_after(actor: Any, err: BaseException, probe: str) -> int:
    """Bring an actor back after `err` (an actor_fault) and return its answer to `probe`. One that is alive
    but ran out of memory mid-call (a RayTaskError) holds half a call's state: it is killed so that Ray
    restarts it from its checkpoint, as after any crash; that counts against ray.max_restarts too."""
    old_pid = None
    if isinstance(err, RayTaskError):
        try:
            old_pid = ray.get(actor.pid.remote(), timeout=60)  # the error Ray hands over does not carry it
        except (RayActorError, OutOfMemoryError):  # gone meanwhile: Ray restarts it (or says it will not)
            return _await_restart(actor, probe=probe)
        ray.kill(actor, no_restart=False)
    return _await_restart(actor, probe=probe, old_pid=old_pid)


def lost_message(who: str, deaths: int, max_restarts: int, err: BaseException) -> str:
    """The line a run stops with when `who` ("vehicle 3", "the coordinator") died once more than Ray
    restarts it; it says memory where the last death was out of memory (out_of_memory)."""
    memory = out_of_memory(err)
    head = (f"{who} {'ran out of memory' if memory else 'died'} and Ray will not restart it again "
            f"(ray.max_restarts={max_restarts} restarts used up; {deaths} deaths seen by the driver): "
            f"{first_line(err)}; the run stopped with every finished route's row and checkpoint intact")
    if memory:
        return (f"{head}: continue it with resume=true once the node has the memory (free it, or place fewer "
                "vehicles per node with ray.num_cpus_per_vehicle); a new run can hold less per vehicle "
                "(agent.replay_capacity, agent.batch_size)")
    return f"{head}: continue it with resume=true (a larger ray.max_restarts allows more restarts)"


class Recovery:
    """The driver's side of actor failures: brings an actor back (restart_after) and counts what
    summary.json reports. An actor Ray will not restart again raises ActorLost with lost_message."""

    def __init__(self, max_restarts: int):
        self.max_restarts = max_restarts
        self.deaths: dict[str, int] = {}  # failures the driver saw, per actor ("vehicle 3", "the coordinator")
        self.vehicle_restarts = 0
        self.coordinator_restarts = 0
        self.memory_restarts = 0  # of both, those whose failure said out of memory
        self.recovery_s: list[float] = []  # from noticing a failed actor to its answering again

    def bring_back(self, who: str, actor: Any, err: BaseException, probe: str) -> Any:
        """`actor` (named `who`) back after the failed call `err`; its answer to `probe`."""
        self.deaths[who] = self.deaths.get(who, 0) + 1
        memory = out_of_memory(err)
        log.warning("%s %s (%s); Ray restarts it from its checkpoint", who, "ran out of memory" if memory else "died",
                    first_line(err))
        t_down = time.perf_counter()
        answer = self._restart(who, actor, err, probe)
        self.recovery_s.append(time.perf_counter() - t_down)
        self.memory_restarts += memory
        if who == COORDINATOR:
            self.coordinator_restarts += 1
        else:
            self.vehicle_restarts += 1
        return answer

    def call(self, who: str, actor: Any, method: str, *args: Any, probe: str = "latest_version") -> Any:
        """actor.method(*args), called again once if the actor was down at the first call (`probe`: a
        method that tells it is back); its restart is counted where the driver waits on the actor's
        pending call, not here. Also the start-up calls: Ray restarts an actor that dies in its
        constructor, and one it will not restart again stops the run (ActorLost)."""
        try:
            return ray.get(getattr(actor, method).remote(*args))
        except Exception as err:
            if not actor_fault(err):
                raise
            self._restart(who, actor, err, probe=probe)
            return ray.get(getattr(actor, method).remote(*args))

    def _restart(self, who: str, actor: Any, err: BaseException, probe: str) -> Any:
        """restart_after, with ActorLost (lost_message) where Ray will not restart the actor again."""
        try:
            return restart_after(actor, err, probe)
        except _ActorGone as gone:
            last = gone.args[0]
            cause = err if out_of_memory(err) or not out_of_memory(last) else last
            raise ActorLost(lost_message(who, max(self.deaths.get(who, 0), 1), self.max_restarts, cause),
                            self.stats()) from None

    def stats(self) -> dict[str, Any]:
        """The counts for summary.json."""
        return {"actor_restarts": self.vehicle_restarts, "coordinator_restarts": self.coordinator_restarts,
                "memory_restarts": self.memory_restarts, "max_recovery_s": max(self.recovery_s, default=0.0)}


COORDINATOR = "the coordinator"


DEFAULT_CPU_SHARE = 0.1  # per vehicle and for the coordinator, where the runtime has room


def cpu_shares(cfg: RunConfig, have_cpus: float | None) -> tuple[float, float]:
    """(per-vehicle, coordinator) CPU shares of the actors.

    A share set in the config is used as given. An unset one (None) is DEFAULT_CPU_SHARE, or, on a
    local runtime with `have_cpus` CPUs, the fleet's equal part of them when 0.1 each would not fit
    (20 vehicles and a coordinator on 2 cores: 2/21 each). Shares only tell Ray's scheduler how
    many actors go on a node; the actors' threads are set by agent.torch_threads.
    A cluster may autoscale, so there (have_cpus None) the default is not scaled down.
    """
    rc = cfg.ray
    has_coord = scheme(cfg.algo).has_coordinator
    vehicle, coord = rc.num_cpus_per_vehicle, rc.num_cpus_coordinator
    if vehicle is not None and coord is not None:
        return float(vehicle), float(coord)
    if have_cpus is None:
        return (DEFAULT_CPU_SHARE if vehicle is None else float(vehicle),
                DEFAULT_CPU_SHARE if coord is None else float(coord))
    fixed = (float(vehicle) * cfg.fleet.size if vehicle is not None else 0.0) + \
        (float(coord) if coord is not None and has_coord else 0.0)
    n_auto = (cfg.fleet.size if vehicle is None else 0) + (1 if coord is None and has_coord else 0)
    room = max(have_cpus - fixed, 0.0)
    auto = DEFAULT_CPU_SHARE if n_auto == 0 else min(DEFAULT_CPU_SHARE, room / n_auto)
    auto = float(int(auto * 1e4)) / 1e4  # Ray keeps 4 decimals of a resource: round down so it fits
    return (auto if vehicle is None else float(vehicle)), (auto if coord is None else float(coord))


def check_fits(cfg: RunConfig, shares: tuple[float, float], have_cpus: float) -> None:
    """Refuse, before creating actors, a local fleet whose CPU shares exceed the runtime's CPUs
    (Ray would wait forever for the actor that does not fit), or leave an automatic share at 0."""
    vehicle, coord = shares
    coordinator = coord if scheme(cfg.algo).has_coordinator else 0.0
    need = vehicle * cfg.fleet.size + coordinator
    if need <= have_cpus + 1e-9 and (vehicle > 0.0 or cfg.ray.num_cpus_per_vehicle is not None):
        return
    given = ", ".join(f"ray.{k}={getattr(cfg.ray, k)}" for k in ("num_cpus_per_vehicle", "num_cpus_coordinator")
                      if getattr(cfg.ray, k) is not None) or "automatic CPU shares"
    raise ConfigError(
        f"{given}: {cfg.fleet.size} vehicles ({vehicle:g} CPU each) + coordinator ({coordinator:g}) need {need:g} "
        f"CPUs, expected at most the {have_cpus:g} CPUs of the local Ray runtime with a share > 0 per vehicle "
        "(leave the shares unset to fit them automatically)")


@dataclasses.dataclass
class _Actors:
    """One run's actors: the vehicles by id, the coordinator (schemes with one) and algo=peer's board."""
    vehicles: dict[int, Any]
    coordinator: Any = None
    board: Any = None


def run_ray(cfg: RunConfig, run_dir: Path, start: Any, spaces: tuple, routes_done: dict[int, int],
            on_route: Callable, on_coordinator: Callable, progress: Progress | None = None) -> dict[str, float]:
    """Drive the fleet on Ray until every vehicle has driven its routes (cfg.fleet.routes_of).

    Returns {"actor_restarts", "coordinator_restarts", "memory_restarts", "max_recovery_s", "dropped_messages",
    "startup_s" (runtime + actors up), "loop_s" (training loop)}; ActorLost where an actor is gone for good.
    `progress` gets a line per start-up phase (Ray, the actors) and is told when training begins.
    """
    rc = cfg.ray
    progress = progress if progress is not None else Progress(cfg.fleet.total_routes, quiet=True)
    t0 = time.perf_counter()
    if ray.is_initialized():
        progress.phase("Ray: the runtime this process already started")
    elif rc.mode == "cluster":
        progress.phase(f"starting Ray: joining the cluster at {rc.address}")
    else:
        progress.phase("starting Ray (embedded, on this machine)")
    started = init_ray(rc)
    made: list[Any] = []  # the actors of this run, as they are created
    recovery = Recovery(rc.max_restarts)
    try:
        actors = _start_actors(cfg, run_dir, start, spaces, routes_done, recovery, progress, made)
        pids = _process_groups(actors) if rc.mode == "local" else None  # only this machine's processes are seen
        cpu_start = cpu_snapshot() if pids is not None else None
        progress.training()
        t_loop = time.perf_counter()
        _FleetLoop(cfg, actors, recovery, routes_done, on_route, on_coordinator).drive()
        dropped = sum(ray.get([a.dropped_messages.remote() for a in actors.vehicles.values()]))
        if dropped:
            log.warning("%d vehicle messages were dropped while the coordinator was down", dropped)
        loop_s = time.perf_counter() - t_loop
        out = {**recovery.stats(), "dropped_messages": dropped, "startup_s": t_loop - t0, "loop_s": loop_s}
        if cpu_start is not None:
            out["loop_cpu_s"], out["loop_cpu_s_other_by_process"] = cpu_spent(cpu_start, cpu_snapshot(), pids)
        return out
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):  # Ctrl-C, SIGTERM: the interrupted run's summary counts its restarts
            exc.ray_stats = recovery.stats()  # type: ignore[attr-defined]
        if not started:  # a runtime that outlives this run (the caller's): the run's actors stop with it
            for actor in made:
                ray.kill(actor)
        raise
    finally:
        if started:
            ray.shutdown()


def _start_actors(cfg: RunConfig, run_dir: Path, start: Any, spaces: tuple, routes_done: dict[int, int],
                  recovery: Recovery, progress: Progress, made: list[Any]) -> _Actors:
    """The run's actors, each constructed (its first call answered) before this returns; every actor
    goes into `made` as it is created, so that a failure part-way still finds it."""
    rc = cfg.ray
    have = float(ray.cluster_resources().get("CPU", 0.0)) if rc.mode == "local" else None
    cpu_vehicle, cpu_coord = cpu_shares(cfg, have)
    if have is not None:
        check_fits(cfg, (cpu_vehicle, cpu_coord), have)
    log.info("CPU shares: %g per vehicle, %g for the coordinator", cpu_vehicle, cpu_coord)
    # Actors take the common start from this file, not as an object-store argument: Ray warns that a
    # restart fails once such an argument is lost, and on a cluster the run folder is the storage
    # every node reaches (docs/usage.md).
    start_file = run_dir / "checkpoints" / "start.pt"
    save_start(start, start_file)
    has_coordinator = scheme(cfg.algo).has_coordinator
    progress.phase(f"starting {count(cfg.fleet.size, 'vehicle actor')} ({cpu_vehicle:g} CPU each)"
                   + (f" and the coordinator actor ({cpu_coord:g} CPU)" if has_coordinator else "")
                   + "; each loads the starting policy")
    coordinator, coordinator_name = None, None
    if has_coordinator:
        coordinator_name = f"fleet_ray_coordinator_{uuid.uuid4().hex[:12]}"  # this run's, unique on the cluster
        coordinator = ray.remote(num_cpus=cpu_coord, num_gpus=rc.num_gpus_coordinator, max_concurrency=8,
                                 max_restarts=rc.max_restarts, max_task_retries=0)(CoordinatorWorker).options(
            name=coordinator_name).remote(
            cfg, str(start_file), spaces[0], spaces[1], str(run_dir / "checkpoints" / "coordinator"))
        made.append(coordinator)
        # registered under its name before any vehicle looks
        recovery.call(COORDINATOR, coordinator, "latest_version")
    board, peers_name = None, None
    if scheme(cfg.algo).distils_from_peers:  # algo=peer: a board that stores references only (no CPU share)
        peers_name = f"fleet_ray_peers_{uuid.uuid4().hex[:12]}"
        # a named actor is registered as it is created: vehicles find it by name at once, and their first
        # calls wait in its queue while it starts
        board = ray.remote(num_cpus=0, max_restarts=rc.max_restarts, max_task_retries=0)(PeerBoard).options(
            name=peers_name).remote()
        made.append(board)
        for i in range(cfg.fleet.size):  # a resumed run: vehicles that have left stay out
            if cfg.fleet.routes_of(i).stop <= routes_done.get(i, 0) < cfg.fleet.num_routes:
                board.remove.remote(i)
    actor_cls = ray.remote(num_cpus=cpu_vehicle, num_gpus=rc.num_gpus_per_vehicle,
                           max_restarts=rc.max_restarts, max_task_retries=0)(VehicleWorker)
    vehicles = {i: actor_cls.remote(i, cfg, str(start_file), str(run_dir / "checkpoints" / f"vehicle_{i}"),
                                    coordinator_name, peers_name)
                for i in range(cfg.fleet.size)}
    made.extend(vehicles.values())
    for i, actor in vehicles.items():  # every actor constructed
        recovery.call(f"vehicle {i}", actor, "routes_done", probe="routes_done")
    return _Actors(vehicles, coordinator, board)


def _process_groups(actors: _Actors) -> dict[str, list[int]]:
    """The pids of the vehicle actors, the coordinator actor and the driver (cpu_spent's groups)."""
    return {"vehicle_processes": ray.get([a.pid.remote() for a in actors.vehicles.values()]),
            "coordinator_process": [ray.get(actors.coordinator.pid.remote())] if actors.coordinator is not None else [],
            "driver": [os.getpid()]}


class _FleetLoop:
    """The training loop: a route at a time per vehicle actor, as each finishes (no lockstep), the
    coordinator's updates beside them, vehicles joining and leaving as scheduled (fleet.join /
    fleet.leave: vehicle i drives routes_of(i); a vehicle that joins at route s starts once every vehicle
    driving, joined and not yet gone, has finished s routes, as in the serial runner), and an actor that
    crashed brought back from its checkpoint."""

    def __init__(self, cfg: RunConfig, actors: _Actors, recovery: Recovery, routes_done: dict[int, int],
                 on_route: Callable, on_coordinator: Callable):
        self.cfg, self.actors, self.recovery = cfg, actors, recovery
        self.on_route, self.on_coordinator = on_route, on_coordinator
        vehicles = actors.vehicles
        self.span = {i: cfg.fleet.routes_of(i) for i in vehicles}
        self.done = {i: routes_done.get(i, 0) for i in vehicles}
        self.waiting = {i for i in vehicles if self.done[i] < self.span[i].start}
        self.pending: dict[Any, int] = {}  # a run_route call in flight -> its vehicle
        self.update_ref: Any = None

    def drive(self) -> None:
        vehicles, coordinator = self.actors.vehicles, self.actors.coordinator
        for i in vehicles:
            if i not in self.waiting and self.done[i] < self.span[i].stop:
                self._next_route(i)
        self.update_ref = coordinator.update.remote(1.0) if coordinator is not None else None
        self._admit_joiners()
        while self.pending:
            waits = list(self.pending) + ([self.update_ref] if self.update_ref is not None else [])
            ready, _ = ray.wait(waits, num_returns=1, timeout=10.0)
            for ref in ready:
                if self.update_ref is not None and ref == self.update_ref:
                    self._coordinator_updated(ref)
                else:
                    self._route_returned(ref)
        if self.update_ref is not None:
            try:
                self.on_coordinator(ray.get(self.update_ref))
            except Exception as err:  # died during the last update: that update is lost, the run is not
                if not actor_fault(err):
                    raise
                self.recovery.coordinator_restarts += 1
                self.recovery.memory_restarts += out_of_memory(err)

    def _next_route(self, vid: int) -> None:
        self.pending[self.actors.vehicles[vid].run_route.remote()] = vid

    def _admit_joiners(self) -> None:
        driving = [self.done[i] for i in self.actors.vehicles
                   if i not in self.waiting and self.done[i] < self.span[i].stop]
        progress = min(driving) if driving else self.cfg.fleet.num_routes
        for i in sorted(self.waiting):
            if self.span[i].start <= progress:
                self.waiting.discard(i)
                self.done[i] = ray.get(self.actors.vehicles[i].join.remote(self.span[i].start))
                log.info("vehicle %d joins at route %d", i, self.span[i].start)
                self._next_route(i)

    def _coordinator_updated(self, ref: Any) -> None:
        coordinator = self.actors.coordinator
        try:
            self.on_coordinator(ray.get(ref))
        except Exception as err:
            if not actor_fault(err):
                raise
            # vehicles keep driving with the group policy they hold meanwhile
            version = self.recovery.bring_back(COORDINATOR, coordinator, err, probe="latest_version")
            log.warning("coordinator is back at group version %d after %.1f s", version, self.recovery.recovery_s[-1])
        self.update_ref = coordinator.update.remote(1.0)

    def _route_returned(self, ref: Any) -> None:
        vid = self.pending.pop(ref)
        try:
            row, outs = ray.get(ref)
        except Exception as err:
            if not actor_fault(err):
                raise
            row = self._vehicle_back(vid, err)
            if row is None:
                self._next_route(vid)
                return
            outs = []
        self.on_route(row, outs)
        self.done[vid] = row["route_idx"] + 1
        if self.done[vid] < self.span[vid].stop:
            self._next_route(vid)
        elif self.done[vid] < self.cfg.fleet.num_routes:  # fleet.leave: it is gone from the group policy
            log.info("vehicle %d leaves after route %d", vid, row["route_idx"])
            if self.actors.coordinator is not None:
                self.recovery.call(COORDINATOR, self.actors.coordinator, "remove", vid)
            if self.actors.board is not None:
                self.actors.board.remove.remote(vid)
        self._admit_joiners()

    def _vehicle_back(self, vid: int, err: BaseException) -> dict | None:
        """Vehicle `vid` crashed during its route: Ray restarts it from its checkpoint. The row of a route
        it checkpointed before its reply reached the driver (as on resume; only its timings are lost), or
        None when the route is to be driven again."""
        actor = self.actors.vehicles[vid]
        resumed_at = self.recovery.bring_back(f"vehicle {vid}", actor, err, probe="routes_done")
        lost: dict = {}
        if resumed_at < self.span[vid].start:  # it died before its first checkpoint: join again
            resumed_at = ray.get(actor.join.remote(self.span[vid].start))
        elif resumed_at > self.done[vid]:
            lost = ray.get(actor.last_row.remote())
        log.warning("vehicle %d is back at route %d after %.1f s", vid, resumed_at, self.recovery.recovery_s[-1])
        return lost if lost.get("route_idx") == resumed_at - 1 else None
