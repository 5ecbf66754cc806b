"""Shared fixtures: a fixed torch seed and one thread for every test."""

import pytest
import torch


@pytest.fixture(autouse=True)
def torch_seed() -> int:
    """Seed torch's global generator (and keep to one thread) so that tests are reproducible."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    return 0
