"""Per-vehicle replay buffer: a ring of transitions sampled as T-step sequences for Retrace.

Transitions are stored in arrival order. A sequence is T consecutive stored transitions; where the
stream does not continue (terminated, truncated, a gap between trajectories handed in separately,
or the write head of the ring) the sequence's `continues` flag is 0 and Retrace cuts the trace
there, so no target ever mixes two episodes. `sample_states(B)` draws B single random states.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from fleet_ray.validation import require

KEYS = ("obs", "a_cont", "a_disc", "reward", "next_obs", "terminated", "truncated", "logp")


class ReplayBuffer:
    """Ring buffer of `capacity` transitions (paper: 300,000)."""

    def __init__(self, obs_dim: int, n_cont: int, capacity: int = 300_000, seed: int = 0):
        require(capacity >= 1, "replay.capacity", capacity, "an integer >= 1")
        self.capacity, self.obs_dim, self.n_cont = int(capacity), int(obs_dim), int(n_cont)
        self.rng = np.random.default_rng(seed)
        c = self.capacity
        self.data: dict[str, np.ndarray] = {
            "obs": np.zeros((c, obs_dim), np.float32), "a_cont": np.zeros((c, n_cont), np.float32),
            "a_disc": np.zeros(c, np.int64), "reward": np.zeros(c, np.float32),
            "next_obs": np.zeros((c, obs_dim), np.float32), "terminated": np.zeros(c, bool),
            "truncated": np.zeros(c, bool), "logp": np.zeros(c, np.float32)}
        self.brk = np.zeros(c, bool)  # stream does not continue after this transition
        self.size = 0
        self.total = 0  # transitions ever added (global index of the next one)

    def __len__(self) -> int:
        return self.size

    @property
    def newest(self) -> int:
        return (self.total - 1) % self.capacity

    def add_batch(self, batch: Mapping[str, np.ndarray]) -> None:
        """Append a contiguous trajectory (dict of KEYS, leading axis = time)."""
        n = len(batch["reward"])
        if n == 0:
            return
        arrays = {k: np.asarray(batch[k], dtype=self.data[k].dtype).reshape((n,) + self.data[k].shape[1:])
                  for k in KEYS}
        skip = max(n - self.capacity, 0)  # only the newest `capacity` fit
        if skip:
            arrays = {k: v[skip:] for k, v in arrays.items()}
            n = self.capacity
        if self.size and not np.array_equal(self.data["next_obs"][self.newest], arrays["obs"][0]):
            self.brk[self.newest] = True
        brk = np.zeros(n, bool)
        brk[:-1] = np.any(arrays["next_obs"][:-1] != arrays["obs"][1:], axis=1)
        idx = (self.total + skip + np.arange(n)) % self.capacity
        for k, v in arrays.items():
            self.data[k][idx] = v
        self.brk[idx] = brk
        self.total += n + skip
        self.size = min(self.size + n, self.capacity)

    def add(self, obs, a_cont, a_disc: int, reward: float, next_obs, terminated: bool, truncated: bool,
            logp: float) -> None:
        """Append one transition (a_cont normalised to [-1, 1])."""
        self.add_batch({"obs": np.asarray(obs)[None], "a_cont": np.asarray(a_cont)[None], "a_disc": [a_disc],
                        "reward": [reward], "next_obs": np.asarray(next_obs)[None], "terminated": [terminated],
                        "truncated": [truncated], "logp": [logp]})

    def _continues(self, idx: np.ndarray) -> np.ndarray:
        """1 where the stored stream goes on from transition idx to idx+1 within one episode."""
        d = self.data
        stop = d["terminated"][idx] | d["truncated"][idx] | self.brk[idx] | (idx == self.newest)
        return ~stop

    def sample_sequences(self, num_sequences: int, length: int) -> dict[str, np.ndarray]:
        """num_sequences sequences of `length` consecutive transitions: arrays [N, T, ...] plus `continues`."""
        require(self.size >= length, "replay.size", self.size, f">= the sequence length {length}")
        if self.size < self.capacity:
            starts = self.rng.integers(0, self.size - length + 1, num_sequences)
        else:
            starts = self.rng.integers(0, self.capacity, num_sequences)
        idx = (starts[:, None] + np.arange(length)[None, :]) % self.capacity
        out = {k: v[idx] for k, v in self.data.items()}
        out["continues"] = self._continues(idx)
        return out

    def sample_states(self, n: int) -> np.ndarray:
        """n states drawn uniformly from the buffer, [n, obs_dim]."""
        require(self.size >= 1, "replay.size", self.size, ">= 1 to sample states")
        return self.data["obs"][self.rng.integers(0, self.size, n)].copy()

    def export(self, since: int) -> tuple[dict[str, np.ndarray], int]:
        """Transitions with global index in [since, total) still held, in arrival order; and the new cursor."""
        start = max(int(since), self.total - self.size)
        idx = np.arange(start, self.total) % self.capacity
        return {k: self.data[k][idx].copy() for k in KEYS}, self.total

    def state_dict(self) -> dict[str, Any]:
        """Everything, as tensors and numbers (safe for torch.load(weights_only=True))."""
        n = self.size
        order = np.arange(self.total - n, self.total) % self.capacity
        state: dict[str, Any] = {k: torch.from_numpy(v[order].copy()) for k, v in self.data.items()}
        state["brk"] = torch.from_numpy(self.brk[order].copy())
        state.update(capacity=self.capacity, total=self.total, size=n,
                     rng=rng_state_out(self.rng))
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        require(int(state["capacity"]) == self.capacity, "replay.capacity", state["capacity"],
                f"the buffer's capacity {self.capacity}")
        n, total = int(state["size"]), int(state["total"])
        idx = np.arange(total - n, total) % self.capacity
        for k in self.data:
            self.data[k][idx] = state[k].numpy()
        self.brk[:] = False
        self.brk[idx] = state["brk"].numpy()
        self.size, self.total = n, total
        self.rng.bit_generator.state = rng_state_in(state["rng"])


def rng_state_out(rng: np.random.Generator) -> dict[str, Any]:
    """A PCG64 generator's state as strings and ints only (loadable with torch.load(weights_only=True))."""
    s = rng.bit_generator.state
    return {"bit_generator": s["bit_generator"], "state": str(s["state"]["state"]),
            "inc": str(s["state"]["inc"]), "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"])}


def rng_state_in(s: Mapping[str, Any]) -> dict[str, Any]:
    """The bit-generator state dict back from rng_state_out's form."""
    return {"bit_generator": s["bit_generator"], "state": {"state": int(s["state"]), "inc": int(s["inc"])},
            "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"])}
