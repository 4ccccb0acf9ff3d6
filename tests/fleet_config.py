"""Tiny fleet configurations for tests (seconds per run on 2 cores)."""
from __future__ import annotations

import sys
from pathlib import Path

from fleet_ray.agents.config import MPOConfig
from fleet_ray.config import FleetConfig, RayConfig, RunConfig
from fleet_ray.routes.config import ScenarioConfig
from fleet_ray.sharing.config import SharingConfig


def tiny_config(algo: str, bc_cache: Path, mode: str = "serial", num_routes: int = 2, size: int = 2,
                scenario: str = "single_route") -> RunConfig:
    return RunConfig(
        algo=algo, seed=0,
        scenario=ScenarioConfig(name=scenario, n_synth_routes=3, route_length_s=60.0),
        agent=MPOConfig(hidden_sizes=[32, 32], batch_size=32, num_batches=2, num_action_samples=4,
                        min_replay_size=32, replay_capacity=5000),
        sharing=SharingConfig(regression_iterations=5, states_per_agent=32, num_action_samples=4),
        fleet=FleetConfig(size=size, num_routes=num_routes, update_interval_s=30.0),
        ray=RayConfig(mode=mode, num_cpus_per_vehicle=0.25, num_cpus_coordinator=0.25, max_restarts=2),
        bc_cache_dir=str(bc_cache), bc_steps=400, bc_epochs=2,
    )


def tb_tags(tb_dir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    for events in Path(tb_dir).glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


def tb_hparams(tb_dir: Path) -> tuple[dict[str, object], set[str]]:
    """(hyperparameters, metric tags) of the run's HParams-plugin session, read from the event files."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.plugins.hparams import metadata

    hparams: dict[str, object] = {}
    metrics: set[str] = set()
    for events in Path(tb_dir).glob("events.out.tfevents.*"):
        for event in EventFileLoader(str(events)).Load():
            for value in event.summary.value:
                if value.metadata.plugin_data.plugin_name != metadata.PLUGIN_NAME:
                    continue
                content = value.metadata.plugin_data.content
                if value.tag == metadata.SESSION_START_INFO_TAG:
                    for k, v in metadata.parse_session_start_info_plugin_data(content).hparams.items():
                        hparams[k] = getattr(v, v.WhichOneof("kind"))
                elif value.tag == metadata.EXPERIMENT_TAG:
                    metrics |= {m.name.tag for m in metadata.parse_experiment_plugin_data(content).metric_infos}
    return hparams, metrics


def train_cli(monkeypatch, capsys, *argv: str) -> tuple[int, str]:
    """fleet-ray-train in this process: (exit status, stderr)."""
    import fleet_ray.train as train

    monkeypatch.setattr(sys, "argv", ["fleet-ray-train", *argv])
    try:
        train.main()
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    return code, capsys.readouterr().err
