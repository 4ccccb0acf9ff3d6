"""A ceiling on the gear schedule: the best gear sequence on a fixed speed trace, by dynamic programming.

Given a speed trace v_0..v_T (one value per env step, v_0 the env's start speed) the truck is
assumed to drive exactly that trace; everything the env's reward (paper Eq. (rewards) of Kerbel,
Ayalew & Ivanco, "Shared Learning of Powertrain Control Policies for Vehicle Fleets") charges is
then a function of the step and of the gear alone, and the best gear sequence is a highest-reward
path over (step, gear, shift history). The model, term by term, for step k in gear g:

- Episode constants: those of a reset `PowertrainEnv(route, config, randomize=False)` (the
  evaluation mass, headway and s0, no lead-speed noise; grade by road position when
  `config.use_grade`), so the figures are those `evaluate` measures.
- Wheel torque: the one Heun's step of Eq. (vehicle) needs to go from v_k to v_{k+1} with the
  gear's effective mass (engine inertia only while the clutch is closed: wheel-side engine speed
  >= idle and no shift in the step), solved exactly. Where the step ends at standstill every
  torque below the one that just stops the truck gives the same trace; the model takes the best
  of them for the reward (engine brake against service brake at the fuel map's grid points).
- Feasibility, as the env limits torque: a positive torque must be within the full-load curve at
  the engine speed (idle while the clutch slips) times ratio and driveline efficiency, and every
  torque within the action bound +-T_t,max; a gear that cannot give the trace's torque cannot
  follow the trace and is excluded at that step (the env would cap the torque and the truck would
  leave the trace). Engine speed limits are those of the env and no others: a downshift may not
  go above the governed speed, the rev-limit upshift below, and the full-load curve (0 at
  high idle) limits the torque of a gear held above the governed speed where the reversal
  inhibit blocks that upshift.
- Reward terms, each as the env computes it: acceleration error |A_des,t-1 - A_t| / Delta A_max
  (the IDM demand along the trace's own gap to the lead; the same for every gear, so it shifts
  the bound and every controller on the trace equally), fuel rate from the (rpm, torque) table,
  shift |gear change|, torque |T_t| / T_t,max, power reserve at the step's end; the collision
  penalty where the trace's gap reaches 0. The torque term is charged on the torque the trace
  needs, which is at most the |request| the env charges (a request above full load, or a positive
  one during a shift, is charged in full by the env): so for a trace a controller drove, the model
  scores that controller's own gear sequence at least as well as the env did.
- Transmission rules, exactly those of `PowertrainEnv.step`: one gear per step; an upshift only to
  an engine speed >= the upshift floor, a downshift only to <= governed speed; no reversal of the
  last shift within `shift_reversal_inhibit_s` (the DP state carries the last shift's direction and
  the steps the inhibit has left); at or above the rev limit the transmission upshifts and below
  the lug limit it downshifts where that shift is operable, whatever was asked.
- Shift torque interruption: the env gives no engine torque in a step in which the gear changes.
  On a fixed trace that step can only be driven as the env drives it where the trace needs no
  positive wheel torque (the service brakes give the rest). `interruption="ignore"` (the bound)
  scores a shift step as the better of that interrupted step (where it can follow the trace) and
  the step driven in the new gear as if it had been engaged throughout: the tracking cost of the
  interruption (the speed a real shift under load loses and must make up) is not charged, so the
  bound is optimistic, and it is an upper bound of the env's reward for every gear schedule that
  drives the trace. `interruption="charge"` scores only the interrupted step (the env exactly):
  a shift is possible only where the trace needs no positive wheel torque; on a trace driven by a
  controller through the env its own shift steps are such steps.

What it bounds: every gear schedule that drives the given trace (for a controller's own trace:
that controller's env reward <= the bound on it; tests/test_gear_bound.py). It is not a bound over
controllers that drive another trace: one that tracks the driver's demand better than the trace
does gains acceleration-error reward the trace does not have. `desired_trace` gives the trace
with no acceleration error (the demand met wherever a gear can give it); a bound on it is the
ceiling for a controller that tracks perfectly, not a proof that no other trace scores higher.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet_ray.env import powertrain as pt
from fleet_ray.env.config import EnvConfig
from fleet_ray.env.environment import (GRADE_STEP_M, LUG_LIMIT_RPM, PR_SPEED_STEP, REV_LIMIT_RPM, UPSHIFT_FLOOR_RPM,
                                      PowertrainEnv)
from fleet_ray.routes.route import Route, as_route
from fleet_ray.validation import ConfigError, require

INTERRUPTIONS = ("ignore", "charge")
N_REQUESTS = 3  # gear-change requests -1, 0, +1 (the env's action index 0, 1, 2)
FULL_LOAD_RTOL = 1e-9  # a torque this close to the full-load curve (the trace's own cap) is within it
TORQUE_ATOL_NM = 1e-6  # absolute tolerance of those comparisons (a torque this close to 0 is none)


# --------------------------------------------------------------------------------------- transmission
@dataclass(frozen=True)
class TransmissionRules:
    """The gear rules of `PowertrainEnv.step` for a gearbox with len(rpm_per_mps) - 1 gears."""

    rpm_per_mps: tuple[float, ...]  # engine rpm per m/s in each gear (index 0 unused)
    upshift_floor_rpm: float = UPSHIFT_FLOOR_RPM
    governed_rpm: float = pt.GOVERNED_RPM
    rev_limit_rpm: float = REV_LIMIT_RPM
    lug_limit_rpm: float = LUG_LIMIT_RPM
    rev_limit_upshift: bool = True
    lug_limit_downshift: bool = True
    inhibit_steps: int = 6  # EnvConfig's 3 s at 0.5 s steps: a shift may not be reversed at the next 5 steps

    def __post_init__(self) -> None:
        require(len(self.rpm_per_mps) >= 2, "rules.rpm_per_mps", self.rpm_per_mps, "index 0 and at least one gear")
        require(self.inhibit_steps >= 0, "rules.inhibit_steps", self.inhibit_steps, "an integer >= 0")

    @property
    def n_gears(self) -> int:
        return len(self.rpm_per_mps) - 1

    @property
    def inhibit_left_max(self) -> int:
        """Steps during which a shift may not be reversed (the env's inhibit counter after a shift)."""
        return max(self.inhibit_steps - 1, 0)

    @property
    def n_history(self) -> int:
        """Shift-history states per gear: none pending, or (last direction, steps left)."""
        return 1 + 2 * self.inhibit_left_max

    @classmethod
    def from_config(cls, config: EnvConfig) -> "TransmissionRules":
        return cls(rpm_per_mps=pt.rpm_per_mps(config.final_drive_ratio, config.wheel_radius_m),
                   upshift_floor_rpm=config.upshift_floor_rpm, lug_limit_rpm=config.lug_limit_rpm,
                   rev_limit_upshift=config.rev_limit_upshift, lug_limit_downshift=config.lug_limit_downshift,
                   inhibit_steps=int(round(config.shift_reversal_inhibit_s / config.dt)))

    # history <-> (last shift direction, inhibit steps left)
    def history_index(self, last_shift: int, inhibit_left: int) -> int:
        if inhibit_left <= 0:
            return 0
        return 1 + (self.inhibit_left_max if last_shift > 0 else 0) + inhibit_left - 1

    def history(self, index: int) -> tuple[int, int]:
        if index == 0:
            return 0, 0
        side, left = divmod(index - 1, self.inhibit_left_max)
        return (1 if side else -1), left + 1

    def state_index(self, gear: int, last_shift: int = 0, inhibit_left: int = 0) -> int:
        return (gear - 1) * self.n_history + self.history_index(last_shift, inhibit_left)


# rpm flags a step's gear rules read (bit per flag; FLAG_CODES combinations)
UP_OK, DOWN_OK, AT_REV, BELOW_LUG = 1, 2, 4, 8
FLAG_CODES = 16


def gear_outcome(rules: TransmissionRules, request: int, gear: int, last_shift: int, inhibit_left: int,
                 flags: int) -> tuple[int, bool]:
    """(gear after the step, whether it changed) for a request of -1/0/+1, as `PowertrainEnv.step` rules.

    flags: UP_OK (the next gear up gives >= the upshift floor), DOWN_OK (the next gear down gives
    <= governed), AT_REV (>= the rev limit in gear), BELOW_LUG (< the lug limit in gear)."""
    new_gear, shifted = gear + request, False
    reverses = inhibit_left > 0 and request == -last_shift
    if new_gear != gear and 1 <= new_gear <= rules.n_gears and not reverses:
        shifted = bool(flags & UP_OK) if new_gear > gear else bool(flags & DOWN_OK)
    if (not shifted and rules.rev_limit_upshift and gear < rules.n_gears and flags & AT_REV
            and not (inhibit_left > 0 and last_shift < 0) and flags & UP_OK):
        new_gear, shifted = gear + 1, True
    if (not shifted and rules.lug_limit_downshift and gear > 1 and flags & BELOW_LUG
            and not (inhibit_left > 0 and last_shift > 0) and flags & DOWN_OK):
        new_gear, shifted = gear - 1, True
    return (new_gear if shifted else gear), shifted


@dataclass(frozen=True)
class Transitions:
    """Per step, for every DP state (gear, shift history) and request: next state, gear, shift."""

    rules: TransmissionRules
    flags: np.ndarray  # (T, G) int: rpm flag code of gear g at step k's start speed
    next_state: np.ndarray  # (FLAG_CODES, S, 3) int
    new_gear: np.ndarray  # (FLAG_CODES, S, 3) int
    shifted: np.ndarray  # (FLAG_CODES, S, 3) bool
    state_gear: np.ndarray  # (S,) int: the gear of each state

    @property
    def steps(self) -> int:
        return int(self.flags.shape[0])


def rpm_flags(rules: TransmissionRules, speed: np.ndarray) -> np.ndarray:
    """(T, G) flag codes from the speed at each step's start."""
    v = np.asarray(speed, dtype=np.float64)[:, None]
    k = np.asarray(rules.rpm_per_mps, dtype=np.float64)
    g = np.arange(1, rules.n_gears + 1)
    up_k = np.concatenate([k[2:], [0.0]])  # rpm per m/s one gear up (none above the top gear)
    down_k = np.concatenate([[0.0], k[1:-1]])  # one gear down (none below first)
    up_ok = (g < rules.n_gears) & (v * up_k >= rules.upshift_floor_rpm)
    down_ok = (g > 1) & (v * down_k <= rules.governed_rpm)
    rpm = v * k[1:]
    return (up_ok * UP_OK + down_ok * DOWN_OK + (rpm >= rules.rev_limit_rpm) * AT_REV
            + (rpm < rules.lug_limit_rpm) * BELOW_LUG).astype(np.int64)


def transitions(rules: TransmissionRules, speed: np.ndarray) -> Transitions:
    """The DP's transition tables for steps starting at speed[0..T-1]."""
    n_h, n_s = rules.n_history, rules.n_gears * rules.n_history
    nxt = np.zeros((FLAG_CODES, n_s, N_REQUESTS), dtype=np.int64)
    ng = np.zeros_like(nxt)
    sh = np.zeros(nxt.shape, dtype=bool)
    for code in range(FLAG_CODES):
        for s in range(n_s):
            gear, (last, left) = s // n_h + 1, rules.history(s % n_h)
            for r in range(N_REQUESTS):
                g2, shifted = gear_outcome(rules, r - 1, gear, last, left, code)
                if shifted:
                    last2, left2 = (1 if g2 > gear else -1), rules.inhibit_left_max
                else:
                    last2, left2 = last, max(left - 1, 0)
                nxt[code, s, r] = rules.state_index(g2, last2, left2)
                ng[code, s, r], sh[code, s, r] = g2, shifted
    return Transitions(rules, rpm_flags(rules, speed), nxt, ng, sh, np.arange(n_s) // n_h + 1)


# --------------------------------------------------------------------------------------- the DP
@dataclass(frozen=True)
class Schedule:
    """A gear schedule and its score: gear and shift per step, per-step reward, total."""

    gears: np.ndarray  # (T,) the gear in each step (after its change)
    shifted: np.ndarray  # (T,) bool: the gear changed in the step
    rewards: np.ndarray  # (T,) per-step reward of the tables the schedule was scored on
    total: float


def solve_schedule(stay: np.ndarray, shift: np.ndarray, trans: Transitions, start_gear: int) -> Schedule:
    """The schedule of highest total reward from start_gear (no shift history) over trans's steps.

    stay[k, g-1]: reward of step k in gear g without a shift; shift[k, g-1]: of a step that shifts
    into g (-inf: not drivable). Raises ConfigError if no schedule is drivable."""
    n_t, n_g = trans.steps, trans.rules.n_gears
    for name, table in (("stay", stay), ("shift", shift)):
        require(table.shape == (n_t, n_g), f"{name}.shape", table.shape, f"({n_t}, {n_g}) (steps, gears)")
    require(1 <= start_gear <= n_g, "start_gear", start_gear, f"a gear in 1..{n_g}")
    n_s = trans.state_gear.size
    states = np.arange(n_s)
    gear_col = trans.state_gear - 1
    value = np.zeros(n_s)
    choice = np.zeros((n_t, n_s), dtype=np.int8)
    for k in range(n_t - 1, -1, -1):
        code = trans.flags[k, gear_col]
        ns, ng, sh = trans.next_state[code, states], trans.new_gear[code, states], trans.shifted[code, states]
        q = np.where(sh, shift[k, ng - 1], stay[k, ng - 1]) + value[ns]
        best = np.argmax(q, axis=1)
        choice[k] = best
        value = q[states, best]
    start = trans.rules.state_index(start_gear)
    if not np.isfinite(value[start]):
        raise ConfigError(_infeasible_message(stay, shift, trans, start))
    gears = np.zeros(n_t, dtype=np.int64)
    shifted = np.zeros(n_t, dtype=bool)
    rewards = np.zeros(n_t)
    s = start
    for k in range(n_t):
        code, r = trans.flags[k, gear_col[s]], choice[k, s]
        g, sh = trans.new_gear[code, s, r], trans.shifted[code, s, r]
        gears[k], shifted[k] = g, sh
        rewards[k] = shift[k, g - 1] if sh else stay[k, g - 1]
        s = trans.next_state[code, s, r]
    return Schedule(gears, shifted, rewards, float(value[start]))


def _infeasible_message(stay: np.ndarray, shift: np.ndarray, trans: Transitions, start: int) -> str:
    reach = np.zeros(trans.state_gear.size, dtype=bool)
    reach[start] = True
    for k in range(trans.steps):
        nxt = np.zeros_like(reach)
        for s in np.nonzero(reach)[0]:
            code = trans.flags[k, trans.state_gear[s] - 1]
            for r in range(N_REQUESTS):
                g, sh = trans.new_gear[code, s, r], trans.shifted[code, s, r]
                if np.isfinite(shift[k, g - 1] if sh else stay[k, g - 1]):
                    nxt[trans.next_state[code, s, r]] = True
        if not nxt.any():
            gears = sorted({int(trans.state_gear[s]) for s in np.nonzero(reach)[0]})
            return (f"trace step {k}: no gear the transmission can be in (gears {gears} reachable) can follow the "
                    "trace there (torque beyond full load or the action bound)")
        reach = nxt
    return "no drivable gear schedule (a later step cannot be reached with a finite reward)"


def replay_schedule(stay: np.ndarray, shift: np.ndarray, trans: Transitions, start_gear: int,
                    gears: np.ndarray) -> Schedule:
    """Score a given gear sequence (the gear in each step) on the tables, checking the rules allow it.

    Raises ConfigError naming the first step whose gear the transmission cannot reach."""
    gears = np.asarray(gears, dtype=np.int64)
    require(gears.shape == (trans.steps,), "gears.shape", gears.shape, f"({trans.steps},) (one gear per step)")
    rules = trans.rules
    s = rules.state_index(start_gear)
    shifted = np.zeros(trans.steps, dtype=bool)
    rewards = np.zeros(trans.steps)
    for k, g in enumerate(gears):
        code = trans.flags[k, trans.state_gear[s] - 1]
        hits = [r for r in range(N_REQUESTS) if trans.new_gear[code, s, r] == g]
        if not hits:
            raise ConfigError(f"gears[{k}]={int(g)}: expected a gear the transmission can reach from gear "
                              f"{int(trans.state_gear[s])} at step {k}")
        r = hits[0]
        shifted[k] = trans.shifted[code, s, r]
        rewards[k] = shift[k, g - 1] if shifted[k] else stay[k, g - 1]
        s = trans.next_state[code, s, r]
    return Schedule(gears, shifted, rewards, float(rewards.sum()))


# --------------------------------------------------------------------------------------- the trace model
@dataclass(frozen=True)
class Vehicle:
    """The env's constants of a deterministic episode on a route (a reset PowertrainEnv(randomize=False))."""

    config: EnvConfig
    rules: TransmissionRules
    start_speed: float  # m/s, the lead's first speed
    start_position: float  # m, behind the lead by the IDM's equilibrium gap
    start_gear: int
    start_demand: float  # m/s^2, the IDM's first A_des
    mass_kg: float
    m_free: float  # effective mass with the clutch open
    m_engaged: tuple[float, ...]  # per gear (index 0 unused)
    ratio: tuple[float, ...]  # total ratio per gear (index 0 unused)
    pr_table: tuple[float, ...]  # P_r,max(v) of the power-reserve term
    aero: float  # 0.5 rho C_d A_f
    weights: tuple[float, float, float, float, float]  # the env's normalised weights (acc, fuel, shift, torque, pr)
    steps: int  # steps of the route
    env: PowertrainEnv  # the reset episode (lead trace, resistances, IDM)

    def resistance(self, position: np.ndarray) -> np.ndarray:
        """Rolling + grade resistance [N] at road positions, as the env looks them up."""
        env = self.env
        x = np.asarray(position, dtype=np.float64)
        if not self.config.use_grade:
            return np.full(x.shape, env._f_roll[0])
        idx = np.minimum(np.where(x > 0.0, (x / GRADE_STEP_M).astype(np.int64), 0), len(env._f_roll) - 1)
        return np.asarray(env._f_roll)[idx] + np.asarray(env._f_grade)[idx]

    def demand(self, step: int, speed: float, position: float) -> float:
        """The IDM's A_des after `step` steps at that speed and road position."""
        return self.env._idm(speed, self.env._v_lead[step], self.env._x_lead[step] - position)


def vehicle(route: Route | np.ndarray, config: EnvConfig | None = None) -> Vehicle:
    """The evaluation episode's constants on `route` (EnvConfig() when config is None)."""
    cfg = config if config is not None else EnvConfig()
    require(isinstance(cfg, EnvConfig), "config", type(cfg).__name__, "an EnvConfig or None")
    env = PowertrainEnv(as_route(route), cfg, randomize=False)
    env.reset(seed=0)
    return Vehicle(cfg, TransmissionRules.from_config(cfg), float(env._v), float(env._x), int(env._gear),
                   float(env._a_des), float(env.mass_kg), float(env._m_free), tuple(env._m_engaged),
                   tuple(env._ratio), tuple(env._pr_table), float(env._aero), tuple(env._w), int(env._steps), env)


@dataclass(frozen=True)
class TraceModel:
    """A speed trace on a route with the env's episode constants and the gear-independent terms."""

    route_name: str
    vehicle: Vehicle
    speed: np.ndarray  # (T+1,) m/s, v_0 the env's start speed
    position: np.ndarray  # (T+1,) m, the env's road position
    accel_demand: np.ndarray  # (T,) A_des used by step k's reward (the IDM's demand after step k-1)
    gap: np.ndarray  # (T,) gap to the lead after step k
    constant_reward: np.ndarray  # (T,) acceleration-error term (and the collision penalty) of step k
    force_resist: np.ndarray  # (T,) N, rolling + grade resistance at step k's start position

    @property
    def steps(self) -> int:
        return int(self.speed.size - 1)

    @property
    def distance_m(self) -> float:
        return float(self.position[-1] - self.position[0])

    @property
    def config(self) -> EnvConfig:
        return self.vehicle.config

    @property
    def rules(self) -> TransmissionRules:
        return self.vehicle.rules


def trace_model(route: Route | np.ndarray, speed, config: EnvConfig | None = None) -> TraceModel:
    """The model of driving `speed` (v_0..v_T at the env's dt) on `route` with config's evaluation settings."""
    route = as_route(route)
    try:
        v = np.asarray(speed, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"speed={speed!r}: expected a 1-D array of speeds [m/s]") from None
    require(v.ndim == 1 and v.size >= 2, "speed", f"shape {v.shape}",
            "a 1-D trace of at least 2 speeds (v_0 and one step) [m/s]")
    bad = ~np.isfinite(v) | (v < 0.0)
    require(not bad.any(), "speed", f"{v[np.argmax(bad)] if bad.any() else 0.0!r} at index {int(np.argmax(bad))}",
            "finite speeds >= 0 m/s")
    veh = vehicle(route, config)
    cfg, n_t = veh.config, v.size - 1
    require(n_t <= veh.steps, "speed", f"{v.size} values",
            f"at most {veh.steps + 1} (route {route.name!r} has {veh.steps} steps of {cfg.dt} s)")
    require(abs(v[0] - veh.start_speed) <= 1e-9 * max(1.0, veh.start_speed), "speed[0]", float(v[0]),
            f"the env's start speed on {route.name!r}, {veh.start_speed!r} m/s (the lead's first speed)")
    dt = cfg.dt
    x = np.empty(n_t + 1)
    x[0] = veh.start_position
    for k in range(n_t):
        x[k + 1] = x[k] + 0.5 * (v[k] + v[k + 1]) * dt
    gap = np.asarray(veh.env._x_lead[1:n_t + 1]) - x[1:]
    a_des = np.empty(n_t)
    a_des[0] = veh.start_demand
    for k in range(1, n_t):
        a_des[k] = veh.demand(k, float(v[k]), float(x[k]))
    collided = np.nonzero(gap <= 0.0)[0]
    require(collided.size == 0 or collided[0] == n_t - 1, "speed",
            f"a collision at step {int(collided[0]) if collided.size else -1} of {n_t}",
            "a trace that ends at its first collision (the env ends the episode there)")
    const = -veh.weights[0] * np.abs(a_des - (v[1:] - v[:-1]) / dt)
    const = np.where(gap <= 0.0, const - cfg.collision_penalty, const)
    return TraceModel(route.name, veh, v, x, a_des, gap, const, veh.resistance(x[:-1]))


def heun_speed(veh: Vehicle, v: np.ndarray, torque: np.ndarray, mass: np.ndarray, resist: np.ndarray) -> np.ndarray:
    """The env's Heun step of Eq. (vehicle): speed after dt from v with wheel torque, effective mass, resistance."""
    dt, r, c = veh.config.dt, veh.config.wheel_radius_m, veh.aero
    f_const = torque / r - resist
    a0 = (f_const - c * v * v) / mass
    vp = np.maximum(v + a0 * dt, 0.0)
    return np.maximum(v + 0.5 * (a0 + (f_const - c * vp * vp) / mass) * dt, 0.0)


def required_torque(veh: Vehicle, v: np.ndarray, v_next: np.ndarray, mass: np.ndarray,
                    resist: np.ndarray) -> np.ndarray:
    """Wheel torque with which the env's Heun step goes from v to v_next (for v_next = 0: the largest
    torque that still ends at standstill); NaN where no torque reaches v_next."""
    dt, r, c = veh.config.dt, veh.config.wheel_radius_m, veh.aero
    v, v_next, mass, resist = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (v, v_next, mass, resist)))
    beta = dt / mass
    alpha = v - beta * c * v * v  # predictor speed = alpha + beta * F
    a_q = c * beta * beta
    b_q = 2.0 * c * alpha * beta - 2.0
    c_q = c * alpha * alpha + c * v * v + 2.0 * mass * (v_next - v) / dt
    disc = b_q * b_q - 4.0 * a_q * c_q
    with np.errstate(invalid="ignore", divide="ignore"):
        force = 2.0 * c_q / (-b_q + np.sqrt(disc))  # the root near the linear solution (stable form)
    clamped = alpha + beta * force < 0.0  # the predictor would be negative: the env clamps it to 0
    force_cl = mass * (v_next - v) / dt + 0.5 * c * v * v
    force = np.where(clamped & (alpha + beta * force_cl <= 0.0), force_cl, force)
    return np.where(disc >= 0.0, r * (force + resist), np.nan)


