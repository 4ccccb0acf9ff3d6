"""Markov-chain synthesis of drive cycles statistically similar to a source cycle.

Paper Section 4.3 (after Lee & Filipi's cycle synthesis). Every source second has a state
(speed bin, bin of the acceleration that led to it). The chain stands on a source second and
replays the source from it; each second, with probability 1/SEGMENT_MEAN_S, it jumps to a second
drawn uniformly among those in the same state, so its transitions between states have the
source's empirical probabilities and its long-run state occupancy is the source's. The chain's
speed is the replayed source speed plus the offset it had at the last jump (the two seconds share
a speed bin, so |offset| < SPEED_BIN_MPS), shrunk by SNAP per second and dropped at source stops:
v' = v_src[j+1] + SNAP * (v - v_src[j]).
Why segments: with a jump every second the speed of a cruise-dominated cycle random-walks off its
set point into the source's rare transient states (the long-haul cycle came out at half its mean
speed with eight times its stops). Why jump by the source second's state, not by re-binning the
chain's own speed: re-binning leaks the dense cruise states into their sparse transient
neighbours (+40-80 % stops on long haul). Why a stationary start: see synthesize_cycles. All chains of one call run side by side (numpy over
chains, a Python loop over time): 50 cycles of 3,000 s take ~0.1 s.
"""
from __future__ import annotations

import numpy as np

from fleet_ray.routes.route import Route, stop_ramp
from fleet_ray.validation import require

SPEED_BIN_MPS = 1.0  # width of a speed bin above standstill
ACCEL_BIN_MPS2 = 0.2  # width of an acceleration bin
STANDSTILL_MPS = 0.1  # below this a vehicle is stopped (bin 0; also used by cycle_stats)
SNAP = 0.9  # per-step shrink of the offset between the chain's speed and the replayed source speed
SEGMENT_MEAN_S = 20.0  # mean seconds between transitions
LAUNCH_MPS2 = 0.5  # the ramp from standstill to the chain's (stationary) first state


def _bins(speed: np.ndarray, accel: np.ndarray, n_v: int, a_lo: float, n_a: int) -> tuple[np.ndarray, np.ndarray]:
    vb = np.where(speed < STANDSTILL_MPS, 0, 1 + np.minimum((speed / SPEED_BIN_MPS).astype(np.int64), n_v - 2))
    ab = np.clip(np.rint((accel - a_lo) / ACCEL_BIN_MPS2).astype(np.int64), 0, n_a - 1)
    return vb, ab


