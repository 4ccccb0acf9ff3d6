"""The stopwatch of the learners' phase timings (timings.parquet, the benchmarks)."""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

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


def matmul_peak_gflops(dtypes: tuple[str, ...] = ("float32", "bfloat16"), n: int = 4096, repeats: int = 5,
                       device: str = "cpu") -> dict[str, float]:
    """This machine's matrix-multiply throughput now (GFLOP/s per dtype; median of `repeats` n x n
    products at the current torch thread count): the yardstick every compute benchmark prints beside
    its own throughput, measured in the same run, since absolute speeds move between machines."""
    dev, out = torch.device(device), {}
    for name in dtypes:
        a = torch.randn(n, n, device=dev).to(getattr(torch, name))
        b = torch.randn(n, n, device=dev).to(getattr(torch, name))
        for _ in range(2):
            a @ b
        times = []
        for _ in range(repeats):
            t0 = device_now(dev)
            a @ b
            times.append(device_now(dev) - t0)
        out[name] = round(2 * n ** 3 / sorted(times)[repeats // 2] / 1e9, 1)
    return out


def machine() -> dict[str, object]:
    """What a timing was measured on: the CPU's model name (Linux /proc/cpuinfo, else platform), its
    logical CPUs, whether it multiplies bf16 natively (dtype "auto" picks bf16 only there), and the GPU."""
    from fleet_ray.agents.networks import native_bf16

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu_model": model, "logical_cpus": os.cpu_count(), "native_bf16_cpu": native_bf16(torch.device("cpu")),
            "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