def _interp_grid(values: list[float], rpm: np.ndarray, tab: pt.EngineTables) -> np.ndarray:
    """pt.rpm_curve over arrays."""
    x = np.clip((rpm - tab.rpm0) / tab.rpm_step, 0.0, tab.n_rpm - 1.000001)
    i = x.astype(np.int64)
    arr = np.asarray(values)
    return arr[i] + (arr[i + 1] - arr[i]) * (x - i)


def _fuel(rpm: np.ndarray, torque: np.ndarray, tab: pt.EngineTables) -> np.ndarray:
    """pt.fuel_rate_gps over arrays."""
    x = np.clip((rpm - tab.rpm0) / tab.rpm_step, 0.0, tab.n_rpm - 1.000001)
    y = np.clip((torque - tab.nm0) / tab.nm_step, 0.0, tab.n_nm - 1.000001)
    i, j = x.astype(np.int64), y.astype(np.int64)
    fx, fy = x - i, y - j
    f = np.asarray(tab.fuel)
    k = i * tab.n_nm + j
    lo = f[k] + (f[k + 1] - f[k]) * fy
    hi = f[k + tab.n_nm] + (f[k + tab.n_nm + 1] - f[k + tab.n_nm]) * fy
    return lo + (hi - lo) * fx


@dataclass(frozen=True)
class StepTerms:
    """Per (step, gear) figures of one way of driving the step (NaN/-inf where it cannot follow the trace)."""

    torque_nm: np.ndarray  # wheel torque
    engine_torque_nm: np.ndarray
    fuel_gps: np.ndarray
    reward_fuel: np.ndarray
    reward_torque: np.ndarray
    reward_power_reserve: np.ndarray
    feasible: np.ndarray  # bool

    def reward(self, constant: np.ndarray, shift_term: float = 0.0) -> np.ndarray:
        r = constant[:, None] + self.reward_fuel + self.reward_torque + self.reward_power_reserve - shift_term
        return np.where(self.feasible, r, -np.inf)


