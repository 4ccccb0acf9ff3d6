"""Atomic checkpoints: write to a temporary file, fsync, rename; load with weights_only=True.

A checkpoint is a dict of tensors, numbers, strings, lists and dicts (what
`torch.load(weights_only=True)` accepts), so loading never unpickles arbitrary objects.
Each owner keeps its last `keep` checkpoints; `load_latest` falls back to an older one when
the newest is truncated or corrupt, and says so.
"""
from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from fleet_ray.atomic import write_atomic

if TYPE_CHECKING:
    from fleet_ray.agents.bc import StartingPoint

log = logging.getLogger(__name__)
_NAME = re.compile(r"^ckpt_(\d{6})\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint file cannot be read."""


def save_atomic(obj: dict[str, Any], path: Path) -> None:
    """Write obj to path so that a reader sees either the old file or the whole new one."""
    write_atomic(path, lambda f: torch.save(obj, f))


def load(path: Path) -> dict[str, Any]:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated zip, bad pickle, wrong type: all mean "unreadable"
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(err).__name__}: {err})") from err


class CheckpointDir:
    """ckpt_NNNNNN.pt files of one owner (a vehicle or the coordinator), numbered by progress."""

    def __init__(self, directory: Path, keep: int = 2):
        self.directory = Path(directory)
        self.keep = keep

    def paths(self) -> list[Path]:
        if not self.directory.exists():
            return []
        found = [(int(m.group(1)), p) for p in self.directory.iterdir() if (m := _NAME.match(p.name))]
        return [p for _, p in sorted(found)]

    def save(self, index: int, obj: dict[str, Any]) -> Path:
        path = self.directory / f"ckpt_{index:06d}.pt"
        save_atomic(obj, path)
        for old in self.paths()[:-self.keep]:
            old.unlink(missing_ok=True)
        return path

    def load_latest(self) -> tuple[int, dict[str, Any]] | None:
        """(index, state) of the newest readable checkpoint, or None if there is none."""
        for path in reversed(self.paths()):
            try:
                return int(_NAME.match(path.name).group(1)), load(path)
            except CheckpointError as err:
                log.warning("%s; falling back to the previous checkpoint", err)
        return None


def save_start(start: "StartingPoint", path: Path) -> None:
    """The common starting point in the run folder, so actors (re)start from a file every node reads
    rather than from an object-store argument that may be lost with its owner (docs/fleet.md)."""
    save_atomic({"policy": start.policy, "critic": start.critic, "critic_opt": start.critic_opt,
                 "experience": {k: torch.as_tensor(np.asarray(v)) for k, v in start.experience.items()},
                 "report": {k: v for k, v in start.report.items() if isinstance(v, (int, float, str, bool))}}, path)


def load_start(path: Path) -> "StartingPoint":
    from fleet_ray.agents.bc import StartingPoint

    s = load(Path(path))
    return StartingPoint(s["policy"], s["critic"], {k: v.numpy() for k, v in s["experience"].items()}, s["report"],
                         s["critic_opt"])
