"""Shared test settings."""

import pytest
import torch


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """Small HMM workloads are far faster and steadier on one thread; restored afterwards."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
