"""Markov-chain synthesis of drive cycles statistically similar to a source cycle.

Paper Section 4.3 (after Lee & Filipi's cycle synthesis). The chain's state is (speed bin, bin of
the last 1 s acceleration). At a transition the chain draws, uniformly, a source second in its
current state, so transitions have the source's empirical probabilities; it then replays the
source from that second until the next transition, which comes with probability
1/SEGMENT_MEAN_S each second (geometric segment lengths). The chain's speed is the replayed
source speed plus its offset from it, shrunk by SNAP per second: v' = v_src[j+1] + SNAP*(v - v_src[j]).
Why segments: with a transition every second (SEGMENT_MEAN_S = 1) the speed of a cruise-dominated
cycle random-walks away from its set point into the source's rare transient states; the long-haul
cycle then came out at half its mean speed with eight times its stops. All chains of one call
run side by side (numpy over chains, a Python loop over time): 50 cycles of 3,000 s take ~0.1 s.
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


def _bins(speed: np.ndarray, accel: np.ndarray, n_v: int, a_lo: float, n_a: int) -> tuple[np.ndarray, np.ndarray]:
    vb = np.where(speed < STANDSTILL_MPS, 0, 1 + np.minimum((speed / SPEED_BIN_MPS).astype(np.int64), n_v - 2))
    ab = np.clip(np.rint((accel - a_lo) / ACCEL_BIN_MPS2).astype(np.int64), 0, n_a - 1)
    return vb, ab


def _transition_table(speed: np.ndarray) -> dict:
    """Source seconds grouped by (speed bin, last-acceleration bin) state."""
    accel = np.diff(speed)
    a_lo = float(np.floor(accel.min() / ACCEL_BIN_MPS2) * ACCEL_BIN_MPS2)
    n_a = int(np.rint((accel.max() - a_lo) / ACCEL_BIN_MPS2)) + 1
    n_v = int(speed.max() / SPEED_BIN_MPS) + 2
    # state of second t (1 <= t <= N-2): speed v[t] and the acceleration a[t-1] that led to it
    vb, ab = _bins(speed[1:-1], accel[:-1], n_v, a_lo, n_a)
    state = vb * n_a + ab
    members = np.arange(1, len(speed) - 1)[np.argsort(state, kind="stable")]
    count = np.bincount(state, minlength=n_v * n_a)
    offset = np.concatenate([[0], np.cumsum(count)[:-1]])
    # unseen states borrow the nearest populated state of the same speed bin (else nearest overall)
    populated = np.nonzero(count)[0]
    remap = np.empty(n_v * n_a, dtype=np.int64)
    for k in range(n_v * n_a):
        same_v = populated[populated // n_a == k // n_a]
        pool = same_v if len(same_v) else populated
        remap[k] = pool[np.argmin(np.abs(pool - k))]
    return dict(members=members, count=count[remap], offset=offset[remap], n_v=n_v, n_a=n_a, a_lo=a_lo)


def synthesize_cycles(source: Route, n: int, seed: int, length_s: float | None = None) -> list[Route]:
    """n cycles drawn from the source's speed x acceleration Markov chain, each ending at a stop.

    Each starts at standstill, runs `length_s` seconds (default: the source's duration) and is
    then ramped down to standstill at 1 m/s^2 if it is still moving. Grade is zero: the source's
    grade belongs to its own positions. Deterministic given `seed`.
    """
    require(isinstance(n, (int, np.integer)) and n >= 1, "synthesize_cycles.n", n, "an integer >= 1")
    steps = int(round(length_s)) if length_s is not None else len(source) - 1
    require(steps >= 10, "synthesize_cycles.length_s", length_s, "at least 10 s")
    speed = source.speed_mps
    require(speed.max() > STANDSTILL_MPS, f"synthesize_cycles.source[{source.name}]", "a standstill trace",
            "a cycle that moves")
    tab = _transition_table(speed)
    members, count, offset, n_a = tab["members"], tab["count"], tab["offset"], tab["n_a"]
    n, last, v_max = int(n), len(speed) - 2, float(speed.max())
    rng = np.random.default_rng(seed)
    draw, jump_u = rng.random((steps, n)), rng.random((steps, n))
    v, a_prev, j = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64)
    out = np.empty((steps + 1, n))
    out[0] = v
    for t in range(steps):
        jump = (jump_u[t] < 1.0 / SEGMENT_MEAN_S) | (j >= last) | (t == 0)
        vb, ab = _bins(v, a_prev, tab["n_v"], tab["a_lo"], n_a)
        k = vb * n_a + ab
        j = np.where(jump, members[offset[k] + (draw[t] * count[k]).astype(np.int64)], j)
        v_new = np.clip(speed[j + 1] + SNAP * (v - speed[j]), 0.0, v_max)
        a_prev, v, j = v_new - v, v_new, j + 1
        out[t + 1] = v
    routes = []
    for i in range(n):
        trace = out[:, i]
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
