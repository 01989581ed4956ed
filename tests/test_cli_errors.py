"""Bad input everywhere: every outcome is success or one clear line with exit status 2.

Property-based (hypothesis): random scenario files (wrong types, NaN, inf, negative and huge
numbers, unknown keys) through the loader and `sim.generate`, and random `sim.generate` command
lines. `sim.generate`'s work (`run_jobs`) is replaced by a recorder here, so each example checks
the validation that runs before any simulation; test_faults.py runs the real thing.
Also: the run-folder rule (`--resume` / `--overwrite`) and outputs checked before work for
predictor.train, Social-LSTM, metrics.evaluate, metrics.replay, metrics.architecture and
metrics.study.run.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim.generate as gen
from sim.common.checked import CheckedError
from sim.scenario.spec import load_scenario_file

FAST = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def _numbers():
    return st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(min_value=1e4, max_value=1e13), st.integers(min_value=10**4, max_value=10**13),
        st.integers(min_value=-10**15, max_value=10**15),
        st.sampled_from([0, -1, 1e12, 1e9, -0.0, 2**31, 2**63]),
        st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=2))


_FIELDS = {
    "": ["duration_s", "step_length_s", "name", "bogus"],
    "demand": ["pedestrians_per_hour", "bicycles_per_hour", "vehicles_per_hour",
               "min_trip_distance_m", "ped_speed_dev", "ped_red_violation_window_s", "bogus"],
    "network": ["lanes", "speed_mps", "tls_cycle_s", "sidewalk_width_m", "generator"],
    "network.grid": ["number", "length_m", "attach_length_m"],
    "sumo": ["time_to_teleport_s", "lateral_resolution_m", "collision_action"],
    "tracker": ["dropout_prob", "sensor_range_m", "ped_pos_noise_m", "veh_heading_noise_rad",
                "bike_jerk_std_mps3", "max_missed_ticks", "reset_nis", "ukf_alpha", "ukf_kappa"],
}

_PAIRS = [(t, k) for t in sorted(_FIELDS) for k in _FIELDS[t]]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v) if abs(v) < 2**63 else f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(map(str, v)) + "]"
    return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'


@st.composite
def scenario_texts(draw) -> str:
    tables: dict[str, list[str]] = {}
    for _ in range(draw(st.integers(1, 4))):
        table, key = draw(st.sampled_from(_PAIRS))
        tables.setdefault(table, []).append(f"{key} = {_toml_value(draw(_numbers()))}")
    if "network.grid" in tables:
        tables.setdefault("network", []).insert(0, 'generator = "grid"')
    lines = []
    for table in sorted(tables, key=lambda t: (t != "", t)):
        if table:
            lines.append(f"[{table}]")
        seen = set()
        for line in tables[table]:
            key = line.split(" = ")[0]
            if key not in seen:  # TOML refuses duplicate keys: not what this test is about
                lines.append(line)
                seen.add(key)
    return "\n".join(lines) + "\n"


def _assert_finite(spec, where="") -> None:
    """Every number of an accepted spec is finite (NaN / inf never get through)."""
    import dataclasses

    for f in dataclasses.fields(spec):
        v = getattr(spec, f.name)
        if dataclasses.is_dataclass(v):
            _assert_finite(v, f"{where}{f.name}.")
        elif isinstance(v, float):
            assert math.isfinite(v), f"{where}{f.name} = {v}"


def _run_main(argv, monkeypatch) -> tuple[int, str, list]:
    calls = []
    monkeypatch.setattr(gen, "run_jobs", lambda jobs, workers=1, **_: calls.append(jobs) or [])
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = gen.main(argv)
        except SystemExit as e:  # argparse
            code = e.code
    return code, err.getvalue(), calls


def _assert_clear(code, stderr: str):
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code == 2, (code, stderr)
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr


@pytest.mark.slow
@FAST
@given(text=scenario_texts())
def test_random_scenario_files(tmp_path_factory, monkeypatch, text):
    folder = tmp_path_factory.mktemp("scen")
    path = folder / "random.toml"
    path.write_text(text)
    try:
        scenario = load_scenario_file(path)
    except CheckedError as e:
        assert "\n" not in str(e) and "random.toml" in str(e)
        scenario = None
    code, stderr, calls = _run_main(["--scenario", str(path), "--out", str(folder / "out"),
                                     "--no-progress"], monkeypatch)
    if scenario is None:
        _assert_clear(code, stderr)
        assert not calls
    else:
        assert code == 0 and stderr == "" and len(calls) == 1, stderr
        assert math.isfinite(scenario.duration_s) and scenario.duration_s <= 86400
        _assert_finite(scenario)
        for rate in ("pedestrians_per_hour", "bicycles_per_hour", "vehicles_per_hour"):
            assert 0 <= getattr(scenario.demand, rate) <= 36000


_ARG_VALUES = st.one_of(st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e9", "1e12", "abc",
                                         "", "2147483648", "5", "0.05", "urban_grid"]),
                        st.integers(-10**12, 10**12).map(str),
                        st.floats(allow_nan=True).map(repr))


@st.composite
def command_lines(draw) -> list[str]:
    argv = []
    for _ in range(draw(st.integers(0, 4))):
        flag = draw(st.sampled_from(["--seeds", "--duration", "--workers", "--scenario", "--net",
                                     "--backend", "--bogus"]))
        argv += [flag, draw(_ARG_VALUES)]
    return argv


@FAST
@given(argv=command_lines())
def test_random_command_lines(tmp_path_factory, monkeypatch, argv):
    out = tmp_path_factory.mktemp("cli") / "out"
    code, stderr, calls = _run_main(argv + ["--out", str(out), "--no-progress"], monkeypatch)
    if code == 0:
        (jobs,) = calls
        for job in jobs:
            assert 0 <= job.seed < 2**31
            assert job.duration_s is None or 0.1 <= job.duration_s <= 86400
    else:
        _assert_clear(code, stderr)
        assert not calls


@pytest.mark.parametrize("argv, needle", [
    (["--duration", "nan"], "--duration"), (["--duration", "inf"], "--duration"),
    (["--duration", "1e9"], "86400"), (["--duration", "-3"], "--duration"),
    (["--seeds", "-1"], "--seeds"), (["--seeds", "99999999999"], "2147483647"),
    (["--workers", "0"], "--workers"), (["--workers", "100000"], "--workers"),
    (["--scenario", "urban_grid", "--net", "x.net.xml"], "--net and --scenario"),
    (["--duration", "abc"], "--duration"),
])
def test_generate_flags(tmp_path, monkeypatch, argv, needle):
    code, stderr, calls = _run_main(argv + ["--out", str(tmp_path / "o")], monkeypatch)
    _assert_clear(code, stderr)
    assert needle in stderr and not calls


def test_scenario_rate_bound_in_message(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text("[demand]\npedestrians_per_hour = 1e12\n")
    with pytest.raises(CheckedError, match=r"pedestrians_per_hour: must be <= 36000"):
        load_scenario_file(path)


# ----------------------------------------------------------------------------- run folders

def _py(*args, timeout=120) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env)


@pytest.fixture()
def other_run(tmp_path) -> Path:
    """A run folder that some training command made (its log must survive)."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text('{"iteration": 1}\n')
    return run


