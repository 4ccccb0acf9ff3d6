"""The report on synthetic run folders in the documented output schema (docs/outputs.md)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fleet_ray.report.__main__ import main as report_main
from fleet_ray.report.load import REQUIRED_METRIC_COLUMNS, find_run_dirs, load_runs
from fleet_ray.report.stats import (COMPONENTS, bootstrap_ci, claim_verdict, component_shares, learning_curve,
                                    permutation_test, reward_vs_fleet_size, sharing_activity)
from fleet_ray.report.summary import write_report

NAN = float("nan")


def write_synthetic_run(run_dir: Path, scheme: str, fleet_size: int, seed: int, scenario: str = "s2_suburban",
                        num_routes: int = 4, group_updates: int = 3) -> Path:
    """A run folder with metrics.parquet, timings.parquet and summary.json; values depend on the inputs."""
    rng = np.random.default_rng(1000 * fleet_size + seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for r in range(num_routes):
        for v in range(fleet_size):
            rows.append(dict(
                run_id=run_dir.name, scheme=scheme, scenario=scenario, fleet_size=fleet_size, seed=seed, vehicle=v,
                route_idx=r, route_name=f"route_{r}", sim_time_s=1000.0 * (r + 1),
                reward_per_step=-1.0 + 0.1 * r + 0.05 * rng.standard_normal(), mpg=6.0 + 0.2 * r + rng.random(),
                accel_rmse=0.5 - 0.05 * r + 0.1 * rng.random(), shifts_per_km=3.0 + rng.random(), collisions=0,
                fuel_g=1000.0, distance_km=5.0, group_version=r - 1 if scheme != "individual" else -1,
                policy_lag=0, wall_time_s=float(r)))
    pd.DataFrame(rows).to_parquet(run_dir / "metrics.parquet")
    timing = []
    for v in range(fleet_size):
        for i in range(num_routes):
            timing.append(dict(run_id=run_dir.name, kind="learner_update", vehicle=v, index=i, n_agents=1,
                               t_total_s=0.5, t_batch_sampling_s=NAN, t_advantage_weights_s=NAN, t_loss_s=NAN,
                               t_backward_s=NAN, t_optimizer_step_s=NAN, bytes_received=0, bytes_sent=100,
                               wall_clock_s=float(i)))
    kind = {"shared": "group_update", "impala": "central_update", "modified_impala": "central_update"}.get(scheme)
    for i in range(group_updates if kind else 0):
        parts = [0.01 * fleet_size, 0.02 * fleet_size, 0.03 * fleet_size, 0.01, 0.005]
        timing.append(dict(run_id=run_dir.name, kind=kind, vehicle=-1, index=i, n_agents=fleet_size,
                           t_total_s=sum(parts), t_batch_sampling_s=parts[0], t_advantage_weights_s=parts[1],
                           t_loss_s=parts[2], t_backward_s=parts[3], t_optimizer_step_s=parts[4],
                           bytes_received=10_000 * fleet_size, bytes_sent=5_000, wall_clock_s=float(i)))
    pd.DataFrame(timing).to_parquet(run_dir / "timings.parquet")
    (run_dir / "summary.json").write_text(json.dumps({"run_id": run_dir.name, "scheme": scheme, "rows": len(rows)}))
    return run_dir


def _sweep(root: Path) -> Path:
    """A nested multirun-like folder: 2 schemes x fleet sizes 1, 3 x 2 seeds, plus one individual run."""
    for scheme in ("shared", "modified_impala"):
        for n in (1, 3):
            for seed in (0, 1):
                write_synthetic_run(root / "sweep" / f"{scheme}_n{n}_s{seed}", scheme, n, seed)
    write_synthetic_run(root / "single" / "run", "individual", 3, 0)
    return root


def _png_ok(path: Path) -> bool:
    return path.exists() and path.stat().st_size > 1000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_stats_learning_curve_mean_and_band():
    m = pd.DataFrame(dict(scheme=["a"] * 4, route_idx=[0, 0, 1, 1], reward_per_step=[1.0, 3.0, 2.0, 6.0]))
    c = learning_curve(m, "reward_per_step")
    assert c["mean"].tolist() == [2.0, 4.0]
    assert c["min"].tolist() == [1.0, 2.0] and c["max"].tolist() == [3.0, 6.0]


def test_stats_reward_vs_fleet_size_averages_fleet_then_routes_then_runs():
    rows = []
    for run, seed, vals in (("r0", 0, [[-1.0, -3.0], [-2.0, -2.0]]), ("r1", 1, [[-4.0, -4.0], [-4.0, -4.0]])):
        for route, per_vehicle in enumerate(vals):
            for v, x in enumerate(per_vehicle):
                rows.append(dict(run=run, scenario="s", scheme="shared", fleet_size=2, seed=seed, vehicle=v,
                                 route_idx=route, reward_per_step=x))
    out = reward_vs_fleet_size(pd.DataFrame(rows))
    assert len(out) == 1
    assert out["mean"].iloc[0] == pytest.approx(-3.0)  # runs: -2 and -4
    assert out["std"].iloc[0] == pytest.approx(np.std([-2.0, -4.0], ddof=1))
    assert out["n_runs"].iloc[0] == 2


def test_two_folders_of_one_seed_are_one_sample(recwarn):
    rows = []
    for run, seed, x in (("a", 0, -1.0), ("a_copy", 0, -1.0), ("b", 1, -3.0)):
        rows += [dict(run=run, scenario="s", scheme="shared", fleet_size=1, seed=seed, vehicle=0, route_idx=r,
                      reward_per_step=x) for r in range(2)]
    out = reward_vs_fleet_size(pd.DataFrame(rows))
    assert out["n_runs"].iloc[0] == 2 and out["mean"].iloc[0] == pytest.approx(-2.0)  # not (-1 -1 -3) / 3
    assert any("a_copy" in str(w.message) for w in recwarn.list)
    assert out["ci_lo"].iloc[0] <= -2.0 <= out["ci_hi"].iloc[0]


def test_bootstrap_interval_covers_the_true_mean_about_as_often_as_it_says():
    rng = np.random.default_rng(0)
    trials, n = 400, 30
    covered = 0
    for t in range(trials):
        x = rng.exponential(2.0, n)  # skewed, true mean 2
        _, lo, hi = bootstrap_ci(x, 0.95, n_boot=2000, seed=t)
        covered += lo <= 2.0 <= hi
    assert 0.89 <= covered / trials <= 0.99, covered / trials  # percentile bootstrap: slightly under 95 %
    assert bootstrap_ci([3.0]) == (3.0, 3.0, 3.0)
    mean, lo, hi = bootstrap_ci([1.0, 2.0, 3.0])
    assert mean == 2.0 and 1.0 <= lo < 2.0 < hi <= 3.0


def test_permutation_test_rejects_a_planted_difference_and_not_equal_samples():
    rng = np.random.default_rng(1)
    a, b = rng.normal(0.0, 1.0, 12), rng.normal(2.0, 1.0, 12)  # 2 std apart: Monte-Carlo branch (C(24,12) large)
    assert permutation_test(a, b, "less") < 0.001 and permutation_test(a, b) < 0.002
    assert permutation_test(a, b, "greater") > 0.99
    assert permutation_test(a, a) == 1.0  # identical samples: every split is at least as extreme
    # under the null the test rejects at about its level
    rejections = sum(permutation_test(rng.normal(size=8), rng.normal(size=8), n_resamples=2000, seed=k) <= 0.05
                     for k in range(200))
    assert rejections / 200 <= 0.09
    # 3 seeds against 3, exact over the 20 splits: complete separation is p = 1/20 one-sided, 2/20 two-sided
    assert permutation_test([5.0, 6.0, 7.0], [1.0, 2.0, 3.0], "greater") == pytest.approx(1 / 20)
    assert permutation_test([5.0, 6.0, 7.0], [1.0, 2.0, 3.0]) == pytest.approx(2 / 20)
    with pytest.raises(ValueError, match="alternative='bigger'"):
        permutation_test([1.0], [2.0], "bigger")


def test_claim_verdicts_over_three_seeds():
    assert claim_verdict([5.0, 6.0, 7.0], [1.0, 2.0, 3.0], "greater") == ("holds", pytest.approx(0.05))
    assert claim_verdict([1.0, 2.0, 3.0], [5.0, 6.0, 7.0], "greater")[0] == "does not hold"
    assert claim_verdict([1.0, 5.0, 3.0], [2.0, 4.0, 3.5], "greater")[0] == "inconclusive"


def test_sharing_activity_on_hand_made_updates():
    """Four learner updates, one with a group loss (share 1/4, loss 0.02 / 4 over mean |policy loss| 2),
    and two group updates whose advantage weights kept 10 % and 30 % of the pool (median 0.2)."""
    run = dict(run_id="r", scenario="s2_suburban", scheme="shared", fleet_size=2, seed=0)
    rows = [dict(run, kind="learner_update", loss_group=lg, policy_loss=pl, kl_group_c=kc, kl_group_d=kd,
                 zeta_ess_fraction=NAN)
            for lg, pl, kc, kd in ((0.0, -1.0, 0.01, 0.02), (0.02, -3.0, 0.07, 0.04), (0.0, 2.0, 0.03, 0.0),
                                   (0.0, -2.0, 0.02, 0.01))]
    rows += [dict(run, kind="group_update", loss_group=NAN, policy_loss=NAN, kl_group_c=NAN, kl_group_d=NAN,
                  zeta_ess_fraction=e) for e in (0.1, 0.3)]
    a = sharing_activity(pd.DataFrame(rows))
    assert len(a) == 1
    row = a.iloc[0]
    assert row["updates"] == 4 and row["share_active"] == pytest.approx(0.25)
    assert row["loss_group_mean"] == pytest.approx(0.005) and row["loss_group_over_policy_loss"] == pytest.approx(0.0025)
    assert row["kl_group_c_median"] == pytest.approx(0.025) and row["kl_group_d_median"] == pytest.approx(0.015)
    assert row["zeta_ess_median"] == pytest.approx(0.2)
    older = pd.DataFrame(rows).drop(columns="zeta_ess_fraction")  # runs from before the column: NaN, not an error
    assert np.isnan(sharing_activity(older).iloc[0]["zeta_ess_median"])
    assert np.isnan(row["share_steps_active"]) and np.isnan(row["group_pull_median"])  # no such columns here
    newer = pd.DataFrame([dict(r, group_active=a, group_pull=p) for r, (a, p) in zip(
        rows, ((0.0, 0.0), (0.5, 0.2), (0.0, 0.0), (0.25, 0.1), (NAN, NAN), (NAN, NAN)))])
    row = sharing_activity(newer).iloc[0]
    assert row["share_steps_active"] == pytest.approx(0.1875) and row["group_pull_median"] == pytest.approx(0.05)


def test_stats_component_shares_sum_to_100():
    times = pd.DataFrame({c: [1.0, 0.0] for c in COMPONENTS})
    shares = component_shares(times)
    assert shares.iloc[0].sum() == pytest.approx(100.0) and shares.iloc[0]["other"] == pytest.approx(0.0, abs=1e-9)
    assert shares.iloc[1].sum() == 0.0  # all-zero row: no division by zero


def test_component_shares_are_shares_of_the_whole_update_time():
    """Issue 31, item 5: panel (b) says "share of update time"; it left out the agents' targets pass
    (about 29 % of a smoke run's group update), so the five parts it drew summed to 100 % of less."""
    assert "t_agent_targets_s" in COMPONENTS and "t_diagnostics_s" in COMPONENTS
    parts = dict(t_batch_sampling_s=1.0, t_agent_targets_s=2.9, t_advantage_weights_s=0.5, t_loss_s=2.0,
                 t_backward_s=2.0, t_optimizer_step_s=0.5, t_diagnostics_s=0.6)
    shares = component_shares(pd.DataFrame([dict(parts, t_total_mean=10.0)])).iloc[0]
    assert shares["t_agent_targets_s"] == pytest.approx(29.0) and shares["other"] == pytest.approx(5.0)
    assert shares.sum() == pytest.approx(100.0)
    older = pd.DataFrame([dict(t_batch_sampling_s=1.0, t_advantage_weights_s=1.0, t_loss_s=1.0, t_backward_s=1.0,
                               t_optimizer_step_s=1.0, t_total_mean=10.0)])  # a run from before the two columns
    assert component_shares(older).iloc[0]["other"] == pytest.approx(50.0)  # untimed, not spread over the five


def test_timings_of_runs_before_the_agent_targets_column_read_as_nan(tmp_path):
    write_synthetic_run(tmp_path / "old", "shared", 2, 0)  # timings.parquet without t_agent_targets_s
    t = load_runs([tmp_path]).timings
    assert t["t_agent_targets_s"].isna().all() and t["t_diagnostics_s"].isna().all()


def test_find_run_dirs_nested_and_deduplicated(tmp_path):
    root = _sweep(tmp_path)
    dirs = find_run_dirs([root, root / "sweep" / "shared_n1_s0", root / "single" / "run" / "metrics.parquet"])
    assert len(dirs) == 9
    t = load_runs([root])
    assert t.metrics["run"].nunique() == 9
    assert set(t.timings["kind"]) == {"learner_update", "group_update", "central_update"}


def test_report_writes_every_figure_and_summary(tmp_path):
    root = _sweep(tmp_path)
    out = tmp_path / "report"
    files = write_report([root], out)
    pngs = sorted(f.name for f in files if f.suffix == ".png")
    assert pngs == sorted(["learning_curves_s2_suburban_n1.png", "learning_curves_s2_suburban_n3.png",
                           "distributions_s2_suburban_n1.png", "distributions_s2_suburban_n3.png",
                           "reward_vs_fleet_size_s2_suburban.png", "update_cost_s2_suburban.png"])
    assert all(_png_ok(out / p) for p in pngs)
    text = (out / "summary.md").read_text()
    for p in pngs:
        assert f"({p})" in text
    assert "| s2_suburban | shared | 3 |" in text  # reward-vs-size row
    assert "group_update" in text and "central_update" in text


def test_report_skips_update_cost_without_group_updates(tmp_path):
    write_synthetic_run(tmp_path / "ind", "individual", 2, 0, scenario="s1_diverse")
    files = write_report([tmp_path], tmp_path / "out")
    assert not (tmp_path / "out" / "update_cost_s1_diverse.png").exists()
    assert "update_cost_s1_diverse.png` not drawn" in (tmp_path / "out" / "summary.md").read_text()
    assert (tmp_path / "out" / "learning_curves_s1_diverse_n2.png") in files


def test_report_has_the_claims_table_and_the_shipped_reference(tmp_path):
    """Issue 31, item 4: the runs table carries the shipped controller's and the tuned table's rows
    (summary.json "shipped" / "tuned") under each scenario's runs."""
    run = write_synthetic_run(tmp_path / "a", "shared", 2, 0)
    summary = json.loads((run / "summary.json").read_text())
    shipped = {"reward_per_step": -0.286, "mpg": 6.89, "accel_rmse": 0.091, "shifts_per_km": 2.63, "collisions": 0}
    tuned = {"reward_per_step": -0.268, "mpg": 7.53, "accel_rmse": 0.096, "shifts_per_km": 3.17, "collisions": 0}
    (run / "summary.json").write_text(json.dumps(summary | {"shipped": shipped, "tuned": tuned}))
    write_synthetic_run(tmp_path / "b", "individual", 2, 0, scenario="s1_diverse")  # no "shipped": a note
    write_report([tmp_path], tmp_path / "out")
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "## Claims (paper Section 5)" in text and "not run" in text
    runs = text.split("## Runs")[1].split("\n## ")[0].splitlines()
    rows = [r for r in runs if r.startswith("| ") and "run |" not in r]
    assert [r.split(" | ")[0:3] for r in rows] == [["| b", "s1_diverse", "individual"], ["| a", "s2_suburban", "shared"],
                                                   ["| shipped controller", "s2_suburban", "(reference)"],
                                                   ["| tuned table", "s2_suburban", "(reference)"]]
    assert "| (reference) |  |  |  | -0.286 | 6.89 | 0.091 | 2.63 | 0 |" in rows[2]
    assert "| -0.268 | 7.53 | 0.096 | 3.17 | 0 |" in rows[3]
    assert "no shipped-controller reference line for s1_diverse" in text
    claims = pd.read_csv(tmp_path / "out" / "claims.csv")
    assert {"claim", "paper", "ours", "test", "p", "verdict"} <= set(claims.columns)
    loaded = load_runs([tmp_path])
    assert loaded.shipped.set_index("scenario").loc["s2_suburban", "mpg"] == pytest.approx(6.89)
    assert loaded.tuned.set_index("scenario").loc["s2_suburban", "mpg"] == pytest.approx(7.53)


def test_a_variant_is_its_own_scheme_in_the_report(tmp_path):
    write_synthetic_run(tmp_path / "plain", "shared", 2, 0)
    ablation = write_synthetic_run(tmp_path / "abl", "shared", 2, 0)
    m = pd.read_parquet(ablation / "metrics.parquet")
    m.assign(variant="zeta1").to_parquet(ablation / "metrics.parquet")
    t = load_runs([tmp_path])
    assert sorted(t.metrics["scheme"].unique()) == ["shared", "shared/zeta1"]
    assert sorted(t.timings["scheme"].unique()) == ["shared", "shared/zeta1"]
    rvf = reward_vs_fleet_size(t.metrics)  # one sample each: the ablation is not a second seed of shared
    assert list(rvf["n_runs"]) == [1, 1]


def test_cli_report_ok_and_fleet_size_filter(tmp_path, capsys):
    root = _sweep(tmp_path)
    assert report_main([str(root), "--out", str(tmp_path / "o"), "--fleet-size", "3"]) == 0
    assert (tmp_path / "o" / "learning_curves_s2_suburban_n3.png").exists()
    assert not (tmp_path / "o" / "learning_curves_s2_suburban_n1.png").exists()
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("case", ["missing", "empty_dir", "empty_table", "bad_columns"])
def test_cli_report_rejects_unusable_input(tmp_path, capsys, case):
    target = tmp_path / "runs"
    if case != "missing":
        target.mkdir()
    if case == "empty_table":
        pd.DataFrame({c: pd.Series(dtype="float64") for c in REQUIRED_METRIC_COLUMNS}).to_parquet(
            target / "metrics.parquet")
    if case == "bad_columns":
        pd.DataFrame({"x": [1]}).to_parquet(target / "metrics.parquet")
    assert report_main([str(target), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fleet-ray-report: ")
    assert str(target) in err or "metrics.parquet" in err
    assert not (tmp_path / "o").exists()


def test_module_entry_point_exit_code(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fleet_ray.report", str(tmp_path / "nope")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "RUN_DIR=" in proc.stderr and "nope" in proc.stderr
