"""Shared fixtures. `tiny_dataset` runs the real generator once per test run: the pytest-xdist
workers share it (the first to arrive makes it under a file lock, the others wait and read it).
A test that takes `tiny_dataset` is marked `slow` here (the generator run costs seconds even
shared), so `make test-fast` (-m "not slow") never starts it."""

import subprocess
import sys

import pytest
from filelock import FileLock


def pytest_collection_modifyitems(items):
    """Every test that reads `tiny_dataset` is slow: it waits for a real SUMO run."""
    for item in items:
        if "tiny_dataset" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)


def _make_tiny_dataset(out):
    r = subprocess.run([sys.executable, "-m", "sim.generate", "--no-progress", "--scenario",
                        "urban_grid", "--seeds", "0", "1", "--duration", "40", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, worker_id):
    """Two 40 s shards of the default scenario (seeds 0 and 1), made by `python -m sim.generate`,
    once per test run (shared by the xdist workers; tests must only read it)."""
    if worker_id == "master":  # no xdist: this process is the whole run
        out = tmp_path_factory.mktemp("tiny_dataset")
        _make_tiny_dataset(out)
        return out
    root = tmp_path_factory.getbasetemp().parent  # the run's folder, common to its workers
    out, done = root / "tiny_dataset", root / "tiny_dataset.done"
    with FileLock(str(root / "tiny_dataset.lock")):
        if not done.is_file():
            _make_tiny_dataset(out)
            done.touch()
    return out


@pytest.fixture(scope="module")
def toy_data_dir(tmp_path_factory):
    """Three toy shards built in code (tests.test_data.write_toy_shard, seeds 0, 1, 2: train, val,
    test of tests.train_fixtures.TOY_RUN), once per test module."""
    from tests.test_data import write_toy_shard

    d = tmp_path_factory.mktemp("toy_data")
    for seed in (0, 1, 2):
        write_toy_shard(d, seed=seed)
    return d


@pytest.fixture
def one_torch_thread():
    """torch on one intra-op thread for the test (pytest-xdist runs two workers on 2 cores)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