def _transition_table(speed: np.ndarray) -> dict:
    """State of every source second, and the seconds (with a successor) grouped by state."""
    accel = np.diff(speed)
    a_lo = float(np.floor(accel.min() / ACCEL_BIN_MPS2) * ACCEL_BIN_MPS2)
    n_a = int(np.rint((accel.max() - a_lo) / ACCEL_BIN_MPS2)) + 1
    n_v = int(speed.max() / SPEED_BIN_MPS) + 2
    vb, ab = _bins(speed[1:], accel, n_v, a_lo, n_a)
    state_of = np.concatenate([[0], vb * n_a + ab])  # second t >= 1: speed v[t], acceleration a[t-1]
    state_of[0] = _bins(np.zeros(1), np.zeros(1), n_v, a_lo, n_a)[0][0] * n_a + \
        _bins(np.zeros(1), np.zeros(1), n_v, a_lo, n_a)[1][0]  # a standing start
    inner = state_of[1:-1]  # seconds 1..N-2 have a successor to replay
    members = np.arange(1, len(speed) - 1)[np.argsort(inner, kind="stable")]
    count = np.bincount(inner, minlength=n_v * n_a)
    offset = np.concatenate([[0], np.cumsum(count)[:-1]])
    # states with no replayable second (only the last one can be such) borrow the nearest populated
    # state of the same speed bin, else the nearest overall
    populated = np.nonzero(count)[0]
    remap = np.empty(n_v * n_a, dtype=np.int64)
    for k in range(n_v * n_a):
        same_v = populated[populated // n_a == k // n_a]
        pool = same_v if len(same_v) else populated
        remap[k] = pool[np.argmin(np.abs(pool - k))]
    return dict(members=members, count=count[remap][state_of], offset=offset[remap][state_of])


def synthesize_cycles(source: Route, n: int, seed: int, length_s: float | None = None) -> list[Route]:
    """n cycles drawn from the source's speed x acceleration Markov chain, each from and to a stop.

    A chain starts at a source second drawn uniformly (the chain's stationary distribution; a
    standing start would over-weight the source's stop-and-go sections, which are the only places
    with standstill states), reached from standstill by a LAUNCH_MPS2 ramp; it runs `length_s`
    seconds in all (default: the source's duration) and is then ramped down to standstill at
    1 m/s^2 if still moving. Grade is zero: the source's grade belongs to its own positions.
    Deterministic given `seed`.
    """
    require(isinstance(n, (int, np.integer)) and n >= 1, "synthesize_cycles.n", n, "an integer >= 1")
    steps = int(round(length_s)) if length_s is not None else len(source) - 1
    require(steps >= 10, "synthesize_cycles.length_s", length_s, "at least 10 s")
    speed = source.speed_mps
    require(speed.max() > STANDSTILL_MPS and len(speed) >= 3, f"synthesize_cycles.source[{source.name}]",
            "a standstill trace", "a cycle that moves")
    tab = _transition_table(speed)
    members, count, offset = tab["members"], tab["count"], tab["offset"]  # count/offset per source second
    n, last, v_max = int(n), len(speed) - 1, float(speed.max())
    rng = np.random.default_rng(seed)
    j = rng.integers(1, last, size=n)
    draw, jump_u = rng.random((steps, n)), rng.random((steps, n))
    v = speed[j].copy()
    out = np.empty((steps + 1, n))
    out[0] = v
    for t in range(steps):
        jump = (jump_u[t] < 1.0 / SEGMENT_MEAN_S) | (j >= last)
        j = np.where(jump, members[offset[j] + (draw[t] * count[j]).astype(np.int64)], j)
        nxt = speed[j + 1]
        v = np.where(nxt < STANDSTILL_MPS, nxt, np.clip(nxt + SNAP * (v - speed[j]), 0.0, v_max))
        j = j + 1
        out[t + 1] = v
    routes = []
    for i in range(n):
        launch = np.arange(0.0, out[0, i], LAUNCH_MPS2)
        trace = out[len(launch):, i] if len(launch) < steps - 10 else out[:, i]
        trace = np.concatenate([launch, trace])
        if trace[-1] > 0.0:
            trace = np.concatenate([trace, stop_ramp(float(trace[-1]))])
        routes.append(Route(f"{source.name}_synth{seed}_{i}", trace))
    return routes


def cycle_stats(route: Route) -> dict[str, float]:
    """Summary statistics used to compare a synthesised cycle with its source (1 Hz samples)."""
    v = route.speed_mps
    a = np.diff(v)
    moving = v >= STANDSTILL_MPS
    dist_km = route.distance_m / 1000.0
    stops = int(np.sum(moving[:-1] & ~moving[1:]))
    return {
        "duration_s": route.duration_s,
        "distance_km": dist_km,
        "mean_speed_mps": float(v.mean()),
        "mean_moving_speed_mps": float(v[moving].mean()) if moving.any() else 0.0,
        "max_speed_mps": float(v.max()),
        "idle_share": float(1.0 - moving.mean()),
        "stops_per_km": stops / dist_km if dist_km > 0 else 0.0,
        "accel_std_mps2": float(a.std()),
        "accel_pos_mean_mps2": float(a[a > 0.01].mean()) if (a > 0.01).any() else 0.0,
        "accel_neg_mean_mps2": float(a[a < -0.01].mean()) if (a < -0.01).any() else 0.0,
        "accel_p05_mps2": float(np.percentile(a, 5)),
        "accel_p95_mps2": float(np.percentile(a, 95)),
        # relative positive acceleration: sum(v * a+) dt / distance [m/s^2]
        "rpa_mps2": float(np.sum(v[:-1] * np.maximum(a, 0.0)) / route.distance_m) if route.distance_m > 0 else 0.0,
    }
