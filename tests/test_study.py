"""The study driver (fleet_ray/study.py): which runs, resumability, and one real run end to end."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from fleet_ray.study import SCALES, StudyRun, collect, is_done, main, run_study, study_runs
from fleet_ray.validation import ConfigError


def test_the_study_has_every_run_the_claims_need_once():
    scale = SCALES["study"]
    runs = study_runs(scale)
    names = [r.name for r in runs]
    assert len(names) == len(set(names))
    per_seed = 2 * 4 + (2 * len(scale.s2_sizes) + 1) + 3 + 4  # S1: 2 scenarios x 4 schemes; S2; S3; 4 ablations
    assert len(runs) == 3 * per_seed
    s2 = [r for r in runs if r.part == "s2" and r.seed == 0]
    assert {(r.scheme, r.fleet_size) for r in s2} == (
        {(s, n) for s in ("individual", "shared") for n in scale.s2_sizes}
        | {("modified_impala", max(scale.s2_sizes))})
    assert all(r.routes == scale.routes[{"ablation": "s2"}.get(r.part, r.part)] >= 30 for r in runs)
    # every part drives the scale's 1,250 s routes, the ablations as the S2 runs they are compared with
    for part in ("s1", "s2", "s3", "ablation"):
        o = next(r for r in runs if r.part == part).overrides(scale)
        assert "scenario.route_length_s=1250" in o and "preset=quick" in o, part
    assert [r.part for r in study_runs(scale, ["s3"], [4])] == ["s3"] * 3
    ablation = [r for r in runs if r.part == "ablation" and r.seed == 0]
    assert [r.name for r in ablation] == ["s2_suburban/shared-eps_g0_n5_s0", "s2_suburban/shared-zeta1_n5_s0",
                                          "s2_suburban/shared-anchor0_n5_s0", "s2_suburban/individual-anchor0_n5_s0"]
    assert "variant=zeta1" in ablation[1].overrides(scale) and "sharing.advantage_weighting=false" in ablation[1].overrides(scale)
    # the paper-faithful pair: the anchor trust region off for both schemes
    for r in ablation[2:]:
        assert {"agent.anchor_kl_continuous=0", "agent.anchor_kl_discrete=0", "variant=anchor0"} <= set(r.overrides(scale))


def test_unknown_parts_and_bad_flags_are_refused(capsys):
    with pytest.raises(ConfigError, match="s4"):
        study_runs(SCALES["smoke"], ["s4"])
    assert main(["--parts", "s4", "--dry-run"]) == 2
    assert main(["--jobs", "0", "--dry-run"]) == 2
    assert main(["--seeds", "1", "1", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "jobs=0" in err and "seeds=[1, 1]" in err


def test_collect_refuses_an_interrupted_run_and_leaves_nothing(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    pd.DataFrame({"a": [1]}).to_parquet(run_dir / "metrics.parquet")
    (run_dir / "summary.json").write_text(json.dumps({"interrupted": True}))
    with pytest.raises(ConfigError, match="finished run"):
        collect(run_dir, tmp_path / "results" / "x")
    assert not (tmp_path / "results" / "x").exists()
    (run_dir / "summary.json").write_text(json.dumps({"interrupted": False}))
    collect(run_dir, tmp_path / "results" / "x")
    assert sorted(p.name for p in (tmp_path / "results" / "x").iterdir()) == ["metrics.parquet", "summary.json"]


def test_one_real_run_is_collected_and_skipped_when_run_again(tmp_path, bc_cache):
    scale = SCALES["smoke"]
    runs = [StudyRun("s2", "s2_suburban", "individual", 1, 0, 1, extra=(f"bc_cache_dir={bc_cache}",), variant="abl")]
    logs: list[str] = []
    assert run_study(runs, scale, "smoke", tmp_path / "outputs", tmp_path / "results", ray_mode="serial",
                     log=logs.append) == 0
    res = tmp_path / "results" / "smoke" / runs[0].name
    assert is_done(runs[0], tmp_path / "results" / "smoke")
    m = pd.read_parquet(res / "metrics.parquet")
    assert len(m) == 1 and m["scheme"].iloc[0] == "individual" and m["variant"].iloc[0] == "abl"
    assert res.name == "individual-abl_n1_s0"
    summary = json.loads((res / "summary.json").read_text())
    assert not summary["interrupted"] and set(summary["shipped"]) >= {"reward_per_step", "mpg"}
    assert (res / ".hydra" / "overrides.yaml").is_file()
    assert any("done in" in line for line in logs)
    logs.clear()
    assert run_study(runs, scale, "smoke", tmp_path / "outputs", tmp_path / "results", ray_mode="serial",
                     log=logs.append) == 0
    assert "1 done, 0 to run" in logs[0] and len(logs) == 1


def test_a_failing_run_stops_the_study_with_its_status(tmp_path, bc_cache):
    bad = StudyRun("s2", "s2_suburban", "individual", 1, 0, 1, extra=("agent.actor_lr=-1",))
    logs: list[str] = []
    assert run_study([bad, bad], SCALES["smoke"], "smoke", tmp_path / "o", tmp_path / "r", ray_mode="serial",
                     log=logs.append) == 2
    assert sum("start" in line for line in logs) == 1 and any("failed (exit 2)" in line for line in logs)
    assert not (tmp_path / "r").exists()


def test_study_script_dry_run_lists_the_runs(tmp_path):
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run(["bash", str(repo / "launch" / "study.sh"), "--scale", "smoke", "--parts", "s3",
                           "--seeds", "0", "--dry-run", "--results", str(tmp_path)],
                          capture_output=True, text=True, timeout=120, env={"PATH": str(Path(sys.executable).parent)
                                                                             + ":/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    assert "3 runs, 0 done, 3 to run" in proc.stdout
    assert "s3_adaptation/shared_n3_s0" in proc.stdout


def test_the_cost_table_takes_a_parts_cost_from_its_finished_runs(tmp_path):
    """A part with a finished run is costed at its measured CPU s per vehicle-route (busy_cpu_s over
    rows of its summary.json); a part without one keeps the scale's estimate."""
    scale = SCALES["study"]
    runs = study_runs(scale, ["s2", "s1"], [0])
    done = next(r for r in runs if r.part == "s2" and r.fleet_size == 5)
    res = tmp_path / "results" / "study" / done.name
    res.mkdir(parents=True)
    (res / "summary.json").write_text(json.dumps({"interrupted": False, "busy_cpu_s": 1500.0, "rows": 150}))
    lines: list[str] = []
    assert run_study(runs, scale, "study", tmp_path / "out", tmp_path / "results", dry_run=True, log=lines.append) == 0
    table = {line.split()[0]: line for line in lines if line.split() and line.split()[0] in ("s1", "s2")}
    assert table["s2"].split()[-2:] == [f"{sum(r.fleet_size * r.routes for r in runs if r.part == 's2' and r is not done) * 10.0 / 3600:.2f}", "measured"]
    assert table["s2"].split()[4] == "10.00"  # 1,500 CPU s over 150 vehicle-routes
    assert table["s1"].split()[-1] == "estimated"
    assert any("1 done" in line for line in lines)
