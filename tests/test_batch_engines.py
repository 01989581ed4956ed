"""`python -m metrics.batch` on its three engines: `--workers 1`, `--workers 2` and `--ray` give the
same runs.parquet rows (timing columns aside); a local `--ray` listens on 127.0.0.1 only while it
runs and leaves no Ray process behind; results that cannot be written (a runs.parquet or a plot
that is a folder) are one line, exit 2, the per-run results kept."""

from __future__ import annotations

import ipaddress
import json
import os
import stat
import threading
import time

import pytest

from metrics.closed_loop.batch import main

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

TINY = ["--scenarios", "zebra", "--predictors", "cv", "--duration", "3", "--warmup", "2"]
TIMING = {"wall_s", "rtf", "latency_median_ms", "latency_p99_ms", "latencies_s"}
RAY_NAMES = ("gcs_server", "raylet", "ray::")


def _rows(out) -> list[str]:
    import pyarrow.parquet as pq

    table = pq.read_table(out / "runs.parquet").to_pylist()
    return [json.dumps({k: v for k, v in row.items() if k not in TIMING}, sort_keys=True,
                       default=str) for row in table]  # NaN / inf compare as text


class RaySampler(threading.Thread):
    """Records, every 0.2 s, this process's descendants started after it (while `--ray` runs: the
    local Ray's GCS server, raylet, agents and workers) and the addresses they listen on."""

    def __init__(self):
        super().__init__(daemon=True)
        import psutil

        self.psutil, self.stop = psutil, threading.Event()
        self.procs: dict[int, tuple[str, float]] = {}  # pid -> (name, create_time)
        self.listening: dict[str, set[str]] = {}  # name -> listening IPs

    def run(self):
        me = self.psutil.Process()
        before = {p.pid for p in me.children(recursive=True)}  # e.g. multiprocessing's tracker
        while not self.stop.is_set():
            for p in me.children(recursive=True):
                if p.pid in before:
                    continue
                try:
                    cmd = p.cmdline()
                    name = f"{p.name()} {' '.join(cmd)[:120]}".strip()
                    key = next((n for n in RAY_NAMES if n in name), name)  # every descendant
                    self.procs[p.pid] = (name, p.create_time())
                    for c in p.net_connections(kind="inet"):
                        if c.status == self.psutil.CONN_LISTEN:
                            self.listening.setdefault(key, set()).add(c.laddr.ip)
                except self.psutil.Error:
                    continue
            time.sleep(0.2)

    def alive(self) -> list[str]:
        left = []
        for pid, (name, created) in self.procs.items():
            try:
                p = self.psutil.Process(pid)
                if p.create_time() == created and p.status() != self.psutil.STATUS_ZOMBIE:
                    left.append(f"{pid} {name}")
            except self.psutil.NoSuchProcess:
                continue
        return left


def _loopback(ip: str) -> bool:
    addr = ipaddress.ip_address(ip)
    mapped = getattr(addr, "ipv4_mapped", None)
    return (mapped or addr).is_loopback


def test_workers_1_2_and_ray_give_the_same_rows_and_ray_stays_on_loopback(tmp_path):
    pytest.importorskip("ray")
    pytest.importorskip("psutil")
    seeds = ["--seeds", "0", "1"]
    assert main([*TINY, *seeds, "--workers", "1", "--out", str(tmp_path / "w1")]) == 0
    assert main([*TINY, *seeds, "--workers", "2", "--out", str(tmp_path / "w2")]) == 0
    sampler = RaySampler()
    sampler.start()
    try:
        rc = main([*TINY, *seeds, "--workers", "2", "--ray", "--out", str(tmp_path / "ray")])
    finally:
        sampler.stop.set()
        sampler.join()
    assert rc == 0
    one = _rows(tmp_path / "w1")
    assert [json.loads(r)["run_id"] for r in one] == ["zebra_s000_cv", "zebra_s001_cv"]
    assert _rows(tmp_path / "w2") == one and _rows(tmp_path / "ray") == one
    # the local Ray listened, and only on loopback
    assert {"gcs_server", "raylet"} <= set(sampler.listening), sampler.listening
    wide = {k: v for k, v in sampler.listening.items() if not all(map(_loopback, v))}
    assert not wide, f"Ray processes listening beyond loopback: {wide}"
    deadline = time.monotonic() + 10
    while sampler.alive() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not sampler.alive(), f"Ray processes left after the command: {sampler.alive()}"


def test_results_that_cannot_be_written_are_one_line_and_keep_the_runs(tmp_path, capsys):
    old_mask = os.umask(0o022)  # every file written below: 0644, as an ordinary file
    try:
        _cannot_be_written(tmp_path, capsys)
    finally:
        os.umask(old_mask)


def _cannot_be_written(tmp_path, capsys):
    out = tmp_path / "o"
    (out / "ade_by_type.png").mkdir(parents=True)  # a plot in the way: found only at the end
    assert main([*TINY, "--seeds", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    err = err.strip().splitlines()[-1]  # after the progress bar
    assert err.startswith(f"metrics.batch: cannot write {out / 'ade_by_type.png'}: Is a directory; ")
    assert err.endswith(f"the per-run results are kept in {out / 'runs'} (re-running the "
                        "command writes the tables)")
    kept = out / "runs" / "zebra_s000_cv.json"
    assert [p.name for p in (out / "runs").iterdir()] == [kept.name]
    mtime = kept.stat().st_mtime_ns
    (out / "ade_by_type.png").rmdir()
    (out / "runs.parquet").unlink()
    (out / "runs.parquet").mkdir()  # the final table in the way: refused before any run
    assert main([*TINY, "--seeds", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"metrics.batch: --out {out / 'runs.parquet'}: is a folder, expected a file name"
    assert kept.stat().st_mtime_ns == mtime
    (out / "runs.parquet").rmdir()
    assert main([*TINY, "--seeds", "0", "--out", str(out)]) == 0  # the run is not made again
    assert "0 ran, 0 failed, 1 skipped" in capsys.readouterr().out
    assert kept.stat().st_mtime_ns == mtime
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert files == ["ade_by_type.png", "latency.png", "predictions.parquet", "runs.parquet",
                     "runs/zebra_s000_cv.json", "safety.png", "summary.md"]
    modes = {f: oct(stat.S_IMODE((out / f).stat().st_mode)) for f in files}
    assert modes == {f: "0o644" for f in files}
