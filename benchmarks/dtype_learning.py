"""Does the bf16 sample pass change learning? The gymnasium learning tests (tests/test_learner_learning.py:
Pendulum-v1, continuous; CartPole-v1, discrete) with agent.sample_eval_dtype float32 and bfloat16, same
seeds. Prints one JSON object: greedy return before and after training per (task, dtype, seed).

    python benchmarks/dtype_learning.py [--seeds 0 1 2]
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import time
from pathlib import Path

import torch

TASKS = {  # the tests' budgets and their pass thresholds on the end return
    "Pendulum-v1": (dict(steps=5000, every=100), -800.0),
    "CartPole-v1": (dict(steps=3000, every=100, num_batches=40), 75.0),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    path = Path(__file__).resolve().parents[1] / "tests" / "test_learner_learning.py"
    spec = importlib.util.spec_from_file_location("learning_tests", path)
    tests = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tests)
    rows = []
    for task, (kw, threshold) in TASKS.items():
        for seed in a.seeds:
            for dtype in ("float32", "bfloat16"):
                t0 = time.perf_counter()
                start, end = (float(x) for x in tests.train(task, seed=seed, sample_eval_dtype=dtype, **kw))
                rows.append({"task": task, "seed": seed, "dtype": dtype, "start": round(start, 2), "end": round(end, 2),
                             "passes_test_threshold": bool(end > threshold), "wall_s": round(time.perf_counter() - t0, 1)})
    summary = {}
    for task in TASKS:
        for dtype in ("float32", "bfloat16"):
            ends = [r["end"] for r in rows if r["task"] == task and r["dtype"] == dtype]
            summary[f"{task}/{dtype}"] = {"end_mean": round(statistics.mean(ends), 2), "end_min": min(ends),
                                          "end_max": max(ends)}
    print(json.dumps({"benchmark": "dtype_learning", "seeds": a.seeds, "torch_threads": a.threads,
                      "runs": rows, "summary": summary}))


if __name__ == "__main__":
    main()
