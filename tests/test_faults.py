"""Fault injection: concurrent writers, kill -9 of the main process and of a worker, damaged
shard files, unwritable outputs, malformed nets, and random bad input (hypothesis).

Every run here is a real `python -m sim.generate` on 8 s shards; "the same bytes" is compared
against one uninterrupted run of the same (scenario, seed, duration).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim.dataset import SHARD_FILES, Shard, ShardError
from sim.dataset.identity import check_shard

pytestmark = [pytest.mark.sumo, pytest.mark.slow]  # ~15 generate subprocesses

DURATION = "8"
NAME = "urban_grid_s000"


def _cmd(*args) -> list[str]:
    return [sys.executable, "-m", "sim.generate", "--no-progress", *map(str, args)]


def _gen(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(_cmd(*args), capture_output=True, text=True, timeout=timeout)


def _bytes(shard: Path) -> dict[str, bytes]:
    return {f: (shard / f).read_bytes() for f in SHARD_FILES}


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.startswith((".stage-", ".old-", ".tmp-")))


def _one_line(r) -> str:
    lines = [line for line in r.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """One uninterrupted run: urban_grid, seed 0, 8 s."""
    out = tmp_path_factory.mktemp("reference")
    r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", DURATION, "--out", out)
    assert r.returncode == 0, r.stderr
    return out / NAME


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "State:\tZ" not in state  # a zombie writes nothing


def _wait_for_stage(out: Path, proc: subprocess.Popen, timeout=60.0) -> int:
    """Wait until the worker has taken the shard's lock and made its staging folder; return the
    worker's pid (the lock file holds it)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        if out.is_dir() and any(p.name.startswith(".stage-") for p in out.iterdir()):
            return int((out / f".{NAME}.lock").read_text().split()[0])
        time.sleep(0.05)
    raise AssertionError("the worker never started")


def _snapshot(out: Path) -> dict:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in out.rglob("*")}


