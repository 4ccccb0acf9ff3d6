"""Replay buffer: sequences, episode boundaries, the ring's write head, export and state round trip."""
import io

import numpy as np
import pytest
import torch

from fleet_ray.agents.replay import ReplayBuffer


def _trajectory(start: int, n: int, end: str | None = None) -> dict:
    """States start, start+1, ...; obs value = state index so continuity can be read off."""
    obs = np.arange(start, start + n + 1, dtype=np.float32)[:, None]
    term, trunc = np.zeros(n, bool), np.zeros(n, bool)
    if end == "terminated":
        term[-1] = True
    elif end == "truncated":
        trunc[-1] = True
    return {"obs": obs[:-1], "next_obs": obs[1:], "a_cont": np.zeros((n, 1)), "a_disc": np.zeros(n, int),
            "reward": np.ones(n), "terminated": term, "truncated": trunc, "logp": np.zeros(n)}


def _check_continues(buf: ReplayBuffer, seqs: dict) -> None:
    """continues[t] must be 1 exactly where obs[t+1] is the next_obs of t within an unfinished episode."""
    obs, nxt = seqs["obs"][..., 0], seqs["next_obs"][..., 0]
    follows = (nxt[:, :-1] == obs[:, 1:]) & ~seqs["terminated"][:, :-1] & ~seqs["truncated"][:, :-1]
    assert np.array_equal(seqs["continues"][:, :-1], follows)


def test_boundaries_terminations_truncations_and_gaps():
    buf = ReplayBuffer(1, 1, capacity=100, seed=0)
    buf.add_batch(_trajectory(0, 10, "terminated"))
    buf.add_batch(_trajectory(100, 7, "truncated"))
    buf.add_batch(_trajectory(200, 9))  # no end flag, but the next batch does not continue it
    buf.add_batch(_trajectory(300, 12))
    seqs = buf.sample_sequences(400, 6)
    assert seqs["obs"].shape == (400, 6, 1) and seqs["continues"].shape == (400, 6)
    _check_continues(buf, seqs)
    assert not seqs["continues"][:, :-1].all() and seqs["continues"].any()
    # the newest transition never continues (its successor is not stored yet)
    assert not buf._continues(np.array([buf.newest]))[0]


def test_single_adds_continue_and_detect_a_gap():
    buf = ReplayBuffer(1, 1, capacity=50)
    for t in range(5):
        buf.add([t], [0.0], 0, 1.0, [t + 1], False, False, 0.0)
    buf.add([42], [0.0], 0, 1.0, [43], False, False, 0.0)  # a jump: 5 != 42
    assert buf._continues(np.arange(4)).all()
    assert not buf._continues(np.array([4]))[0]


def test_wraparound_never_joins_oldest_to_newest():
    buf = ReplayBuffer(1, 1, capacity=32, seed=1)
    buf.add_batch(_trajectory(0, 45))  # wraps: stored states 13..44, write head between 44 and 13
    assert len(buf) == 32 and buf.total == 45
    seqs = buf.sample_sequences(500, 6)
    _check_continues(buf, seqs)
    assert set(np.unique(seqs["obs"])) <= set(range(13, 45))


def test_sample_states_and_export_cursor():
    buf = ReplayBuffer(1, 1, capacity=20)
    buf.add_batch(_trajectory(0, 8))
    batch, cursor = buf.export(0)
    assert cursor == 8 and batch["obs"][:, 0].tolist() == list(range(8))
    buf.add_batch(_trajectory(8, 30))  # overwrites: only the newest 20 are held
    batch, cursor = buf.export(cursor)
    assert cursor == 38 and batch["obs"][:, 0].tolist() == list(range(18, 38))
    s = buf.sample_states(64)
    assert s.shape == (64, 1) and set(s[:, 0]) <= set(range(18, 38))
    with pytest.raises(ValueError):
        ReplayBuffer(1, 1, capacity=5).sample_states(1)


def test_state_dict_round_trip_weights_only():
    buf = ReplayBuffer(1, 1, capacity=16, seed=3)
    buf.add_batch(_trajectory(0, 5, "terminated"))
    buf.add_batch(_trajectory(50, 20))
    f = io.BytesIO()
    torch.save(buf.state_dict(), f)
    f.seek(0)
    other = ReplayBuffer(1, 1, capacity=16, seed=99)
    other.load_state_dict(torch.load(f, weights_only=True))
    a, b = buf.sample_sequences(50, 6), other.sample_sequences(50, 6)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
