"""Where the code and the configs come from when two copies of fleet_ray are reachable (issue 31, item 2).

The cluster case: the Docker image has fleet_ray installed (a wheel: `site-packages/fleet_ray/` with
the configs inside as `fleet_ray/conf/`), and `ray job submit --working-dir .` uploads a checkout
(`fleet_ray/` and `conf/` side by side) that the job's driver runs from. Both copies are built
here by copying the repository's files into the two layouts; the working dir's conf/ is edited.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import fleet_ray
import fleet_ray.train as train

REPO = Path(train.__file__).resolve().parent.parent
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc")
SHOW = ("import fleet_ray, fleet_ray.train as t; "
        "print('code', fleet_ray.__file__); print('conf', t.CONF_DIR)")


def _two_copies(tmp_path: Path) -> tuple[Path, Path]:
    """(site, work): an installed copy (wheel layout) and a working dir (checkout layout) whose
    conf/config.yaml says seed 7 where the installed one says seed 0."""
    site, work = tmp_path / "site", tmp_path / "work"
    shutil.copytree(REPO / "fleet_ray", site / "fleet_ray", ignore=IGNORE)
    shutil.copytree(REPO / "conf", site / "fleet_ray" / "conf", ignore=IGNORE)
    shutil.copytree(REPO / "fleet_ray", work / "fleet_ray", ignore=IGNORE)
    shutil.copytree(REPO / "conf", work / "conf", ignore=IGNORE)
    config = work / "conf" / "config.yaml"
    text = config.read_text()
    assert "\nseed: 0\n" in text
    config.write_text(text.replace("\nseed: 0\n", "\nseed: 7\n"))
    return site, work


def _python(args: list[str], cwd: Path, site: Path) -> subprocess.CompletedProcess:
    """Python as a job's driver runs it: the working dir first on sys.path, the installed copy after."""
    env = dict(os.environ, PYTHONPATH=str(site), HYDRA_FULL_ERROR="0")
    proc = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_fleet_ray_is_a_regular_package():
    assert fleet_ray.__file__ is not None and Path(fleet_ray.__file__).name == "__init__.py"


def test_the_working_dirs_configs_win_over_an_installed_copys(tmp_path):
    site, work = _two_copies(tmp_path)
    shown = _python(["-c", SHOW], work, site).stdout
    assert f"code {work / 'fleet_ray' / '__init__.py'}" in shown
    assert f"conf {work / 'conf'}" in shown
    composed = _python(["-m", "fleet_ray.train", "--cfg", "job", "preset=smoke"], work, site).stdout
    assert "\nseed: 7\n" in composed  # the edited conf/ of the working dir, not the image's


def test_the_installed_copy_alone_uses_its_own_packaged_configs(tmp_path):
    site, _ = _two_copies(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shown = _python(["-c", SHOW], elsewhere, site).stdout
    assert f"conf {site / 'fleet_ray' / 'conf'}" in shown
    assert "\nseed: 0\n" in _python(["-m", "fleet_ray.train", "--cfg", "job"], elsewhere, site).stdout


def test_a_package_without_configs_is_refused_naming_both_places(tmp_path):
    bare = tmp_path / "fleet_ray"
    bare.mkdir()
    with pytest.raises(RuntimeError) as exc:
        train.config_dir(bare)
    assert str(bare / "conf") in str(exc.value) and str(tmp_path / "conf") in str(exc.value)
