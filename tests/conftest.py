"""Shared fixtures. `tiny_dataset` runs the real generator once per test process."""

import subprocess
import sys

import pytest


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Two 40 s shards of the default scenario (seeds 0 and 1), made by `python -m sim.generate`."""
    out = tmp_path_factory.mktemp("tiny_dataset")
    r = subprocess.run([sys.executable, "-m", "sim.generate", "--no-progress", "--scenario",
                        "urban_grid", "--seeds", "0", "1", "--duration", "40", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture
def one_torch_thread():
    """torch on one intra-op thread for the test (pytest-xdist runs two workers on 2 cores)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
