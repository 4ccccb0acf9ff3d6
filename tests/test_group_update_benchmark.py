"""benchmarks/group_update.py end to end at a tiny size: both contribution protocols side by side, the
figures the docs quote, and the machine they were measured on."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_group_update_benchmark_times_both_protocols_and_names_the_machine():
    args = ["--agents", "1", "2", "--states", "64", "--iterations", "3", "--hidden", "16", "16", "--samples", "2",
            "--minibatch", "64", "--compare-agents", "0", "--impala-batch-size", "32", "--impala-batches", "1",
            "--impala-repeats", "1", "--repeats", "1", "--peak-n", "0", "--elu", "eager"]
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "group_update.py"), *args],
                         capture_output=True, text=True, timeout=600, check=True)
    d = json.loads(out.stdout)
    assert set(d["contributions"]) == {"networks", "values"}
    for protocol, figures in d["contributions"].items():
        assert set(figures["per_agents"]) == {"1", "2"}, protocol
        assert figures["per_agents"]["2"]["t_total_s"] > 0
        assert figures["ratio_t2_over_t1"] > 0
        assert "ratio_group_n10_over_impala" not in figures  # only where N = 10 is timed
    # a values contribution is smaller than a networks one, and the vehicle's pass is timed
    assert d["contributions"]["values"]["bytes_per_contribution"] < d["contributions"]["networks"]["bytes_per_contribution"]
    assert d["contributions"]["values"]["vehicle_value_pass_s"]["median"] > 0
    assert d["impala_central_update"]["t_total_s"] > 0
    assert d["machine"]["cpu_model"] and d["machine"]["logical_cpus"] >= 1
    assert isinstance(d["machine"]["native_bf16_cpu"], bool)