def step_terms(model: TraceModel, interrupted: bool) -> StepTerms:
    """Each step in each gear: driven with the clutch as the env has it without a shift (interrupted=False),
    or as the env drives a shift step (no engine torque; interrupted=True)."""
    veh, tab = model.vehicle, pt.engine_tables()
    c = veh.config
    k_rpm = np.asarray(veh.rules.rpm_per_mps[1:])
    ratio = np.asarray(veh.ratio[1:])
    v, vn = model.speed[:-1, None], model.speed[1:, None]
    rpm_wheel = v * k_rpm
    engaged = (rpm_wheel >= pt.IDLE_RPM) & (not interrupted)
    rpm = np.maximum(rpm_wheel, pt.IDLE_RPM)
    mass = np.where(engaged, np.asarray(veh.m_engaged[1:]), veh.m_free)
    torque = required_torque(veh, v, vn, mass, model.force_resist[:, None])
    stopping = np.broadcast_to(vn == 0.0, torque.shape)
    torque = np.where(stopping, np.minimum(torque, 0.0), torque)  # every torque below the stopping one ends at 0
    t_max = float(c.max_wheel_torque_nm)
    feasible = np.isfinite(torque) & (np.abs(torque) <= t_max * (1.0 + FULL_LOAD_RTOL))
    eta = c.driveline_efficiency
    if interrupted:
        feasible &= stopping | (torque <= TORQUE_ATOL_NM)
        torque = np.minimum(torque, 0.0)
        t_eng = np.zeros_like(torque)
    else:
        t_full = _interp_grid(tab.full_load, rpm, tab)
        t_pos = torque / (ratio * eta)
        feasible &= (torque <= 0.0) | (t_pos <= t_full * (1.0 + FULL_LOAD_RTOL) + TORQUE_ATOL_NM)
        t_neg = np.where(engaged, np.maximum(torque * eta / ratio, _interp_grid(tab.engine_brake, rpm, tab)), 0.0)
        t_eng = np.where(torque >= 0.0, np.minimum(t_pos, t_full), t_neg)
    torque = np.where(feasible, torque, np.nan)
    t_eng = np.where(feasible, t_eng, np.nan)
    _, w_fuel, _, w_tq, w_pr = veh.weights
    shape = (model.steps, veh.rules.n_gears)
    torque, t_eng = np.broadcast_to(torque, shape).copy(), np.broadcast_to(t_eng, shape).copy()
    rpm = np.broadcast_to(rpm, shape)
    if not interrupted:  # a stop reached with the clutch closed: the best split of the braking torque
        _best_stop_split(veh, np.broadcast_to(engaged & stopping & (v > 0.0), shape) & np.isfinite(torque),
                         torque, t_eng, rpm)
    fuel = _fuel(rpm, np.nan_to_num(t_eng), tab)
    rpm_next = np.maximum(vn * k_rpm, pt.IDLE_RPM)
    reserve = (_interp_grid(tab.full_load, rpm_next, tab) - np.maximum(np.nan_to_num(t_eng), 0.0)) * rpm_next \
        * pt.RPM_TO_RADPS
    pr_idx = np.minimum((vn / PR_SPEED_STEP).astype(np.int64), len(veh.pr_table) - 1)
    pr_max = np.asarray(veh.pr_table)[pr_idx]
    r_pr = -w_pr * np.clip((pr_max - reserve) / pr_max, 0.0, 1.0)
    return StepTerms(torque, t_eng, fuel, -w_fuel * fuel, -w_tq * np.abs(np.nan_to_num(torque)), r_pr,
                     np.isfinite(torque))


