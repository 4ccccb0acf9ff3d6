"""Bytes and seconds a vehicle's checkpoint costs per route, with its replay buffer (JSON).

A vehicle checkpoints after every route (`fleet.checkpoint_every`). Its replay buffer is the bulk of
it: the starting point's clone rollouts plus everything driven since. The checkpoint writes the
buffer as segments, only the transitions added since the previous checkpoint
(`fleet_ray.fleet.checkpoint`); the reference column writes the whole buffer state every route in one
file, as checkpoints did before (`torch.save` of `ReplayBuffer.state_dict()`, atomically). Same
buffer, same disk, one after the other per route; then the newest checkpoint is loaded back and
compared with the buffer.

    python benchmarks/checkpoint_io.py                       # quick preset: 60,000 start, 20 x 2,500
    python benchmarks/checkpoint_io.py --route-steps 10000 --routes 30   # paper-scale routes
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from fleet_ray.agents.replay import ReplayBuffer
from fleet_ray.env import PowertrainEnv
from fleet_ray.fleet.checkpoint import CheckpointDir, save_atomic
from fleet_ray.routes import load_cycle


def _trajectory(rng: np.random.Generator, n: int, d: int) -> dict[str, np.ndarray]:
    obs = rng.normal(size=(n + 1, d)).astype(np.float32)
    return {"obs": obs[:-1], "next_obs": obs[1:], "a_cont": rng.uniform(-1, 1, (n, 1)).astype(np.float32),
            "a_disc": rng.integers(0, 3, n), "reward": rng.normal(-0.3, 0.1, n).astype(np.float32),
            "terminated": np.zeros(n, bool), "truncated": np.zeros(n, bool), "logp": np.full(n, -1.0, np.float32)}


def _dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--start", type=int, default=60_000, help="clone rollouts in the buffer at the start (bc_steps)")
    ap.add_argument("--route-steps", type=int, default=2_500,
                    help="transitions per route (quick preset: 2,500 s at 1 s)")
    ap.add_argument("--routes", type=int, default=20)
    ap.add_argument("--capacity", type=int, default=300_000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    d = PowertrainEnv(load_cycle("truck_regional_delivery_18t")).observation_space.shape[0]
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(d, 1, capacity=args.capacity, seed=0)
    buf.add_batch(_trajectory(rng, args.start, d))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        seg_dir, whole_dir = Path(tmp) / "segments", Path(tmp) / "whole"
        whole_dir.mkdir()
        ckpt = CheckpointDir(seg_dir)
        for r in range(1, args.routes + 1):
            buf.add_batch(_trajectory(rng, args.route_steps, d))
            state = {"routes_done": r, "buffer": buf.state_dict()}
            t0 = time.perf_counter()
            path = ckpt.save(r, state)
            t_seg = time.perf_counter() - t0
            new_files = [p for p in seg_dir.iterdir() if p.name.endswith(f"_{r:06d}.pt")] + [path]
            seg_bytes = sum(p.stat().st_size for p in new_files)
            t0 = time.perf_counter()
            save_atomic(state, whole_dir / "ckpt.pt")
            t_whole = time.perf_counter() - t0
            rows.append({"route": r, "transitions": buf.size, "segments_bytes_written": seg_bytes,
                         "segments_s": round(t_seg, 4), "whole_bytes_written": (whole_dir / "ckpt.pt").stat().st_size,
                         "whole_s": round(t_whole, 4), "segments_dir_bytes": _dir_bytes(seg_dir)})
        t0 = time.perf_counter()
        _, loaded = CheckpointDir(seg_dir).load_latest()
        t_load = time.perf_counter() - t0
        ref = buf.state_dict()
        got = loaded["buffer"]
        same = all(torch.equal(got[k], v) if isinstance(v, torch.Tensor) else got[k] == v for k, v in ref.items())
    seg_total = sum(r["segments_bytes_written"] for r in rows)
    whole_total = sum(r["whole_bytes_written"] for r in rows)
    print(json.dumps({
        "benchmark": "checkpoint_io", "start_transitions": args.start, "route_steps": args.route_steps,
        "routes": args.routes, "capacity": args.capacity, "obs_dim": d,
        "bytes_written_total": {"segments": seg_total, "whole_buffer": whole_total,
                                "ratio_segments_over_whole": round(seg_total / whole_total, 4)},
        "save_s_median": {"segments": statistics.median(r["segments_s"] for r in rows),
                          "whole_buffer": statistics.median(r["whole_s"] for r in rows)},
        "save_s_total": {"segments": round(sum(r["segments_s"] for r in rows), 3),
                         "whole_buffer": round(sum(r["whole_s"] for r in rows), 3)},
        "load_latest_s": round(t_load, 3), "loaded_equals_buffer": bool(same),
        "on_disk_at_end_bytes": rows[-1]["segments_dir_bytes"],
        "per_route": rows,
    }))


if __name__ == "__main__":
    main()
