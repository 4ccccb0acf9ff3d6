"""The entry point: `fleet-ray-train [overrides]` / `python -m fleet_ray.train [overrides]`.

Hydra composes `conf/config.yaml` against the typed schema `RunConfig` (registered in the
ConfigStore, so a misspelt key or a wrong type fails at start-up naming the key); the
DictConfig becomes a RunConfig here, at the top, and only typed objects go further down.
The run folder is Hydra's output folder (one per job under multirun).

    fleet-ray-train                                   # short shared-learning run, local Ray
    fleet-ray-train preset=smoke scenario=s3_adaptation
    fleet-ray-train -m fleet.size=1,2,5,10 algo=individual,shared seed=0,1,2
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from fleet_ray.config import RunConfig
from fleet_ray.validation import ConfigError

PACKAGE_DIR = Path(__file__).resolve().parent


def config_dir(package_dir: Path = PACKAGE_DIR) -> Path:
    """The Hydra configs of the tree this code was imported from: `fleet_ray/conf/` inside an
    installed package (a wheel puts the repository's conf/ there, pyproject.toml), else `conf/`
    beside the package (a checkout, an editable install, a `ray job submit --working-dir` upload).
    Never looked up by import: another copy of fleet_ray on sys.path cannot lend its configs."""
    for candidate in (package_dir / "conf", package_dir.parent / "conf"):
        if (candidate / "config.yaml").is_file():
            return candidate
    raise RuntimeError(f"fleet_ray at {package_dir}: no Hydra configs found; expected {package_dir / 'conf'} "
                       f"(an installed wheel) or {package_dir.parent / 'conf'} (a checkout) with a config.yaml")


CONF_DIR = str(config_dir())
SCHEMA_NAME = "run_schema"

ConfigStore.instance().store(name=SCHEMA_NAME, node=RunConfig)


def to_run_config(cfg: DictConfig) -> RunConfig:
    """The composed DictConfig as typed dataclasses; their __post_init__ validate every value."""
    run_cfg = OmegaConf.to_object(cfg)  # ConfigError from a __post_init__ propagates as is
    if not isinstance(run_cfg, RunConfig):
        raise ConfigError(f"config={type(run_cfg).__name__}: expected a RunConfig (is `{SCHEMA_NAME}` in the "
                          "defaults list?)")
    return run_cfg


def _fleet_run() -> Any:
    """The fleet runner, imported only once the config is valid (torch and Ray are slow to import)."""
    from fleet_ray.fleet.run import run

    return run


@hydra.main(config_path=CONF_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    """Train one fleet per Hydra job; returns (and the fleet writes) the run's summary."""
    try:
        run_cfg = to_run_config(cfg)
    except ConfigError as exc:
        _discard_if_only_hydra(Path(HydraConfig.get().runtime.output_dir))
        print(f"fleet-ray-train: invalid configuration: {exc}", file=sys.stderr)
        sys.exit(2)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        return _fleet_run()(run_cfg, run_dir)
    except KeyboardInterrupt as exc:  # SIGINT / SIGTERM: the folder is consistent, resume=true continues it
        print(f"fleet-ray-train: {exc}", file=sys.stderr)
        sys.exit(130)
    except ConfigError as exc:  # inputs the fleet rejects (e.g. a non-fresh run folder, a bad route file)
        _discard_if_only_hydra(run_dir)
        print(f"fleet-ray-train: {exc}", file=sys.stderr)
        sys.exit(2)


HYDRA_ONLY = {".hydra"}  # what Hydra writes into a run folder before the job starts (with *.log)


def _discard_if_only_hydra(run_dir: Path) -> None:
    """Remove a run folder that holds nothing but what Hydra wrote for a job that was refused, so a
    refused run leaves nothing behind; a folder with anything else in it (resume=true) is kept."""
    if not run_dir.is_dir():
        return
    entries = list(run_dir.iterdir())
    if all(p.name in HYDRA_ONLY or (p.is_file() and p.suffix == ".log") for p in entries):
        shutil.rmtree(run_dir, ignore_errors=True)


if __name__ == "__main__":
    main()
