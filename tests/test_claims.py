"""The claims table on hand-made metrics: planted differences must hold, equal samples must not,
missing runs say so (fleet_ray/report/claims.py)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fleet_ray.report.claims import CLAIMS, claims_table, run_figures


def metrics_rows(scenario: str, scheme: str, fleet_size: int, seed: int, reward, mpg: float = 7.0,
                 spread: float = 0.01, routes: int = 8) -> list[dict]:
    """Evaluation rows of one run: `reward(route)` the fleet mean, vehicles spread evenly over +-spread/2."""
    rows = []
    offsets = np.linspace(-spread / 2, spread / 2, fleet_size) if fleet_size > 1 else np.zeros(1)
    for r in range(routes):
        for v in range(fleet_size):
            rows.append(dict(run=f"{scenario}/{scheme}_n{fleet_size}_s{seed}", scenario=scenario, scheme=scheme,
                             fleet_size=fleet_size, seed=seed, vehicle=v, route_idx=r,
                             reward_per_step=reward(r) + offsets[v], mpg=mpg + 0.01 * v, accel_rmse=0.09 + 0.001 * v,
                             shifts_per_km=3.0))
    return rows


def test_run_figures_on_a_hand_made_curve():
    # fleet mean -0.30, -0.29, -0.28, then -0.27 from route 3 on: stable from route 4 (1-based)
    curve = [-0.30, -0.29, -0.28, -0.27, -0.27, -0.27, -0.27, -0.27]
    m = pd.DataFrame(metrics_rows("s2_suburban", "shared", 3, 0, lambda r: curve[r], spread=0.02))
    f = run_figures(m).iloc[0]
    assert f["first_reward"] == pytest.approx(-0.30)
    assert f["last_reward"] == pytest.approx(-0.27)
    assert f["mean_reward"] == pytest.approx(np.mean(curve))
    assert f["spread"] == pytest.approx(0.02)
    assert f["stable_route"] == 4
    assert f["routes"] == 8


def _s2(mpg_shared: list[float], mpg_individual: list[float]) -> pd.DataFrame:
    rows = []
    for seed, (a, b) in enumerate(zip(mpg_shared, mpg_individual)):
        rows += metrics_rows("s2_suburban", "shared", 5, seed, lambda r: -0.28, mpg=a)
        rows += metrics_rows("s2_suburban", "individual", 5, seed, lambda r: -0.28, mpg=b)
    return pd.DataFrame(rows)


def _verdict(table: pd.DataFrame, text_start: str) -> pd.Series:
    row = table[table["claim"].str.startswith(text_start)]
    assert len(row) == 1, text_start
    return row.iloc[0]


def test_a_planted_mpg_gain_holds_and_equal_samples_do_not():
    planted = claims_table(_s2([7.6, 7.7, 7.65], [7.0, 7.1, 7.05]))
    row = _verdict(planted, "largest N: shared learning gives more MPG")
    assert row["verdict"] == "holds" and row["p"] == pytest.approx(0.05)
    equal = claims_table(_s2([7.0, 7.1, 7.05], [7.05, 7.0, 7.1]))
    assert _verdict(equal, "largest N: shared learning gives more MPG")["verdict"] == "inconclusive"
    reverse = claims_table(_s2([7.0, 7.1, 7.05], [7.6, 7.7, 7.65]))
    assert _verdict(reverse, "largest N: shared learning gives more MPG")["verdict"] == "does not hold"


def test_missing_runs_say_not_run_and_every_claim_has_a_row():
    table = claims_table(_s2([7.6, 7.7, 7.65], [7.0, 7.1, 7.05]))
    assert len(table) == len(CLAIMS)
    assert set(table["scenario"]) == {"I", "II", "III", "II (ablation)"}
    assert (table[table["scenario"] == "III"]["verdict"] == "not run").all()
    # one fleet size only: the gap cannot grow; sizes 5, 7, 10 absent: the level-off is not tested
    assert _verdict(table, "the gap in mean reward/step")["verdict"] == "not run"
    assert _verdict(table, "the spread of shared learning levels off")["verdict"] == "not tested"


def test_gap_that_grows_with_fleet_size_holds():
    rows = []
    for seed in range(3):
        for n, gap in ((1, 0.0), (10, 0.01)):
            rows += metrics_rows("s2_suburban", "shared", n, seed, lambda r, g=gap, s=seed: -0.28 + g + 0.001 * s)
            rows += metrics_rows("s2_suburban", "individual", n, seed, lambda r, s=seed: -0.28 + 0.001 * s)
    row = _verdict(claims_table(pd.DataFrame(rows)), "the gap in mean reward/step")
    assert row["verdict"] == "holds", row.to_dict()


def test_a_repeated_seed_counts_once():
    rows = _s2([7.6, 7.7, 7.65], [7.0, 7.1, 7.05]).to_dict("records")
    copy = [dict(r, run=r["run"] + "_copy") for r in rows if r["seed"] == 0]
    with pytest.warns(UserWarning, match="one sample per seed"):
        figures = run_figures(pd.DataFrame(rows + copy))
    assert len(figures) == 6


def test_the_ablation_rows_compare_the_variant_with_the_plain_scheme_at_five_vehicles():
    rows = []
    for seed in range(3):
        rows += metrics_rows("s2_suburban", "shared/eps_g0", 5, seed, lambda r: -0.28, spread=0.002)
        rows += metrics_rows("s2_suburban", "shared", 5, seed, lambda r: -0.28, spread=0.010 + 0.001 * seed)
        rows += metrics_rows("s2_suburban", "shared", 10, seed, lambda r: -0.28, spread=0.05)  # another size: ignored
    row = _verdict(claims_table(pd.DataFrame(rows)), "N = 5: the group KL without a free band")
    assert row["verdict"] == "holds" and "shared/eps_g0" in row["ours"]


def test_the_paper_faithful_rows_compare_shared_with_individual_both_without_the_anchor():
    rows = []
    for seed in range(3):
        rows += metrics_rows("s2_suburban", "shared/anchor0", 5, seed, lambda r, s=seed: -0.30 + 0.001 * s, spread=0.004)
        rows += metrics_rows("s2_suburban", "individual/anchor0", 5, seed, lambda r, s=seed: -0.40 + 0.001 * s,
                             spread=0.08 + 0.01 * seed)
        rows += metrics_rows("s2_suburban", "individual", 5, seed, lambda r: -0.20, spread=0.001)  # the anchored runs: not these rows'
    table = claims_table(pd.DataFrame(rows))
    spread = _verdict(table, "N = 5, anchor off: shared learning cuts the spread")
    mean = _verdict(table, "N = 5, anchor off: shared learning ends above")
    assert spread["verdict"] == "holds" and "individual/anchor0" in spread["ours"]
    assert mean["verdict"] == "holds"