def _best_stop_split(veh: Vehicle, where: np.ndarray, torque: np.ndarray, t_eng: np.ndarray, rpm: np.ndarray) -> None:
    """In place: at steps that end at standstill with the clutch closed, the wheel torque (at most the
    stopping one) of the best fuel + torque reward. Between the fuel map's torque grid points the
    reward is linear in the torque, so the best is at the stopping torque, at a grid point, or at
    the end of the engine brake (beyond it more braking only costs torque)."""
    c, tab = veh.config, pt.engine_tables()
    eta, t_max = c.driveline_efficiency, float(c.max_wheel_torque_nm)
    _, w_fuel, _, w_tq, _ = veh.weights
    nodes = tab.nm0 + tab.nm_step * np.arange(tab.n_nm)
    for k, gi in zip(*np.nonzero(where)):
        ratio, t0, n = veh.ratio[gi + 1], float(torque[k, gi]), float(rpm[k, gi])
        brake = pt.rpm_curve(tab, tab.engine_brake, n)
        lo = min(max(brake * ratio / eta, -t_max), t0)  # t0 beyond the engine brake: the service brakes add the rest
        e_hi = t0 * eta / ratio
        best = None
        for tw in [t0, lo] + [e * ratio / eta for e in nodes if brake < e < e_hi]:
            if not lo <= tw <= t0:
                continue
            te = max(tw * eta / ratio, brake)
            score = -w_fuel * pt.fuel_rate_gps(tab, n, te) - w_tq * abs(tw)
            if best is None or score > best[0]:
                best = (score, tw, te)
        torque[k, gi], t_eng[k, gi] = best[1], best[2]