@pytest.mark.parametrize("victim", ["main", "worker"])
def test_kill_9_then_resume_gives_the_same_bytes(tmp_path, reference, victim):
    out = tmp_path / "d"
    proc = subprocess.Popen(_cmd("--scenario", "urban_grid", "--seeds", 0, "--duration", DURATION,
                                 "--out", out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    worker = _wait_for_stage(out, proc)
    assert worker != proc.pid
    os.kill(proc.pid if victim == "main" else worker, signal.SIGKILL)
    proc.wait(timeout=30)
    if victim == "worker":  # the main process reports it in one line and fails
        assert proc.returncode == 1 and "Traceback" not in proc.stderr.read()
    deadline = time.monotonic() + 10
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(worker), "the worker outlived its main process"
    before = _snapshot(out)
    time.sleep(1.0)
    assert _snapshot(out) == before, "something still writes into --out"
    assert not (out / NAME).exists()  # killed before the shard was published
    r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", DURATION, "--out", out)
    assert r.returncode == 0, r.stderr
    assert "1 shard(s) written" in r.stdout
    assert _bytes(out / NAME) == _bytes(reference)
    assert _leftovers(out) == []


def _scenario_file(path: Path, dropout: float) -> Path:
    path.write_text(f'name = "conc"\nduration_s = {DURATION}\n[network]\ngenerator = "grid"\n'
                    f"[tracker]\ndropout_prob = {dropout}\n")
    return path


def test_concurrent_writers_leave_one_consistent_shard(tmp_path):
    a = _scenario_file(tmp_path / "a.toml", 0.05)
    b = _scenario_file(tmp_path / "b.toml", 0.3)
    out = tmp_path / "d"
    procs = [subprocess.Popen(_cmd("--scenario", f, "--seeds", 0, "--out", out),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for f in (a, b)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    loser = next(err for code, err in results if code == 2)
    assert "dropout_prob" in loser.strip().splitlines()[-1] and "--overwrite" in loser
    assert "Traceback" not in loser
    winner = [a, b][[code for code, _ in results].index(0)]
    shard = Shard.open(out / "conc_s000")  # checksums verify
    want = 0.05 if winner == a else 0.3
    assert shard.meta["tracker"]["dropout_prob"] == want
    assert shard.meta["identity"]["tracker"]["dropout_prob"] == want
    assert _leftovers(out) == []
    # the same command again: the shard is reused; the other file is refused, naming the field
    again = _gen("--scenario", winner, "--seeds", 0, "--out", out)
    assert again.returncode == 0 and "1 already present" in again.stdout
    other = _gen("--scenario", b if winner == a else a, "--seeds", 0, "--out", out)
    assert other.returncode == 2 and "dropout_prob" in _one_line(other)


def test_no_wait_fails_in_one_line_while_another_writes(tmp_path):
    out = tmp_path / "d"
    first = subprocess.Popen(_cmd("--scenario", "urban_grid", "--seeds", 0, "--duration", DURATION,
                                  "--out", out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        _wait_for_stage(out, first)
        r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", DURATION, "--out", out,
                 "--no-wait")
        assert r.returncode == 2 and "another writer" in _one_line(r)
    finally:
        first.wait(timeout=300)
    assert first.returncode == 0


@pytest.mark.parametrize("damage, victim", [("truncate", "tracks.parquet"),
                                            ("bitflip", "tracks.parquet"),
                                            ("bitflip", "map.parquet"),
                                            ("delete", "signals.parquet")])
def test_damaged_shard_is_reported_and_remade(tmp_path, reference, damage, victim):
    import shutil

    out = tmp_path / "d"
    shutil.copytree(reference, out / NAME)
    path = out / NAME / victim
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        path.write_bytes(bytes(data[: len(data) // 2]))
    elif damage == "bitflip":
        data[len(data) // 2] ^= 0x01
        path.write_bytes(bytes(data))
    else:
        path.unlink()
    if damage != "delete":
        with pytest.raises(ShardError, match=victim):  # readers name the file
            Shard.open(out / NAME)
    r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", DURATION, "--out", out)
    assert r.returncode == 0, r.stderr
    assert victim in r.stderr and "remaking it" in r.stderr
    assert _bytes(out / NAME) == _bytes(reference)


def test_changed_settings_are_refused_then_overwritten(tmp_path, reference):
    import shutil

    out = tmp_path / "d"
    shutil.copytree(reference, out / NAME)
    r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", 9, "--out", out)
    assert r.returncode == 2
    line = _one_line(r)
    assert "duration_s: 8.0 -> 9.0" in line and "--overwrite" in line
    assert _bytes(out / NAME) == _bytes(reference)  # untouched
    r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", 9, "--out", out, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert Shard.open(out / NAME).meta["duration_s"] == 9.0
    assert _leftovers(out) == []


def test_old_shard_without_key_is_not_reused(tmp_path, reference):
    import shutil

    out = tmp_path / "d"
    shutil.copytree(reference, out / NAME)
    meta = json.loads((out / NAME / "meta.json").read_text())
    for k in ("key", "identity", "files"):
        meta.pop(k)
    (out / NAME / "meta.json").write_text(json.dumps(meta))
    Shard.open(out / NAME)  # still readable: no checksums to verify
    r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", DURATION, "--out", out)
    assert r.returncode == 2 and "made before shard identity" in _one_line(r)


def test_identity_check_states(tmp_path, reference):
    from sim.generate import ShardJob, job_identity

    ident = job_identity(ShardJob("urban_grid", 0, float(DURATION), tmp_path, progress=False))
    assert check_shard(reference, ident).state == "present"
    assert check_shard(tmp_path / "nothing", ident).state == "absent"
    other = job_identity(ShardJob("urban_grid", 1, float(DURATION), tmp_path, progress=False))
    res = check_shard(reference, other)
    assert res.state == "different" and "seed: 0 -> 1" in res.detail


# ----------------------------------------------------------------------------- bad outputs / nets

def test_unwritable_output_is_refused_before_work(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    r = _gen("--scenario", "urban_grid", "--duration", DURATION, "--out", blocker / "d")
    assert r.returncode == 2 and "is a file, not a folder" in _one_line(r)
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        r = _gen("--scenario", "urban_grid", "--duration", DURATION, "--out", ro / "d")
        assert r.returncode == 2 and "cannot write there" in _one_line(r)


def _malformed_nets(folder: Path, good: Path) -> dict[str, Path]:
    import gzip

    text = good.read_bytes()
    nets = {"empty": b"", "not_xml": b"this is not XML\n", "truncated": text[: len(text) // 3],
            "routes": b'<?xml version="1.0"?>\n<routes></routes>\n'}
    paths = {}
    for name, data in nets.items():
        paths[name] = folder / f"{name}.net.xml"
        paths[name].write_bytes(data)
    paths["truncated_gz"] = folder / "truncated_gz.net.xml.gz"
    paths["truncated_gz"].write_bytes(gzip.compress(text)[:2000])
    return paths


@pytest.fixture(scope="module")
def malformed(tmp_path_factory):
    from tests.sumo_fixtures import grid_net

    folder = tmp_path_factory.mktemp("nets")
    return _malformed_nets(folder, grid_net(folder / "good.net.xml", number=2))


@pytest.mark.parametrize("kind", ["empty", "not_xml", "truncated", "routes", "truncated_gz"])
def test_malformed_net_one_line_naming_the_file(tmp_path, malformed, kind):
    from sim.scenario.demand import DemandError, _capable_edge_counts
    from sim.scenario.netbuild import NetBuildError, summarize_net
    from sim.world.sumo_map import MapError, load_hdmap

    net = malformed[kind]
    r = _gen("--net", net, "--duration", DURATION, "--out", tmp_path / "d")
    assert r.returncode == 2 and str(net) in _one_line(r)
    assert not (tmp_path / "d").exists()
    for fn, err in ((load_hdmap, MapError), (summarize_net, NetBuildError),
                    (_capable_edge_counts, DemandError)):
        with pytest.raises(err, match=net.name):
            fn(net)


def test_net_in_scenario_file_checked(tmp_path, malformed):
    toml = tmp_path / "s.toml"
    toml.write_text(f'[network]\nnet_file = "{malformed["truncated"]}"\n')
    r = _gen("--scenario", toml, "--out", tmp_path / "d")
    assert r.returncode == 2 and "truncated" in _one_line(r)