def test_check_run_dir_rules(tmp_path, other_run):
    from sim.common.outputs import OutputError, check_run_dir

    with pytest.raises(OutputError, match="--resume continues it, --overwrite replaces it"):
        check_run_dir(other_run, resume=False, overwrite=False)
    with pytest.raises(OutputError, match="exclude each other"):
        check_run_dir(other_run, resume=True, overwrite=True)
    assert check_run_dir(other_run, resume=True, overwrite=False) == other_run
    assert check_run_dir(tmp_path / "new", resume=False, overwrite=False).is_dir()


@pytest.mark.sumo
def test_train_refuses_an_existing_run(tiny_dataset, other_run):
    r = _py("predictor.train", "--data", tiny_dataset, "--out", other_run, "--iterations", 1,
            "--val-seeds", 1, "--test-seeds", 9, "--device", "cpu", "--no-progress")
    assert r.returncode == 2 and "already holds a run" in r.stderr and "--overwrite" in r.stderr
    assert (other_run / "metrics.jsonl").read_text() == '{"iteration": 1}\n'


@pytest.mark.sumo
def test_social_lstm_refuses_an_existing_run(tiny_dataset, other_run):
    args = ("predictor.baselines.social_lstm", "--data", tiny_dataset, "--train-seeds", 0,
            "--out", other_run, "--epochs", 1, "--max-windows", 8)
    r = _py(*args)
    assert r.returncode == 2 and "already holds a run" in r.stderr
    assert (other_run / "metrics.jsonl").read_text() == '{"iteration": 1}\n'
    r = _py(*args, "--overwrite", timeout=300)
    assert r.returncode == 0, r.stderr
    assert (other_run / "model.pt").is_file()


@pytest.mark.sumo
@pytest.mark.parametrize("tool", ["evaluate", "replay", "architecture", "study",
                                  "train", "social_lstm"])