@dataclass(frozen=True)
class RewardTables:
    """The DP's per-step reward tables and the figures behind them."""

    model: TraceModel
    interruption: str
    stay: np.ndarray  # (T, G) reward of step k in gear g, no shift
    shift: np.ndarray  # (T, G) reward of step k shifting into gear g
    stay_terms: StepTerms
    shift_terms: StepTerms  # the way of driving the shift step the table scores
    trans: Transitions


def reward_tables(model: TraceModel, interruption: str = "ignore") -> RewardTables:
    """Per-step rewards of every gear on the trace, shift steps per `interruption` (module docstring)."""
    require(interruption in INTERRUPTIONS, "interruption", interruption, f"one of {list(INTERRUPTIONS)}")
    w_shift = model.vehicle.weights[2]
    held = step_terms(model, interrupted=False)
    cut = step_terms(model, interrupted=True)
    stay = held.reward(model.constant_reward)
    cut_r = cut.reward(model.constant_reward, w_shift)
    if interruption == "charge":
        shift, shift_terms = cut_r, cut
    else:
        held_r = held.reward(model.constant_reward, w_shift)
        use_cut = cut_r > held_r
        shift = np.where(use_cut, cut_r, held_r)
        shift_terms = StepTerms(*(np.where(use_cut, getattr(cut, f), getattr(held, f))
                                  for f in StepTerms.__dataclass_fields__))
    return RewardTables(model, interruption, stay, shift, held, shift_terms, transitions(model.rules, model.speed[:-1]))


