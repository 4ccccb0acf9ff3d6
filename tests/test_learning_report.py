"""benchmarks/learning_report.py's lasting check on hand-made runs."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REF = {"shipped": {"reward_per_step": -0.30}, "tuned": {"reward_per_step": -0.28}}


def report():
    spec = importlib.util.spec_from_file_location("bench_learning_report", REPO / "benchmarks" / "learning_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run(shares: list[float], spread: float = 0.0) -> dict:
    """A run whose fleet mean closes `shares` (fractions) of the headroom after each route; two vehicles
    `spread` apart around it."""
    routes = [{"reward_per_step": {"mean": -0.30}, "vehicles": [{"reward_per_step": -0.30}] * 2}]
    for f in shares:
        m = -0.30 + 0.02 * f
        routes.append({"reward_per_step": {"mean": m},
                       "vehicles": [{"reward_per_step": m - spread / 2}, {"reward_per_step": m + spread / 2}]})
    return {"routes": routes}


def test_a_run_that_gives_its_peak_back_does_not_keep_it():
    la = report().lasting(run([0.2] * 10 + [0.8] * 10 + [0.5] * 10), REF)
    assert la["blocks"] == pytest.approx([20, 80, 50]) and la["best_block"] == 1
    assert la["fall_after_best"] == pytest.approx(-30) and not la["keeps"]


def test_a_run_that_holds_60_percent_within_10_points_keeps_it_and_its_spread_is_measured_late():
    la = report().lasting(run([0.7] * 10 + [0.75] * 10 + [0.66] * 10 + [0.7] * 10, spread=0.004), REF)
    assert la["keeps"] and la["last_block"] == pytest.approx(70) and la["fall_after_best"] == pytest.approx(-9)
    assert la["spread"] == pytest.approx(0.004)
    assert not report().lasting(run([0.5] * 20), REF)["keeps"]  # level, but below 60 %
    assert report().lasting(run([0.9] * 5), REF) == {"blocks": [], "keeps": False}  # no full block
