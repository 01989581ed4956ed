"""Scenario TOML loading and validation (no SUMO needed)."""

import dataclasses
import os
import textwrap

import pytest

from sim.scenario import spec as sc
from sim.scenario.spec import (
    DEFAULT_SCENARIO,
    DemandSpec,
    NetworkSpec,
    Scenario,
    ScenarioError,
    die_on_scenario_error,
    list_scenarios,
    load_scenario,
    scenario_for_net,
)
from sim.tracking.config import TRACKER_DEFAULT, TrackerConfig


def _write(tmp_path, text: str, name: str = "x.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _error_line(path) -> str:
    with pytest.raises(ScenarioError) as info:
        sc.load_scenario_file(path)
    line = str(info.value)
    assert "\n" not in line
    return line


def test_builtin_scenarios_load():
    names = list_scenarios()
    assert DEFAULT_SCENARIO in names
    assert len(names) >= 3
    generators = set()
    for name in names:
        s = load_scenario(name)
        assert s.name == name and s.step_length_s == 0.1 and s.duration_s > 0
        generators.add(s.network.generator)
    assert len(generators) >= 3  # distinct topologies


def test_default_scenario_is_a_signalised_grid_with_vru_infrastructure():
    s = load_scenario(DEFAULT_SCENARIO)
    net = s.network
    assert net.generator == "grid" and net.grid.number == 3
    assert net.sidewalks and net.crossings and net.bike_lanes and net.traffic_lights == "all"
    assert s.demand.pedestrians_per_hour > 0 and s.demand.bicycles_per_hour > 0


def test_unknown_key_names_file_and_field(tmp_path):
    path = _write(tmp_path, """
        [demand]
        bicycles_per_hr = 3
    """)
    line = _error_line(path)
    assert line.startswith(f"{path}: demand.bicycles_per_hr: unknown key")


def test_unknown_nested_key(tmp_path):
    path = _write(tmp_path, """
        [network]
        generator = "grid"
        [network.grid]
        nmber = 3
    """)
    assert "network.grid.nmber: unknown key" in _error_line(path)


def test_wrong_type_names_field(tmp_path):
    path = _write(tmp_path, """
        [demand]
        pedestrians_per_hour = "many"
    """)
    line = _error_line(path)
    assert line == f"{path}: demand.pedestrians_per_hour: must be float, got str 'many'"


def test_bool_is_not_a_number(tmp_path):
    path = _write(tmp_path, "duration_s = true\n")
    assert "duration_s: must be float, got bool True" in _error_line(path)


def test_negative_rate(tmp_path):
    path = _write(tmp_path, """
        [demand]
        bicycles_per_hour = -3
    """)
    assert _error_line(path) == f"{path}: demand.bicycles_per_hour: must be >= 0, got -3"


def test_missing_net_file(tmp_path):
    path = _write(tmp_path, """
        [network]
        net_file = "nowhere.net.xml"
    """)
    line = _error_line(path)
    assert line.startswith(f"{path}: network.net_file: file not found")
    assert str(tmp_path / "nowhere.net.xml") in line


def test_net_file_relative_to_toml_folder(tmp_path):
    (tmp_path / "nets").mkdir()
    (tmp_path / "nets" / "a.net.xml").write_text("<net/>")
    path = _write(tmp_path, """
        [network]
        net_file = "nets/a.net.xml"
    """)
    s = sc.load_scenario_file(path)
    assert s.network.net_file == (tmp_path / "nets" / "a.net.xml").resolve()
    assert s.network.generator == ""


def test_step_length_must_be_a_tenth(tmp_path):
    path = _write(tmp_path, "step_length_s = 0.05\n")
    assert "step_length_s: must be >= 0.1, got 0.05" in _error_line(path)


def test_bad_choice_and_table_type(tmp_path):
    path = _write(tmp_path, """
        [network]
        generator = "hexagon"
    """)
    assert "network.generator: must be one of" in _error_line(path)
    path = _write(tmp_path, "demand = 3\n", "y.toml")
    assert "demand: must be a table, got int" in _error_line(path)


def test_generator_table_must_match(tmp_path):
    path = _write(tmp_path, """
        [network]
        generator = "grid"
        [network.spider]
        arms = 4
    """)
    assert "network.spider: only valid with generator = 'spider'" in _error_line(path)


def test_plain_network_reference_errors(tmp_path):
    path = _write(tmp_path, """
        [network]
        generator = "netconvert"
        [[network.plain.nodes]]
        id = "A"
        x_m = 0
        y_m = 0
        [[network.plain.nodes]]
        id = "B"
        x_m = 100
        y_m = 0
        [[network.plain.edges]]
        id = "AB"
        from_node = "A"
        to_node = "C"
    """)
    assert "network.plain.edges[0].to_node: unknown node 'C'" in _error_line(path)


def test_plain_element_field_error_is_indexed(tmp_path):
    path = _write(tmp_path, """
        [network]
        generator = "netconvert"
        [[network.plain.nodes]]
        id = "A"
        x_m = "west"
        y_m = 0
    """)
    assert "network.plain.nodes[0].x_m: must be float" in _error_line(path)


def test_invalid_toml_syntax(tmp_path):
    path = _write(tmp_path, "name = \n")
    assert _error_line(path).startswith(f"{path}: invalid TOML")


def test_unknown_builtin_lists_choices():
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'.*urban_grid"):
        load_scenario("nope")


def test_die_on_scenario_error_prints_one_line_and_exits_2(tmp_path, capsys):
    path = _write(tmp_path, "[demand]\nvehicles_per_hour = -1\n")
    with pytest.raises(SystemExit) as info, die_on_scenario_error():
        sc.load_scenario_file(path)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err == f"error: {path}: demand.vehicles_per_hour: must be >= 0, got -1\n"


def test_cli_lists_and_validates(tmp_path, capsys):
    assert sc.main([]) == 0
    assert DEFAULT_SCENARIO in capsys.readouterr().out
    bad = _write(tmp_path, "duration_s = -5\n")
    with pytest.raises(SystemExit) as info:
        sc.main([str(bad)])
    assert info.value.code == 2
    assert "duration_s: must be > 0, got -5" in capsys.readouterr().err


def test_code_construction_validates_too():
    with pytest.raises(ScenarioError, match="^bicycles_per_hour: must be >= 0, got -3$"):
        DemandSpec(bicycles_per_hour=-3)
    with pytest.raises(ScenarioError, match="set exactly one of net_file or generator"):
        NetworkSpec()
    assert DemandSpec(vehicles_per_hour=5).vehicles_per_hour == 5.0  # int coerced to float


def test_tracker_table_fills_the_tracker_config(tmp_path):
    assert load_scenario(DEFAULT_SCENARIO).tracker.__class__ is TrackerConfig
    assert Scenario(name="x").tracker == TRACKER_DEFAULT
    path = _write(tmp_path, """
        [tracker]
        ped_pos_noise_m = 0.25
        dropout_prob = 0
        max_missed_ticks = 3
    """)
    t = sc.load_scenario_file(path).tracker
    assert (t.ped_pos_noise_m, t.dropout_prob, t.max_missed_ticks) == (0.25, 0.0, 3)
    assert isinstance(t.dropout_prob, float)  # int coerced, so meta.json writes 0.0
    assert t == dataclasses.replace(TRACKER_DEFAULT, ped_pos_noise_m=0.25, dropout_prob=0.0,
                                    max_missed_ticks=3)


def test_tracker_table_errors_name_file_and_field(tmp_path):
    path = _write(tmp_path, "[tracker]\ndropout_prob = 1.0\n")
    assert _error_line(path) == f"{path}: tracker.dropout_prob: must be < 1, got 1.0"
    path = _write(tmp_path, "[tracker]\nmax_missed_ticks = 2.5\n")
    assert _error_line(path) == f"{path}: tracker.max_missed_ticks: must be int, got float 2.5"
    path = _write(tmp_path, "[tracker]\nreset_nis = inf\n")
    assert _error_line(path) == f"{path}: tracker.reset_nis: must be finite, got inf"
    path = _write(tmp_path, "[tracker]\nped_noise_m = 0.1\n")
    line = _error_line(path)
    assert line.startswith(f"{path}: tracker.ped_noise_m: unknown key (valid: ped_pos_noise_m,")
    with pytest.raises(ScenarioError, match="^dropout_prob: must be < 1, got 1.0$"):
        TrackerConfig(dropout_prob=1.0)


def test_scenario_for_net(tmp_path):
    net = tmp_path / "my city.net.xml"
    net.write_text("<net/>")
    s = scenario_for_net(net)
    assert s.network.net_file == net.resolve() and s.name == "my_city"
    assert s.demand == sc.DEFAULT_DEMAND
    with pytest.raises(ScenarioError, match="^--net: network.net_file: file not found"):
        scenario_for_net(tmp_path / "missing.net.xml")


def test_content_hash_tracks_fields_and_net_bytes(tmp_path):
    base = load_scenario(DEFAULT_SCENARIO)
    assert base.content_hash() == load_scenario(DEFAULT_SCENARIO).content_hash()
    changed = dataclasses.replace(base, demand=DemandSpec(pedestrians_per_hour=1.0))
    assert changed.content_hash() != base.content_hash()
    net = tmp_path / "a.net.xml"
    net.write_text("<net/>")
    h1 = scenario_for_net(net).content_hash()
    net.write_text("<net version='2'/>")
    assert scenario_for_net(net).content_hash() != h1


def test_relative_display_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.mkdir("scen")
    _write(tmp_path / "scen", "[sumo]\nlateral_resolution_m = 0\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario("scen/x.toml")
    assert str(info.value) == "scen/x.toml: sumo.lateral_resolution_m: must be > 0, got 0"


def test_scenario_name_validation():
    with pytest.raises(ScenarioError, match="^name: must be a non-empty name"):
        Scenario(name="a b")


def test_scenario_for_net_name_drops_every_suffix(tmp_path):
    from sim.scenario.spec import scenario_for_net

    for name in ("bad_hersfeld.net.xml.gz", "bad_hersfeld.net.xml", "bad_hersfeld.xml"):
        (tmp_path / name).write_text("<net/>")
        assert scenario_for_net(tmp_path / name).name == "bad_hersfeld"


# ----------------------------------------------------------------------------- issue 25

@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n"])
def test_empty_file_is_refused_naming_it(tmp_path, text):
    path = _write(tmp_path, text, name="empty_file.toml")
    assert _error_line(path).startswith(f"{path}: empty scenario file")


def test_binary_file_is_refused_naming_it(tmp_path):
    path = tmp_path / "bin.toml"
    path.write_bytes(b"name = 'x'\n\x7fELF\x02\x01\x01\x00\xf0\x9f\xff\x00")
    line = _error_line(path)
    assert line.startswith(f"{path}: not a TOML text file: byte 19 is not UTF-8")
    assert "codec" not in line


@pytest.mark.parametrize("table, args, field, needle", [
    ("sumo", ["--fcd-output", "/tmp/evil.xml"], "sumo.extra_args[0]", "'--fcd-output' is not"),
    ("sumo", ["--fcd-output=/tmp/evil.xml"], "sumo.extra_args[0]", "'--fcd-output' is not"),
    ("sumo", ["--no-warnings", "--output-prefix", "x"], "sumo.extra_args[1]", "--output-prefix"),
    ("sumo", ["-c", "evil.sumocfg"], "sumo.extra_args[0]", "'-c' is not"),
    ("sumo", ["--save-configuration", "a.cfg"], "sumo.extra_args[0]", "--save-configuration"),
    ("sumo", ["--log", "a.log"], "sumo.extra_args[0]", "'--log' is not"),
    ("sumo", ["--seed", "3"], "sumo.extra_args[0]", "set the command's --seeds instead"),
    ("sumo", ["--lateral-resolution", "0.5"], "sumo.extra_args[0]",
     "set sumo.lateral_resolution_m instead"),
    ("sumo", ["--scale"], "sumo.extra_args[0]", "needs a value"),
    ("sumo", ["--no-warnings", "evil.xml"], "sumo.extra_args[1]", "takes true or false"),
    ("sumo", ["evil.xml"], "sumo.extra_args[0]", "expected an option"),
    ("network", ["--plain-output-prefix", "/tmp/evil"], "network.extra_args[0]",
     "'--plain-output-prefix' is not an allowed netgenerate option"),
    ("network", ["-o", "/tmp/evil.net.xml"], "network.extra_args[0]", "'-o' is not"),
    ("network", ["--output-file", "/tmp/e.net.xml"], "network.extra_args[0]", "--output-file"),
    ("network", ["--tls.guess.threshold", "40", "--junctions.join-output", "j.xml"],
     "network.extra_args[2]", "--junctions.join-output"),
    ("network", ["--default.lanenumber", "3"], "network.extra_args[0]", "set network.lanes"),
    ("network", ["--ramps.guess"], "network.extra_args[0]", "not an allowed netgenerate"),
])
def test_extra_args_allow_list_refuses_with_file_and_field(tmp_path, table, args, field, needle):
    quoted = ", ".join(f'"{a}"' for a in args)
    gen = 'generator = "grid"\n' if table == "network" else ""
    path = _write(tmp_path, f"[{table}]\n{gen}extra_args = [{quoted}]\n")
    line = _error_line(path)
    assert line.startswith(f"{path}: {field}: ") and needle in line, line


def test_extra_args_allow_list_accepts_the_documented_options(tmp_path):
    for table, args in [("sumo", ["--no-warnings", "true"]), ("sumo", ["--no-warnings"]),
                        ("sumo", ["--time-to-teleport.highways=-1", "--scale", "-1"]),
                        ("network", ["--tls.guess.threshold", "40"]),
                        ("network", ["--default.junctions.type", "right_before_left"])]:
        quoted = ", ".join(f'"{a}"' for a in args)
        gen = 'generator = "grid"\n' if table == "network" else ""
        scenario = sc.load_scenario_file(_write(tmp_path, f"[{table}]\n{gen}extra_args = "
                                                          f"[{quoted}]\n"))
        assert getattr(scenario, table).extra_args == tuple(args)
    # netconvert's own options pass with generator = "netconvert", not with netgenerate
    with pytest.raises(ScenarioError, match="'--ramps.guess' is not an allowed netgenerate"):
        NetworkSpec(generator="grid", extra_args=("--ramps.guess",))
    with pytest.raises(ScenarioError, match=r"^extra_args\[0\]: '--fcd-output' is not"):
        sc.SumoSpec(extra_args=("--fcd-output", "x.xml"))


def _range_text(checks: dict) -> str:
    """A field's bounds as docs/scenarios.md writes them: '[0, 10]', '(0, 1]', '[0, pi]'."""
    import math

    def num(x):
        if x == math.pi:
            return "pi"
        return str(int(x)) if float(x).is_integer() else f"{x:g}"

    lo = f"[{num(checks['ge'])}" if "ge" in checks else f"({num(checks['gt'])}"
    hi = f"{num(checks['le'])}]" if "le" in checks else f"{num(checks['lt'])})"
    return f"{lo}, {hi}"


def test_docs_tracker_table_shows_every_bound():
    """Every TrackerConfig field is in the [tracker] table of docs/scenarios.md with the range
    the code checks."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    section = doc.split("## `[tracker]`")[1].split("\n## ")[0]
    documented = {}
    for keys, ranges in re.findall(r"^\| (`[^|]+) \| ([^|]+) \| [^|]+ \| [^|]+ \|$", section, re.M):
        names = []
        for key in re.findall(r"`([^`]+)`", keys):
            m = re.fullmatch(r"\{ped,bike,veh\}_(\w+)", key)
            names += [f"{p}_{m.group(1)}" for p in ("ped", "bike", "veh")] if m else [key]
        parts = re.findall(r"[\[(][^\])]*[\])]", ranges)
        for i, name in enumerate(names):
            documented[name] = parts[i] if len(parts) == len(names) else parts[0]
    fields = {f.name: _range_text(f.metadata) for f in dataclasses.fields(TrackerConfig)}
    assert documented == fields


@pytest.mark.parametrize("section, classes", [
    ("## Top level", ("Scenario",)), ("## `[demand]`", ("DemandSpec",)),
    ("## `[sumo]`", ("SumoSpec",)),
    ("## `[network]`", ("NetworkSpec", "GridSpec", "SpiderSpec", "RandSpec", "EdgeSpec",
                        "CrossingSpec", "ConnectionSpec")),
])
def test_docs_scenario_tables_show_every_numeric_bound(section, classes):
    """Each bounded number of the scenario format is documented with the range the code checks,
    in a table's type column (`| float in (0, 20] |`) or beside its key (`` `x` (in [0, 5000]``)."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    text = doc.split(section)[1].split("\n## ")[0]
    missing = []
    for cls in classes:
        for f in dataclasses.fields(getattr(sc, cls)):
            if not {"ge", "gt"} & set(f.metadata) or f.metadata.get("ge") == f.metadata.get("le"):
                continue  # unbounded, or a constant (step_length_s must be 0.1)
            r = re.escape(_range_text(f.metadata))
            in_table = rf"`{f.name}`[^|\n]*?\| (int|float) in {r} \|"
            beside_key = rf"`{f.name}`(, `\w+`)* \((int )?in {r}"
            if not re.search(f"{in_table}|{beside_key}", text):
                missing.append(f"{cls}.{f.name} {_range_text(f.metadata)}")
    assert not missing