def schedule_figures(tables: RewardTables, schedule: Schedule) -> dict[str, float]:
    """reward/step, MPG, shifts/km and the mean of each reward term of a schedule on the tables' trace."""
    from fleet_ray.env.metrics import mpg

    m = tables.model
    k = np.arange(m.steps)
    gi = schedule.gears - 1

    def pick(field: str) -> np.ndarray:
        return np.where(schedule.shifted, getattr(tables.shift_terms, field)[k, gi],
                        getattr(tables.stay_terms, field)[k, gi])

    fuel_g = float(np.sum(pick("fuel_gps")) * m.config.dt)
    km = m.distance_m / 1000.0
    shifts = int(np.sum(schedule.shifted))
    accel_err = m.accel_demand - (m.speed[1:] - m.speed[:-1]) / m.config.dt
    return {
        "reward_per_step": schedule.total / m.steps,
        "mpg": mpg(km, fuel_g),
        "shifts_per_km": shifts / km if km > 0 else 0.0,
        "accel_rmse": float(math.sqrt(np.mean(accel_err ** 2))),
        "fuel_g": fuel_g,
        "distance_km": km,
        "steps": m.steps,
        "reward_accel_error": float(np.mean(m.constant_reward)),
        "reward_fuel_rate": float(np.mean(pick("reward_fuel"))),
        "reward_shift": -m.vehicle.weights[2] * shifts / m.steps,
        "reward_torque": float(np.mean(pick("reward_torque"))),
        "reward_power_reserve": float(np.mean(pick("reward_power_reserve"))),
    }