def test_outputs_checked_before_work(tiny_dataset, tmp_path, tool):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    bad = blocker / "sub"
    args = {
        "evaluate": ("metrics.evaluate", "--data", tiny_dataset, "--split", "all",
                     "--predictors", "cv", "--out", bad),
        "replay": ("metrics.replay", "--data", tiny_dataset, "--shard", "urban_grid_s000",
                   "--rrd", tmp_path),  # a folder where the .rrd file should go
        "architecture": ("metrics.architecture", "--device", "cpu", "--out", bad),
        "study": ("metrics.study.run", "--out", bad),
        "train": ("predictor.train", "--data", tiny_dataset, "--out", bad, "--iterations", 1,
                  "--val-seeds", 1, "--test-seeds", 9, "--device", "cpu"),
        "social_lstm": ("predictor.baselines.social_lstm", "--data", tiny_dataset,
                        "--train-seeds", 0, "--out", bad),
    }[tool]
    r = _py(*args)
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert ("is a file" in last or "is a folder" in last) and "Traceback" not in r.stderr


@FAST
@given(pair=st.sampled_from(_PAIRS), value=_numbers())
def test_one_random_field(tmp_path_factory, pair, value):
    """One field set to a random value: refused naming that field, or accepted within the
    documented bounds (rates <= 36000 / h, durations <= 86400 s, every number finite)."""
    from sim.scenario.spec import MAX_DURATION_S, MAX_RATE_PER_HOUR

    table, key = pair
    body = f"{key} = {_toml_value(value)}\n"
    if table == "network.grid":
        text = f'[network]\ngenerator = "grid"\n[{table}]\n{body}'
    elif table == "network":
        text = f"[network]\n{body}" + ('generator = "grid"\n' if key != "generator" else "")
    else:
        text = f"[{table}]\n{body}" if table else body
    path = tmp_path_factory.mktemp("one") / "one.toml"
    path.write_text(text)
    try:
        scenario = load_scenario_file(path)
    except CheckedError as e:
        dotted = f"{table}.{key}" if table else key
        assert "\n" not in str(e) and "one.toml" in str(e)
        assert dotted in str(e) or "invalid TOML" in str(e), str(e)
        return
    _assert_finite(scenario)
    assert scenario.duration_s <= MAX_DURATION_S
    assert scenario.sumo.time_to_teleport_s <= MAX_DURATION_S
    for rate in ("pedestrians_per_hour", "bicycles_per_hour", "vehicles_per_hour"):
        assert 0 <= getattr(scenario.demand, rate) <= MAX_RATE_PER_HOUR
    _assert_within_bounds(scenario.tracker)


def _assert_within_bounds(config) -> None:
    """Every field of an accepted config lies within its documented upper bound."""
    import dataclasses

    for f in dataclasses.fields(config):
        assert "le" in f.metadata or "lt" in f.metadata, f"{f.name} has no upper bound"
        value = getattr(config, f.name)
        assert value <= f.metadata.get("le", math.inf) and value < f.metadata.get("lt", math.inf)


# ----------------------------------------------------------------------------- issue 25

@pytest.mark.parametrize("argv, needle", [
    (["--seeds", "0,,1"], "empty item in '0,,1'"), (["--seeds", "0,"], "empty item"),
    (["--seeds", "3..1"], "needs A <= B"), (["--seeds", "0..999999999"], "at most 10000 seeds"),
    (["--seeds", "0..2147483648"], "2147483647"), (["--seeds", "1.5"], "not an integer"),
])
def test_generate_seed_lists(tmp_path, monkeypatch, argv, needle):
    import time

    t0 = time.perf_counter()
    code, stderr, calls = _run_main(argv + ["--out", str(tmp_path / "o")], monkeypatch)
    assert time.perf_counter() - t0 < 2.0  # checked before a range is expanded
    _assert_clear(code, stderr)
    assert needle in stderr and not calls


_SEED_TOKENS = st.one_of(
    st.text(alphabet="0123456789,.-+ x", max_size=12),
    st.tuples(st.integers(-5, 10**10), st.integers(-5, 10**10)).map(lambda ab: f"{ab[0]}..{ab[1]}"),
    st.integers(-10, 10**12).map(str))


@FAST
@given(tokens=st.lists(_SEED_TOKENS, max_size=4))
def test_seed_parser_is_bounded_and_agrees_with_a_plain_reading(tokens):
    """Any seed list parses to distinct seeds in 0..MAX_SEED, at most MAX_SEEDS of them, in
    well under a second, or is one line naming the flag."""
    import time

    from sim.common.seeds import MAX_SEED, MAX_SEEDS, SeedListError, parse_seeds

    t0 = time.perf_counter()
    try:
        seeds = parse_seeds(tokens, flag="--x")
    except SeedListError as e:
        assert str(e).startswith("--x: ") and "\n" not in str(e)
        return
    finally:
        assert time.perf_counter() - t0 < 0.5
    assert seeds and len(seeds) == len(set(seeds)) <= MAX_SEEDS
    assert all(0 <= s <= MAX_SEED for s in seeds)
    plain = []  # the same list read the simple (quadratic) way, on what was accepted
    for piece in " ".join(tokens).replace(",", " ").split():
        a, _, b = piece.partition("..")
        plain += [s for s in range(int(a), int(b or a) + 1) if s not in plain]
    assert seeds == plain


