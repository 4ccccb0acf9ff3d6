"""Suite-wide fixtures."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread, as every vehicle actor has (on 2 shared cores a second thread only waits); restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def bc_cache(tmp_path_factory) -> Path:
    """One behaviour-cloning cache for the whole session (clone once, reuse everywhere)."""
    return tmp_path_factory.getbasetemp() / "bc_cache"