@dataclass(frozen=True)
class GearBound:
    tables: RewardTables
    schedule: Schedule
    figures: dict[str, float]


def gear_bound(route: Route | np.ndarray, speed, config: EnvConfig | None = None,
               interruption: str = "ignore") -> GearBound:
    """The best gear schedule for driving `speed` on `route` and its figures (module docstring)."""
    tables = reward_tables(trace_model(route, speed, config), interruption)
    schedule = solve_schedule(tables.stay, tables.shift, tables.trans, tables.model.vehicle.start_gear)
    return GearBound(tables, schedule, schedule_figures(tables, schedule))


# --------------------------------------------------------------------------------------- the desired trace
def desired_trace(route: Route | np.ndarray, config: EnvConfig | None = None) -> np.ndarray:
    """The driver's desired-speed trace: the IDM behind the route's lead vehicle (evaluation settings), its
    demand A_des met exactly at every step where a gear the transmission can be in can give it, else the
    nearest speed such a gear gives (full load or the action bound); shift steps as if engaged, as the
    bound scores them. Returns v_0..v_T at the env's dt."""
    veh = vehicle(route, config)
    cfg, rules, tab = veh.config, veh.rules, pt.engine_tables()
    dt, t_max, eta = cfg.dt, float(cfg.max_wheel_torque_nm), cfg.driveline_efficiency
    k_rpm = np.asarray(rules.rpm_per_mps[1:])
    ratio = np.asarray(veh.ratio[1:])
    m_eng = np.asarray(veh.m_engaged[1:])
    trans = transitions(rules, np.zeros(0))
    reach = np.zeros(trans.state_gear.size, dtype=bool)
    reach[rules.state_index(veh.start_gear)] = True
    v, x, a_des = veh.start_speed, veh.start_position, veh.start_demand
    out = [v]
    for k in range(veh.steps):
        resist = veh.resistance(np.array([x]))
        code = rpm_flags(rules, np.array([v]))[0]
        states = np.nonzero(reach)[0]
        sc = code[trans.state_gear[states] - 1]
        ns, ng = trans.next_state[sc, states].ravel(), trans.new_gear[sc, states].ravel()
        rpm_wheel = v * k_rpm
        mass = np.where(rpm_wheel >= pt.IDLE_RPM, m_eng, veh.m_free)
        t_hi = np.minimum(_interp_grid(tab.full_load, np.maximum(rpm_wheel, pt.IDLE_RPM), tab) * ratio * eta, t_max)
        vv = np.full(k_rpm.shape, v)
        lo = heun_speed(veh, vv, np.full(k_rpm.shape, -t_max), mass, resist)[ng - 1]
        hi = heun_speed(veh, vv, t_hi, mass, resist)[ng - 1]
        want = max(v + a_des * dt, 0.0)
        cand = np.clip(want, lo, hi)
        vn = float(cand[np.argmin(np.abs(cand - want))])
        reach = np.zeros_like(reach)
        reach[ns[(lo <= vn) & (vn <= hi)]] = True
        x += 0.5 * (v + vn) * dt
        v = vn
        out.append(v)
        if veh.env._x_lead[k + 1] - x <= 0.0:  # a collision ends the episode
            break
        if k + 1 < veh.steps:
            a_des = veh.demand(k + 1, v, x)
    return np.asarray(out)
