"""docs/usage.md and `fleet-ray-train --help` say what conf/ and results/ hold (issue 31, item 10):
every config group and option in the groups table, preset_scenario marked internal and left out of
--help's group list, and results/ described as the study's kept tables it is."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import fleet_ray.train as train

REPO = Path(train.CONF_DIR).parent
CONF = Path(train.CONF_DIR)
USAGE = (REPO / "docs" / "usage.md").read_text()


def _groups() -> dict[str, list[str]]:
    return {d.name: sorted(f.stem for f in d.glob("*.yaml")) for d in sorted(CONF.iterdir())
            if d.is_dir() and any(d.glob("*.yaml"))}


def _groups_table() -> dict[str, str]:
    """group -> its row of usage.md's table of config groups (| group | options | sets |)."""
    start = USAGE.index("| group | options | sets |")
    rows = {}
    for line in USAGE[start:].splitlines()[2:]:
        if not line.startswith("|"):
            break
        name = re.match(r"\| `([^`]+)` \|", line)
        rows[name.group(1)] = line
    return rows


def test_the_groups_table_has_every_group_and_option_of_conf():
    table = _groups_table()
    assert set(table) == set(_groups()), (sorted(table), sorted(_groups()))
    for group, options in _groups().items():
        if group in train.INTERNAL_GROUPS:
            assert "internal" in table[group]
            continue
        cell = table[group].split(" | ")[1]
        missing = [o for o in options if f"`{o}`" not in cell]
        assert not missing, f"usage.md's row for {group} lacks {missing}"


def test_help_lists_the_groups_a_user_picks_and_says_preset_scenario_is_internal(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fleet_ray.train", "--help"], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path, env=dict(os.environ, HYDRA_FULL_ERROR="0"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    groups_part = proc.stdout.split("== Configuration groups ==")[1].split("== Config ==")[0]
    listed = dict(line.split(": ", 1) for line in groups_part.splitlines() if re.match(r"^\w+: ", line))
    expected = {g: ", ".join(o) for g, o in _groups().items() if g not in train.INTERNAL_GROUPS}
    assert listed == expected
    assert "preset_scenario" not in listed and "subgroup" in listed["algo"] and "files" in listed["scenario"]
    assert "preset_scenario (conf/preset_scenario/) is internal" in groups_part
    assert proc.stdout.startswith("fleet-ray-train: ")
    # the same list without Hydra set up (the resolver's fallback reads conf/)
    assert train.help_groups().splitlines() == [f"{g}: {o}" for g, o in sorted(expected.items())]


def test_usage_says_what_results_holds_and_it_holds_that():
    from fleet_ray.study import RESULT_FILES, SCALES

    text = " ".join(USAGE.split())
    assert "results/<scale>/<same path>/" in text and "kept in the repository" in text
    for name in RESULT_FILES:
        assert f"`{name}`" in text, name
    results = REPO / "results"
    if not results.is_dir():  # a wheel or a checkout before the study: nothing more to check
        return
    assert "`results/study/`" in text
    for scale in (p for p in results.iterdir() if p.is_dir()):
        assert scale.name in SCALES, scale
        for summary in scale.rglob("summary.json"):
            run = summary.parent
            held = sorted(p.relative_to(run).as_posix() for p in run.rglob("*") if p.is_file())
            assert held == sorted(RESULT_FILES), (run, held)
            assert run.parent.parent == scale  # results/<scale>/<scenario>/<run>/