@pytest.mark.parametrize("module, flag", [
    ("sim.generate", "--seeds"), ("metrics.demo", "--seeds"), ("metrics.evaluate", "--val-seeds"),
    ("metrics.pedestrian_models", "--seeds"), ("metrics.tracker_consistency", "--seeds"),
    ("predictor.train", "--test-seeds"), ("metrics.study.run", "--model-seeds"),
])
@pytest.mark.parametrize("value", ["0..999999999", "0,,1", "-1"])
def test_every_seed_option_refuses_at_once(module, flag, value, capsys):
    """Every command's seed option goes through sim.common.seeds: refused before any work,
    with exit status 2 and a line naming the option (`metrics.study --model-seeds -1` too)."""
    import importlib
    import time

    main = importlib.import_module(module).main
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as e:
        main([f"{flag}={value}"])
    assert e.value.code == 2 and time.perf_counter() - t0 < 2.0
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{flag}: " in last and "Traceback" not in last


def test_batch_seed_list_refused_at_once(tmp_path, capsys):
    from metrics.closed_loop.batch import main

    assert main(["--seeds", "0..999999999", "--out", str(tmp_path / "o")]) == 2
    assert "at most 10000 seeds" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_study_config_refuses_negative_seeds():
    from metrics.study.run import StudyConfig

    with pytest.raises(ValueError, match="model_seeds: seeds must be in 0..2147483647, got -1"):
        StudyConfig(model_seeds=(-1,))


@pytest.mark.parametrize("key, value, bound", [
    ("ped_pos_noise_m", "1e12", "<= 10.0"), ("veh_heading_noise_rad", "1e9", "<= 3.14159"),
    ("sensor_range_m", "1e9", "<= 10000.0"), ("max_missed_ticks", "10000000", "<= 600"),
    ("bike_jerk_std_mps3", "1e6", "<= 100.0"), ("ukf_alpha", "2.0", "<= 1"),
])
def test_generate_refuses_tracker_settings_above_their_bound(tmp_path, monkeypatch, key, value,
                                                             bound):
    path = tmp_path / "noisy.toml"
    path.write_text(f"[tracker]\n{key} = {value}\n")
    code, stderr, calls = _run_main(["--scenario", str(path), "--out", str(tmp_path / "o")],
                                    monkeypatch)
    _assert_clear(code, stderr)
    assert f"noisy.toml: tracker.{key}: must be {bound}" in stderr and not calls


@pytest.mark.parametrize("content", [b"", b"# nothing here\n", b"\x7fELF\x02\x01\x01\xff\xfe"])
def test_generate_refuses_an_empty_or_binary_scenario_naming_it(tmp_path, monkeypatch, content):
    path = tmp_path / "empty_file.toml"
    path.write_bytes(content)
    code, stderr, calls = _run_main(["--scenario", str(path), "--out", str(tmp_path / "o")],
                                    monkeypatch)
    _assert_clear(code, stderr)
    assert "empty_file.toml: " in stderr and "codec" not in stderr and not calls
    assert not (tmp_path / "o").exists()  # no empty_file_s000


@pytest.mark.slow
def test_scenario_cannot_make_sumo_or_netgenerate_write_outside_out(tmp_path):
    """`sumo.extra_args = ["--fcd-output", ...]` and `network.extra_args =
    ["--plain-output-prefix", ...]` are refused before anything runs (the real command, in a
    subprocess): exit 2, one line naming the file and the field, and no file appears."""
    target = tmp_path / "elsewhere"
    target.mkdir()
    for table, option in [("sumo", "--fcd-output"), ("network", "--plain-output-prefix")]:
        path = tmp_path / f"{table}.toml"
        gen = 'generator = "grid"\n' if table == "network" else ""
        path.write_text(f'[{table}]\n{gen}extra_args = ["{option}", "{target / "evil"}"]\n')
        r = _py("sim.generate", "--scenario", path, "--out", tmp_path / "out", "--duration", 5,
                "--no-progress", timeout=300)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert f"{table}.toml: {table}.extra_args[0]: '{option}' is not an allowed" in lines[0]
    assert not list(target.iterdir()) and not (tmp_path / "out").exists()
