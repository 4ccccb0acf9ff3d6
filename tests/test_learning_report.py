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



def judged(rep, shares: list[float], spread: float, scheme: str, seed: int) -> dict:
    """What verdicts() gives shared_against_individual: the scheme, the seed and the lasting check."""
    return {"scheme": scheme, "seed": seed, "lasting": rep.lasting(run(shares, spread=spread), REF)}


def test_shared_against_individual_pairs_seeds_and_holds_only_if_every_seed_does():
    rep = report()
    out = [judged(rep, [0.7] * 40, 0.002, "shared", 0), judged(rep, [0.6] * 40, 0.005, "individual", 0),
           judged(rep, [0.7] * 40, 0.003, "shared", 1), judged(rep, [0.6] * 40, 0.005, "individual", 1),
           judged(rep, [0.7] * 40, 0.001, "shared", 2)]  # seed 2 has no individual run: not paired
    vs = rep.shared_against_individual(out)
    assert vs["seeds"] == [0, 1]
    assert [s["spread_ratio"] for s in vs["per_seed"]] == pytest.approx([0.4, 0.6])
    assert vs["fleet_mean_gain"]["min"] == pytest.approx(0.002) and not vs["holds"]  # seed 1's ratio 0.6 > 0.5
    out[2] = judged(rep, [0.7] * 40, 0.0025, "shared", 1)
    assert rep.shared_against_individual(out)["holds"]
    assert rep.shared_against_individual(out[:1])["seeds"] == []
    short = judged(rep, [0.7] * 20, 0.001, "shared", 0)  # no routes from 30 on: nothing to compare
    assert rep.shared_against_individual([short, out[1]])["seeds"] == []
    twice = rep.shared_against_individual(out + [judged(rep, [0.7] * 40, 0.002, "shared", 0)])
    assert twice["seeds"] == [] and "shared seed 0 twice" in twice["error"]
