"""hil_runtime.config: load, --set overrides, and validation of everything before start.

Plugins are small fakes (tests/unit/fake_plugins.py) registered temporarily, so these
tests do not depend on the real observer/controller/plant modules.
"""

from __future__ import annotations

import copy
import importlib.util
import sys
from pathlib import Path

import pytest
import yaml

from hil_runtime import config as config_mod
from hil_runtime import registry
from hil_runtime.config import apply_override, config_reference, load_config
from hil_runtime.errors import ConfigError

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
CONFIGS = ROOT / "tests" / "files" / "configs"
GOOD = CONFIGS / "good.yaml"
DBC = ROOT / "dbc" / "gearbox.dbc"
FAKE_MODULE = "hil_test_fake_plugins"


@pytest.fixture(autouse=True)
def fake_plugins(monkeypatch):
    spec = importlib.util.spec_from_file_location(FAKE_MODULE, HERE / "fake_plugins.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, FAKE_MODULE, module)  # before exec: dataclasses look it up
    spec.loader.exec_module(module)
    for table, name, cls in [
        (registry.OBSERVERS, "fake_obs", "FakeObserver"),
        (registry.OBSERVERS, "fake_obs_wrong", "FakeObserverWrongInput"),
        (registry.OBSERVERS, "no_params", "NoParams"),
        (registry.CONTROLLERS, "fake_ctl", "FakeController"),
        (registry.CONTROLLERS, "fake_ctl_wrong", "FakeControllerWrongOutput"),
        (registry.CONTROLLERS, "fake_ctl_cont", "FakeContinuousController"),
        (registry.PLANTS, "fake_plant", "FakePlant"),
        (registry.PLANTS, "fake_plant_wrong", "FakePlantWrongInput"),
    ]:
        monkeypatch.setitem(table, name, f"{FAKE_MODULE}:{cls}")
    return module


@pytest.fixture
def good_raw():
    raw = yaml.safe_load(GOOD.read_text())
    raw["dbc"] = str(DBC)  # absolute, so the copy can live in tmp_path
    return raw


def write(tmp_path, raw, name="rig.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    return p


def problems(path, overrides=()) -> list[str]:
    with pytest.raises(ConfigError) as err:
        load_config(path, overrides)
    return err.value.problems


def variant(tmp_path, good_raw, edit) -> list[str]:
    raw = copy.deepcopy(good_raw)
    edit(raw)
    p = write(tmp_path, raw)
    return [line.removeprefix(f"{p}: ") for line in problems(p)]


# ----------------------------------------------------------------------------- happy path


def test_good_config(fake_plugins):
    cfg = load_config(GOOD)
    assert cfg.path == GOOD and cfg.rig == "gearbox"
    assert cfg.dbc_path == DBC.resolve() and cfg.dbc_path.is_absolute()
    assert cfg.db.get_message_by_name("ValveCommand").frame_id == 0x0A0
    assert cfg.bus.interface == "virtual" and cfg.bus.bitrate == 1_000_000 and cfg.bus.can_filters is True
    assert cfg.loop.rate_hz == 1000.0 and cfg.loop.period_s == pytest.approx(1e-3) and cfg.loop.spin_s == pytest.approx(50e-6)
    f = cfg.frames
    assert f.position.message == "ActuatorPosition" and f.position.signal == "Position"
    assert f.position.period_s == pytest.approx(1e-3) and f.position.timeout_s == pytest.approx(10e-3)
    assert f.command.period_s == pytest.approx(1e-3)
    assert f.setpoint.period_s == pytest.approx(20e-3) and f.setpoint.enable_signal == "Enable"
    assert f.status.period_s == pytest.approx(10e-3)
    assert f.estimate.period_s == pytest.approx(20e-3)  # period_ms override beats the DBC's 10 ms
    assert f.truth.messages == ["SimTruthPressure", "SimTruthMotion"]
    assert f.truth.periods_s == {"SimTruthPressure": pytest.approx(0.01), "SimTruthMotion": pytest.approx(0.01)}
    assert f.max_delta_counter == 1
    assert cfg.safe_state == {"Solenoid1": 0.0, "Solenoid2": 0.0}
    assert cfg.command_signals == ("Solenoid1", "Solenoid2")
    assert cfg.observer.cls is fake_plugins.FakeObserver and cfg.observer.type == "fake_obs"
    assert isinstance(cfg.observer.params, fake_plugins.FakeObserverParams)
    assert cfg.observer.params.supply_pressure_bar == 9.5 and cfg.observer.params.position_noise_mm == 0.01
    assert cfg.controller.cls is fake_plugins.FakeController and cfg.controller.params.deadband_mm == 0.3
    assert cfg.controller.params.gear_positions_mm == [-12.0, 0.0, 12.0]
    assert cfg.plant.cls is fake_plugins.FakePlant and cfg.plant.params.stroke_mm == 12.0
    assert cfg.ecu.seed == 7 and cfg.ecu.command_timeout_s == pytest.approx(0.02)
    assert cfg.ecu.start_position_m == pytest.approx(-0.012)
    assert cfg.logging.frame_format == "asc" and cfg.logging.flush_interval_s == 0.5
    assert 0.2 < cfg.busload.total < 0.25  # ≈ 22 % at 1 Mbit/s
    assert cfg.raw["observer"]["type"] == "fake_obs"


def test_defaults_and_optional_sections(tmp_path, good_raw):
    raw = copy.deepcopy(good_raw)
    for key in ("bus", "loop", "ecu", "logging", "plant"):
        del raw[key]
    del raw["frames"]["truth"]
    raw["bus"] = {"interface": "virtual"}
    cfg = load_config(write(tmp_path, raw))
    assert cfg.bus.channel == "can0" and cfg.bus.bitrate == 1_000_000 and cfg.bus.busload_limit == 0.7
    assert cfg.loop.rate_hz == 1000.0 and cfg.ecu.command_timeout_ms == 20.0 and cfg.logging.dir == "hil-logs"
    assert cfg.frames.truth is None and cfg.plant is None
    # one command per control tick: the command period follows the loop rate
    assert cfg.frames.command.period_s == pytest.approx(1.0 / cfg.loop.rate_hz)


def test_setpoint_enable_signal_is_required(tmp_path, good_raw):
    # without an enable signal the daemon could never be re-armed after SAFE
    raw = copy.deepcopy(good_raw)
    del raw["frames"]["setpoint"]["enable_signal"]
    with pytest.raises(ConfigError) as ei:
        load_config(write(tmp_path, raw))
    assert "frames.setpoint.enable_signal: required key is missing" in str(ei.value)


def test_daemon_frame_roles_are_required(tmp_path, good_raw):
    raw = copy.deepcopy(good_raw)
    for role in ("setpoint", "status", "estimate"):
        del raw["frames"][role]
    with pytest.raises(ConfigError) as ei:
        load_config(write(tmp_path, raw))
    for role in ("setpoint", "status", "estimate"):
        assert f"frames.{role}: required key is missing" in str(ei.value)


def test_dbc_path_relative_to_yaml_directory(tmp_path, good_raw):
    (tmp_path / "sub").mkdir()
    (tmp_path / "dbc").mkdir()
    (tmp_path / "dbc" / "rig.dbc").write_text(DBC.read_text())
    raw = copy.deepcopy(good_raw)
    raw["dbc"] = "../dbc/rig.dbc"
    cfg = load_config(write(tmp_path / "sub", raw))
    assert cfg.dbc_path == (tmp_path / "dbc" / "rig.dbc").resolve()


# ----------------------------------------------------------------------------- overrides


def test_overrides_applied(fake_plugins):
    cfg = load_config(GOOD, ["loop.rate_hz=100", "bus.interface=virtual", "bus.channel=vcan0",
                             "observer.params.position_noise_mm=0.05", "frames.max_delta_counter=3",
                             "logging.signals=false", "frames.status.period_ms=50"])
    assert cfg.loop.rate_hz == 100.0 and cfg.bus.channel == "vcan0"
    assert cfg.observer.params.position_noise_mm == 0.05 and cfg.frames.max_delta_counter == 3
    assert cfg.logging.signals is False and cfg.frames.status.period_s == pytest.approx(0.05)
    assert cfg.raw["loop"]["rate_hz"] == 100


def test_override_selects_plugin(fake_plugins):
    cfg = load_config(GOOD, ["controller.type=fake_ctl_cont", "controller.params={}"])
    assert cfg.controller.cls is fake_plugins.FakeContinuousController


def test_override_creates_missing_mappings():
    raw = {"rig": "x"}
    apply_override(raw, "a.b.c=[1, 2]")
    apply_override(raw, "a.b.d={k: v}")
    apply_override(raw, "e=")
    assert raw == {"rig": "x", "a": {"b": {"c": [1, 2], "d": {"k": "v"}}}, "e": None}


@pytest.mark.parametrize("bad", ["loop.rate_hz", "=3", ".x=1", "a..b=1", "loop.=1"])
def test_malformed_override(bad):
    errs = problems(GOOD, [bad])
    assert errs == [f"{GOOD}: --set {bad!r}: malformed override, expected dotted.key=value (e.g. loop.rate_hz=100)"]


def test_override_through_scalar_and_bad_yaml_value():
    errs = problems(GOOD, ["rig.name=x", "loop.rate_hz=[1, 2"])
    assert errs[0] == f"{GOOD}: --set 'rig.name=x': rig is a str, not a mapping"
    assert errs[1].startswith(f"{GOOD}: --set 'loop.rate_hz=[1, 2': value is not a YAML scalar or flow value")


def test_override_values_are_validated():
    errs = problems(GOOD, ["loop.rate_hz=20000", "bus.bitrat=500000"])
    assert f"{GOOD}: loop.rate_hz: 20000.0 out of range, must be <= 10000.0 Hz" in errs
    assert any(e.startswith(f"{GOOD}: bus.bitrat: unknown key; valid keys: ") for e in errs)


# ----------------------------------------------------------------------------- file-level errors


def test_file_missing(tmp_path):
    p = tmp_path / "nope.yaml"
    assert problems(p) == [f"{p}: config file not found"]


def test_not_yaml():
    (err,) = problems(CONFIGS / "not_yaml.yaml")
    assert err.startswith(f"{CONFIGS / 'not_yaml.yaml'}: line 4, column 12: not valid YAML: ")


def test_top_level_not_a_mapping():
    p = CONFIGS / "top_list.yaml"
    assert problems(p) == [f"{p}: top level must be a mapping of sections, got list"]


# ----------------------------------------------------------------------------- schema errors


def test_all_problems_collected_at_once(tmp_path, good_raw):
    def edit(raw):
        raw["colour"] = "blue"
        raw["bus"]["bitrate"] = "fast"
        raw["bus"]["busload_limit"] = 0
        raw["loop"]["spin_us"] = -1
        raw["logging"]["frame_format"] = "mf4"
        raw["ecu"]["seed"] = 1.5
        raw["logging"]["signals"] = "yes"
        del raw["rig"]
        raw["frames"]["position"]["timeut_periods"] = 3
        raw["observer"]["params"]["supply_pressure_bar"] = 50
        raw["observer"]["params"]["gain"] = 2
    errs = variant(tmp_path, good_raw, edit)
    assert errs[0].startswith("colour: unknown key; valid keys: rig, dbc, model, bus, loop, frames, safe_state")
    assert "rig: required key is missing" in errs
    assert "bus.bitrate: expected an integer, got 'fast'" in errs
    assert "bus.busload_limit: 0.0 out of range, must be > 0.0" in errs
    assert "loop.spin_us: -1.0 out of range, must be >= 0.0 us" in errs
    assert "logging.frame_format: 'mf4' is not one of blf, asc" in errs
    assert "ecu.seed: expected an integer, got 1.5" in errs
    assert "logging.signals: expected true or false, got 'yes'" in errs
    assert any(e.startswith("frames.position.timeut_periods: unknown key; valid keys: ") for e in errs)
    assert "observer.params.supply_pressure_bar: 50.0 out of range, must be <= 20.0 bar" in errs
    assert any(e.startswith("observer.params.gain: unknown key; valid keys: position_noise_mm, supply_pressure_bar") for e in errs)
    assert len(errs) == 11


def test_required_keys_missing(tmp_path, good_raw):
    def edit(raw):
        del raw["safe_state"]
        del raw["controller"]
        del raw["frames"]["position"]["signal"]
        del raw["observer"]["type"]
    errs = variant(tmp_path, good_raw, edit)
    assert "safe_state: required key is missing" in errs
    assert "controller: required key is missing" in errs
    assert "frames.position.signal: required key is missing" in errs
    assert "observer.type: required key is missing" in errs


def test_wrong_section_types(tmp_path, good_raw):
    def edit(raw):
        raw["bus"] = "can0"
        raw["frames"]["truth"]["messages"] = "SimTruthPressure"
        raw["safe_state"] = [0, 0]
    errs = variant(tmp_path, good_raw, edit)
    assert "bus: expected a mapping, got str 'can0'" in errs
    assert "frames.truth.messages: expected list of str, got str 'SimTruthPressure'" in errs
    assert "safe_state: expected a mapping of command signal -> value, got list [0, 0]" in errs


def test_unknown_interface_lists_valid(tmp_path, good_raw):
    errs = variant(tmp_path, good_raw, lambda raw: raw["bus"].update(interface="socketcann"))
    (err,) = errs
    assert err.startswith("bus.interface: 'socketcann' is not one of ") and "socketcan" in err and "udp_multicast" in err


def test_unknown_plugin_names_list_valid_ones(tmp_path, good_raw):
    def edit(raw):
        raw["observer"]["type"] = "ekff"
        raw["controller"]["type"] = "bang"
        raw["plant"]["type"] = "truck"
    errs = variant(tmp_path, good_raw, edit)
    from hil_runtime import rigs

    gearbox = rigs.get("gearbox")
    valid = ", ".join(registry.valid_names("observer", gearbox))  # the rig's and the generic (the fakes)
    assert "fake_obs" in valid and "ekf" in valid
    assert f"observer.type: unknown observer 'ekff' for rig gearbox; valid: {valid}" in errs
    assert any(e.startswith("controller.type: unknown controller 'bang' for rig gearbox; valid: ")
               and "gearbox_shift" in e for e in errs)
    plants = ", ".join(registry.valid_names("plant", gearbox))
    assert "fake_plant" in plants and "gearbox" in plants and "festo" not in plants  # only the rig's own
    assert any(e.startswith(f"plant.type: unknown plant 'truck' for rig gearbox; valid: {plants}") for e in errs)


def test_plugin_without_params_schema(tmp_path, good_raw):
    errs = variant(tmp_path, good_raw, lambda raw: raw["observer"].update(type="no_params", params={}))
    assert errs == ["observer.type: observer 'no_params' has no Params schema dataclass"]


# ----------------------------------------------------------------------------- DBC-related errors


def test_dbc_missing(tmp_path, good_raw):
    errs = variant(tmp_path, good_raw, lambda raw: raw.update(dbc="missing.dbc"))
    assert errs == [f"dbc: {(tmp_path / 'missing.dbc').resolve()}: DBC file not found"]


def test_dbc_invalid(tmp_path, good_raw):
    errs = variant(tmp_path, good_raw, lambda raw: raw.update(dbc=str(ROOT / "tests/files/dbc/invalid.dbc")))
    assert len(errs) == 1 and errs[0].startswith("dbc: ") and "invalid DBC" in errs[0]


def test_messages_and_signals_missing_from_dbc(tmp_path, good_raw):
    def edit(raw):
        raw["frames"]["position"]["message"] = "ActuatorPos"
        raw["frames"]["setpoint"]["signal"] = "GearReq"
        raw["frames"]["setpoint"]["enable_signal"] = "Enabled"
        raw["frames"]["truth"]["messages"] = ["SimTruthPressure", "SimTruthHeat"]
    errs = variant(tmp_path, good_raw, edit)
    assert any(e.startswith("frames.position.message: message 'ActuatorPos' is not in the DBC; messages: ActuatorPosition, ") for e in errs)
    assert "frames.setpoint.signal: signal 'GearReq' is not in message GearRequest; its signals: CRC, Counter, Gear, Enable" in errs
    assert "frames.setpoint.enable_signal: signal 'Enabled' is not in message GearRequest; its signals: CRC, Counter, Gear, Enable" in errs
    assert any(e.startswith("frames.truth.messages[1]: message 'SimTruthHeat' is not in the DBC") for e in errs)
    assert len(errs) == 4


def test_control_frames_must_be_e2e_protected(tmp_path, good_raw):
    errs = variant(tmp_path, good_raw, lambda raw: raw["frames"]["position"].update(message="SimTruthMotion", signal="TruePosition"))
    assert "frames.position.message: control-relevant message SimTruthMotion is not E2E protected (no E2EDataId or E2EDataIDList attribute)" in errs
    assert "frames.truth.messages[1]: message SimTruthMotion is also a control input; truth frames must never reach the controller" in errs


def test_plugin_signals_missing_from_command_message(tmp_path, good_raw):
    def edit(raw):
        raw["observer"]["type"] = "fake_obs_wrong"
        raw["controller"]["type"] = "fake_ctl_wrong"
        raw["plant"]["type"] = "fake_plant_wrong"
    errs = variant(tmp_path, good_raw, edit)
    assert errs == [
        "observer.type: observer 'fake_obs_wrong' inputs signal 'ServoVoltage' is not in command message ValveCommand; its signals: Solenoid1, Solenoid2",
        "controller.type: controller 'fake_ctl_wrong' outputs signal 'Solenoid3' is not in command message ValveCommand; its signals: Solenoid1, Solenoid2",
        "plant.type: plant 'fake_plant_wrong' inputs signal 'Solenoid9' is not in command message ValveCommand; its signals: Solenoid1, Solenoid2",
    ]


def test_safe_state_errors(tmp_path, good_raw):
    def edit(raw):
        raw["safe_state"] = {"Solenoid1": 0.5, "Valve3": 0, "Counter": 1}
    errs = variant(tmp_path, good_raw, edit)
    assert errs == [
        "safe_state.Solenoid1: 0.5 is not 0 or 1 (controller 'fake_ctl' has discrete on/off outputs)",
        "safe_state.Valve3: 'Valve3' is not a command signal of ValveCommand; command signals: Solenoid1, Solenoid2",
        "safe_state.Counter: 'Counter' is not a command signal of ValveCommand; command signals: Solenoid1, Solenoid2",
        "safe_state.Solenoid2: required key is missing (every command signal needs a safe value)",
    ]


def test_safe_state_continuous_outputs_checked_against_controller_range(tmp_path, good_raw):
    def edit(raw):
        raw["controller"]["type"] = "fake_ctl_cont"
        raw["safe_state"] = {"Solenoid1": 0.25, "Solenoid2": 0.75}
    errs = variant(tmp_path, good_raw, edit)
    assert errs == ["safe_state.Solenoid2: 0.75 is outside the controller's output range [0, 0.5]"]


def test_safe_state_wrong_type(tmp_path, good_raw):
    errs = variant(tmp_path, good_raw, lambda raw: raw["safe_state"].update(Solenoid2="off"))
    assert errs == ["safe_state.Solenoid2: expected a number, got 'off'"]


def test_bus_load_over_limit():
    errs = problems(GOOD, ["bus.bitrate=250000"])
    (err,) = errs
    assert err.startswith(f"{GOOD}: bus.busload_limit: bus load 96.4 %") and "at 250000 bit/s exceeds the limit 70 %" in err
    assert "ActuatorPosition 46.0 %" in err


def test_missing_cycle_time_needs_period_ms(tmp_path, good_raw):
    dbc = DBC.read_text().replace('BA_ "GenMsgCycleTime" BO_ 768 10;\n', "")
    (tmp_path / "rig.dbc").write_text(dbc)
    raw = copy.deepcopy(good_raw)
    raw["dbc"] = "rig.dbc"
    errs = [e.removeprefix(f"{tmp_path / 'rig.yaml'}: ") for e in problems(write(tmp_path, raw))]
    assert errs == ["frames.status.period_ms: message RuntimeStatus has no GenMsgCycleTime in the DBC; set period_ms"]
    raw["frames"]["status"]["period_ms"] = 10
    assert load_config(write(tmp_path, raw)).frames.status.period_s == pytest.approx(0.01)


# ----------------------------------------------------------------------------- snippet and reference


def test_top_gearbox_snippet_is_valid(tmp_path, good_raw):
    """configs/snippets/top_gearbox.yaml + plugin sections = a valid config with bench defaults."""
    snippet = yaml.safe_load((ROOT / "configs" / "snippets" / "top_gearbox.yaml").read_text())
    assert set(snippet) == {"rig", "dbc", "bus", "loop", "frames", "safe_state", "ecu", "logging"}
    assert snippet["bus"]["interface"] == "socketcan" and snippet["bus"]["channel"] == "can0"
    assert snippet["bus"]["bitrate"] == 1_000_000
    assert snippet["dbc"] == "../dbc/gearbox.dbc"
    (tmp_path / "configs").mkdir()
    (tmp_path / "dbc").mkdir()
    (tmp_path / "dbc" / "gearbox.dbc").write_text(DBC.read_text())
    raw = dict(snippet)
    raw.update({k: good_raw[k] for k in ("observer", "controller", "plant")})
    cfg = load_config(write(tmp_path / "configs", raw, "gearbox.yaml"))
    assert cfg.bus.interface == "socketcan" and cfg.busload.total < cfg.bus.busload_limit


def test_config_reference_documents_every_key():
    ref = config_reference()
    for cls in set(config_mod.SECTIONS.values()) | {config_mod.TopConfig}:
        for f in cls.__dataclass_fields__.values():
            assert f"| `{f.name}` |" in ref, f"{cls.__name__}.{f.name}"
            assert f.metadata.get("doc"), f"{cls.__name__}.{f.name} has no doc"
    assert "| `bitrate` | int | 1000000 | bit/s |" in ref
    assert "| `rate_hz` | float | 1000.0 | Hz |" in ref
