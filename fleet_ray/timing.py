"""The stopwatch of the learners' phase timings (timings.parquet, the benchmarks)."""
from __future__ import annotations

import time

import torch


def device_now(device: torch.device) -> float:
    """perf_counter once the device's queued work is done (CUDA runs asynchronously)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter()


def lap(times: dict[str, float], key: str, since: float, device: torch.device) -> float:
    """Add the time since `since` to times[key]; returns now, the start of the next phase."""
    now = device_now(device)
    times[key] = times.get(key, 0.0) + now - since
    return now
