"""Shared test set-up."""

from __future__ import annotations

import pytest
import torch as th


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Small networks on 2 shared cores: one torch thread is many times faster than the default."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)
