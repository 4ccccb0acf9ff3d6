"""Atomic checkpoints: write to a temporary file, fsync, rename; load with weights_only=True.

A checkpoint is a dict of tensors, numbers, strings, lists and dicts (what
`torch.load(weights_only=True)` accepts), so loading never unpickles arbitrary objects.
Each owner keeps its last `keep` checkpoints; `load_latest` falls back to an older one when
the newest is truncated or corrupt, and says so.

A replay buffer in a checkpoint (the top-level "buffer" entry, `ReplayBuffer.state_dict()`) is not
written whole every time: transitions never change once stored, so each checkpoint writes only the
transitions added since the previous one, as a segment file `buffer_<start>_<end>_<index>.pt` (global
transition indices), and lists the segments it needs. Writing the whole buffer every route was
O(routes^2) bytes per vehicle: the largest item of the fleet's overhead (docs/fleet.md, "Overhead").
A segment is deleted once no kept checkpoint lists it. `load_latest(buffer=False)` skips the
buffer for readers that only want weights or metadata.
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
_SEGMENT = re.compile(r"^buffer_(\d{12})_(\d{12})_(\d{6})\.pt$")
_ROW_KEYS = ("obs", "a_cont", "a_disc", "reward", "next_obs", "terminated", "truncated", "logp", "brk")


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
    """ckpt_NNNNNN.pt files of one owner (a vehicle or the coordinator), numbered by progress, and the
    replay-buffer segments they list."""

    def __init__(self, directory: Path, keep: int = 2):
        self.directory = Path(directory)
        self.keep = keep
        # The segments ([name, start, end]) of the checkpoint this object last saved or loaded: the next
        # save appends to them.
        self._segments: list[list] = []
        self._listed: dict[str, set[str]] = {}  # checkpoint file name -> the segments it lists

    def paths(self) -> list[Path]:
        if not self.directory.exists():
            return []
        found = [(int(m.group(1)), p) for p in self.directory.iterdir() if (m := _NAME.match(p.name))]
        return [p for _, p in sorted(found)]

    def save(self, index: int, obj: dict[str, Any]) -> Path:
        if _is_replay_state(obj.get("buffer")):
            obj = dict(obj, buffer=self._write_segments(index, obj["buffer"]))
        path = self.directory / f"ckpt_{index:06d}.pt"
        save_atomic(obj, path)
        self._listed[path.name] = {seg[0] for seg in (_segment_list(obj) or [])}
        for old in self.paths()[:-self.keep]:
            old.unlink(missing_ok=True)
        self._delete_unlisted_segments()
        return path

    def load_latest(self, buffer: bool = True) -> tuple[int, dict[str, Any]] | None:
        """(index, state) of the newest readable checkpoint (its replay buffer assembled from its
        segments unless buffer=False), or None if there is none."""
        for path in reversed(self.paths()):
            try:
                state = load(path)
                segments = _segment_list(state)
                if segments is not None:
                    if buffer:
                        state["buffer"] = self._assemble(state["buffer"])
                    else:
                        state.pop("buffer")
                    self._segments = segments
                self._listed[path.name] = {seg[0] for seg in (segments or [])}
                return int(_NAME.match(path.name).group(1)), state
            except CheckpointError as err:
                log.warning("%s; falling back to the previous checkpoint", err)
        return None

    # ----- replay-buffer segments -----------------------------------------------------------
    def _write_segments(self, index: int, buf: dict[str, Any]) -> dict[str, Any]:
        """Write the transitions not yet in a segment; the buffer's entry without its rows."""
        total, size = int(buf["total"]), int(buf["size"])
        lo = total - size  # global index of the oldest transition held
        prior = [s for s in self._segments if s[2] > lo]
        end = prior[-1][2] if prior else lo
        if not prior or end > total or prior[0][1] > lo:  # nothing to continue (a fresh or restored owner)
            prior, end = [], lo
        if end < total:
            name = f"buffer_{end:012d}_{total:012d}_{index:06d}.pt"
            rows = slice(end - lo, size)
            # clone: torch.save writes a view's whole storage, which would be the whole buffer again
            save_atomic({k: buf[k][rows].clone() for k in _ROW_KEYS}, self.directory / name)
            prior = prior + [[name, end, total]]
        self._segments = prior
        meta = {k: v for k, v in buf.items() if k not in _ROW_KEYS}
        meta["segments"] = [list(s) for s in prior]
        return meta

    def _assemble(self, meta: dict[str, Any]) -> dict[str, Any]:
        """The buffer's state_dict from the segments a checkpoint lists."""
        total, size = int(meta["total"]), int(meta["size"])
        at, parts = total - size, []
        for name, start, end in meta["segments"]:
            if not start <= at < end:
                raise CheckpointError(f"checkpoint segment {name} does not continue the buffer at transition {at}")
            seg = load(self.directory / name)
            parts.append({k: seg[k][at - start:] for k in _ROW_KEYS})
            at = end
        if at != total:
            raise CheckpointError(f"checkpoint segments end at transition {at}, the buffer at {total}")
        for a, b in zip(parts[:-1], parts[1:]):
            # A break after a segment's last transition is only known once the next one arrives
            # (ReplayBuffer.add_batch sets it then): the same rule, from the stored transitions.
            a["brk"] = a["brk"].clone()
            a["brk"][-1] = bool(torch.any(a["next_obs"][-1] != b["obs"][0]))
        state = {k: torch.cat([p[k] for p in parts]) for k in _ROW_KEYS}
        state.update({k: v for k, v in meta.items() if k != "segments"})
        return state

    def _delete_unlisted_segments(self) -> None:
        segment_files = [p for p in self.directory.iterdir() if _SEGMENT.match(p.name)]
        if not segment_files:  # an owner without a buffer (the coordinator): nothing to read
            return
        listed: set[str] = set()
        kept = self.paths()
        kept_names = {p.name for p in kept}
        self._listed = {name: segs for name, segs in self._listed.items() if name in kept_names}
        for path in kept:  # the kept checkpoints; one written before this process is read once
            if path.name not in self._listed:
                try:
                    self._listed[path.name] = {seg[0] for seg in (_segment_list(load(path)) or [])}
                except CheckpointError:
                    continue
            listed |= self._listed[path.name]
        for p in segment_files:
            if p.name not in listed:
                p.unlink(missing_ok=True)


def _is_replay_state(buf: Any) -> bool:
    return isinstance(buf, dict) and all(k in buf for k in (*_ROW_KEYS, "total", "size"))


def _segment_list(state: dict[str, Any]) -> list[list] | None:
    buf = state.get("buffer")
    return [list(s) for s in buf["segments"]] if isinstance(buf, dict) and "segments" in buf else None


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
