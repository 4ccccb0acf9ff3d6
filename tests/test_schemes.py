"""The schemes' one home (fleet_ray/schemes.py): what each says, and that nothing else decides by name."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from fleet_ray.config import SCHEMES
from fleet_ray.schemes import SCHEME_TABLE, scheme
from fleet_ray.validation import ConfigError

PACKAGE = Path(__file__).resolve().parent.parent / "fleet_ray"
CONF = PACKAGE.parent / "conf"


def test_the_table_is_the_paper_schemes():
    ind, sh, im, mi = (scheme(n) for n in ("individual", "shared", "impala", "modified_impala"))
    assert not ind.has_coordinator and not ind.reads_published and ind.learns_locally
    assert sh.regularised_by_group and sh.sends_contribution and not sh.sends_experience
    assert sh.published_name == "group" and im.published_name == mi.published_name == "central"
    assert not im.learns_locally and im.evaluates_central and im.takes_central_at_route_start
    assert mi.learns_locally and mi.takes_central_at_route_start and not mi.evaluates_central
    assert im.sends_experience and mi.sends_experience
    sub = scheme("subgroup")  # the shared scheme with K group policies
    assert sub.regularised_by_group and sub.sends_contribution and sub.published_name == "group"
    with pytest.raises(ConfigError, match=r"algo='ppo': expected one of \['individual', 'shared', 'subgroup', 'impala'"):
        scheme("ppo")


def test_every_scheme_has_its_config_and_the_config_lists_them():
    assert SCHEMES == tuple(SCHEME_TABLE)
    assert sorted(p.stem for p in (CONF / "algo").glob("*.yaml")) == sorted(SCHEMES)


# The paper's experiment design names schemes as data (which runs the study makes, which schemes
# a claim of Section 5 compares); no fleet code path asks these modules anything.
EXPERIMENT_MODULES = {"study.py", "report/claims.py"}


def test_no_module_outside_the_table_decides_by_scheme_name():
    """Adding a scheme is a row in fleet_ray/schemes.py and a conf/algo/<name>.yaml: no other module
    compares cfg.algo (or a scheme) with a scheme's name."""
    names = "|".join(SCHEMES)
    pattern = re.compile(rf"""(==|!=|\bin)\s*\(?\s*["']({names})["']|["']({names})["']\s*(==|!=)""")
    offenders = [f"{p.relative_to(PACKAGE)}:{i}: {line.strip()}"
                 for p in PACKAGE.rglob("*.py")
                 if p.name != "schemes.py" and p.relative_to(PACKAGE).as_posix() not in EXPERIMENT_MODULES
                 for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert offenders == []
