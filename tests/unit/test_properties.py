"""Property tests (hypothesis): bus input and config files from anywhere never crash.

* Receive path: random ids (standard, extended, out of range), lengths and bytes never
  raise out of ``RxRouter.receive`` or ``RuntimeCore.rx`` (nor the rest of the tick), and
  each frame is counted exactly once: accepted, or rejected under exactly one reason,
  the one an independent check expects (unknown id, wrong length, bad CRC; counter or
  range otherwise). The compiled fast path and the cantools path agree frame by frame.
* Config loader: random text, random bytes, random YAML structures (random keys, deep
  nesting, yaml tags, anchors), random mutations of the shipped config and random
  ``--set`` overrides give a :class:`ConfigError` whose every line names the file, or a
  valid config; never another exception.
"""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path

import pytest
import yaml
from cantools.autosar.end_to_end import check_profile2_crc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil_runtime import codec
from hil_runtime import config as config_mod
from hil_runtime.codec import RejectReason, RxFrame, RxRouter, profile2_crc
from hil_runtime.config import load_config
from hil_runtime.core import RuntimeCore
from hil_runtime.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "gearbox.yaml"
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@functools.lru_cache(maxsize=1)
def shipped():
    return load_config(CONFIG)


def routers():
    cfg = shipped()
    f = cfg.frames
    names = [f.position.message, f.setpoint.message]
    truth = list(f.truth.messages) if f.truth is not None else []
    return (RxRouter(cfg.db, names, truth, f.max_delta_counter, fast=True),
            RxRouter(cfg.db, names, truth, f.max_delta_counter, fast=False))


# --------------------------------------------------------------------------- receive path


@functools.lru_cache(maxsize=1)
def _consumed() -> list[RxFrame]:
    """The frames the daemon consumes (only their layout is read: id, length, E2E, counter)."""
    return list(routers()[0].frames.values())


@st.composite
def frames(draw):
    """(id, data, is_extended): mostly near the consumed frames, so every check gets reached."""
    consumed = _consumed()
    rx = draw(st.sampled_from(consumed))
    fid = draw(st.one_of(
        st.just(rx.frame_id),
        st.integers(0, 0x7FF),
        st.integers(0, 0x1FFFFFFF),
        st.integers(-(2**40), 2**40),
    ))
    is_ext = draw(st.booleans()) if draw(st.integers(0, 4)) == 0 else False
    length = draw(st.one_of(st.just(rx.length), st.integers(0, 72)))
    data = bytearray(draw(st.binary(min_size=length, max_size=length)))
    if rx.e2e and len(data) >= 2 and draw(st.booleans()):  # a valid CRC: on to the counter and range checks
        data[0] = profile2_crc(data, rx.data_id)
    if rx.counter_name is not None and len(data) == rx.length and draw(st.booleans()):
        ctr = draw(st.integers(0, 15))  # the alive counter is the low nibble of byte 1 (repeats, skips, steps)
        data[1] = (data[1] & 0xF0) | ctr
        if rx.e2e:
            data[0] = profile2_crc(data, rx.data_id)
    return fid, bytes(data) if draw(st.booleans()) else data, is_ext


def expected_reason(router: RxRouter, fid: int, data, is_ext: bool) -> str | None:
    """What an independent check says: 'unknown' / 'length' / 'crc', or None (counter, range or accepted)."""
    by_id = {rx.frame_id: rx for rx in router.frames.values()}
    rx = None if is_ext else by_id.get(fid)
    if rx is None:
        return "unknown"
    if len(data) != rx.length:
        return "length"
    if rx.e2e and not check_profile2_crc(bytes(data), rx.data_id):
        return "crc"
    return None


def counts(router: RxRouter) -> dict[str, int]:
    return {**router.counters.as_dict(), "accepted": router.accepted}


@SETTINGS
@given(st.lists(frames(), min_size=1, max_size=40))
def test_router_never_raises_counts_each_frame_once_by_reason_and_both_paths_agree(seq):
    fast, slow = routers()
    for fid, data, is_ext in seq:
        before = counts(fast)
        exp = expected_reason(fast, fid, data, is_ext)
        got = fast.receive(fid, data, is_ext)
        got_slow = slow.receive(fid, data, is_ext)
        after = counts(fast)
        delta = {k: after[k] - before[k] for k in after}
        assert sum(delta.values()) == 1, delta  # exactly one count per frame
        assert (got is None) == (got_slow is None)
        assert counts(slow) == after  # the cantools path counts the same
        if got is None:
            (reason,) = [k for k, v in delta.items() if v == 1]
            if exp is not None:
                assert reason == exp
            else:
                assert reason in (RejectReason.counter.value, RejectReason.range.value)
        else:
            assert isinstance(got, RxFrame) and exp is None and delta["accepted"] == 1
            assert got.frame_id == fid and not is_ext
            sigs = {s.name: s for s in got.message.signals}
            for name, v in got.values.items():
                assert math.isfinite(v)
                s = sigs[name]
                factor = codec.signal_unit_factor(got.message, s)
                if s.minimum is not None:
                    assert v >= s.minimum * factor - abs(s.scale * factor)
                if s.maximum is not None:
                    assert v <= s.maximum * factor + abs(s.scale * factor)
            assert got_slow.values == pytest.approx(got.values)


@functools.lru_cache(maxsize=1)
def _core_parts():
    cfg = shipped()
    dt = 1.0 / cfg.loop.rate_hz
    return cfg, dt


def make_core() -> RuntimeCore:
    cfg, dt = _core_parts()
    return RuntimeCore(cfg, cfg.observer.cls(cfg.observer.params, dt), cfg.controller.cls(cfg.controller.params, dt))


@SETTINGS
@given(st.lists(st.lists(frames(), max_size=6), min_size=1, max_size=30))
def test_core_rx_never_raises_and_counts_every_frame(ticks):
    core = make_core()
    _, dt = _core_parts()
    for k, batch in enumerate(ticks):
        before = core.rx_ok + core.counters.total
        core.rx(k * dt, batch)
        assert core.rx_ok + core.counters.total == before + len(batch)
        core.observe()  # and the rest of the tick goes on, whatever was received
        core.control()
        out = core.tx()
        assert all(isinstance(fid, int) and isinstance(data, (bytes, bytearray)) for fid, data in out)
    assert core.summary()["rx"] == sum(len(b) for b in ticks)


# --------------------------------------------------------------------------- config loader


@pytest.fixture(scope="module")
def cached_dbc():
    """The shipped DBC parsed once (the loader would parse it for every example)."""
    real = codec.load_dbc
    shipped_path = shipped().dbc_path
    db = real(shipped_path)

    def load(path):
        return db if Path(path) == shipped_path else real(path)

    mp = pytest.MonkeyPatch()
    mp.setattr(config_mod.codec, "load_dbc", load)
    yield
    mp.undo()


def load_text(text: str | bytes, overrides=()):
    """load_config on a file with this content: a Config, or the ConfigError's lines (each must name the file)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "rig.yaml"
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            return load_config(p, overrides)
        except ConfigError as exc:
            assert exc.problems
            for line in exc.problems:
                assert line.startswith(f"{p}: "), line
                assert "Traceback" not in line
            return exc.problems


KEYS = ["rig", "dbc", "bus", "loop", "frames", "safe_state", "observer", "controller", "plant", "ecu", "logging",
        "realtime", "position", "command", "setpoint", "status", "estimate", "truth", "message", "messages",
        "signal", "type", "params", "period_ms", "timeout_periods", "bitrate", "rate_hz", "Solenoid1", "faults",
        "max_bytes", "<<"]
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20), st.sampled_from(["gearbox", "ekf", "ActuatorPosition", "../dbc/gearbox.dbc", "0x10", "1e5"]),
)
keys = st.one_of(st.sampled_from(KEYS), st.text(max_size=12), st.integers(-5, 5), st.booleans(), st.none())
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                        st.dictionaries(keys, inner, max_size=6)), max_leaves=40)


@SETTINGS
@given(st.text(max_size=2000))
def test_random_text_gives_only_config_errors(cached_dbc, text):
    load_text(text)


@SETTINGS
@given(st.binary(max_size=500))
def test_random_bytes_give_only_config_errors(cached_dbc, data):
    load_text(data)


@SETTINGS
@given(st.dictionaries(keys, values, max_size=12))
def test_random_structures_give_only_config_errors(cached_dbc, doc):
    load_text(yaml.safe_dump(doc, allow_unicode=True))


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _shipped_raw():
    raw = yaml.safe_load(CONFIG.read_text())
    raw["dbc"] = str(shipped().dbc_path)
    return raw


@SETTINGS
@given(st.data())
def test_mutations_of_the_shipped_config_give_a_config_or_config_errors(cached_dbc, data):
    raw = _shipped_raw()
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(raw) if p]
        path = data.draw(st.sampled_from(paths))
        parent = raw
        for k in path[:-1]:
            parent = parent[k]
        op = data.draw(st.sampled_from(["set", "delete", "add"]))
        if op == "set" or (op == "delete" and isinstance(parent, list)):
            parent[path[-1]] = data.draw(values)
        elif op == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[data.draw(keys)] = data.draw(values)
        else:
            parent.append(data.draw(values))
    result = load_text(yaml.safe_dump(raw, allow_unicode=True))
    if not isinstance(result, list):  # a mutation that kept the config valid
        assert result.rig is not None and result.busload.total <= result.bus.busload_limit


TAGGED = ["!!binary aGVsbG8=", "!!binary not-base64!", "!!set {a, b}", "!!timestamp 2001-12-14", "!!timestamp 2001-13-45",
          "!!python/object/apply:os.system ['true']", "!!python/name:os.system", "!custom x", "!!float nan",
          "!!float x", "!!int 0x1F", "!!int zz", "!!str 12", "!!null ''", "!!omap [a: 1, b: 2]", "!!pairs [a: 1]",
          "!!map [1, 2]", "!!seq {a: 1}", "&x [1, *x]", "*undefined", "&y {a: 1}", "{<<: [1, 2]}", "{<<: *y}",
          "1" * 5000, "!!int " + "9" * 5000, "'\x00'", "\"\\0\"", "\"\\ud800\""]


@SETTINGS
@given(st.data())
def test_yaml_tags_anchors_and_odd_scalars_in_the_shipped_config_give_only_config_errors(cached_dbc, data):
    lines = CONFIG.read_text().splitlines()
    candidates = [i for i, line in enumerate(lines) if ": " in line and not line.lstrip().startswith("#")]
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.sampled_from(candidates))
        key, _, _ = lines[i].partition(": ")
        lines[i] = f"{key}: {data.draw(st.sampled_from(TAGGED))}"
    load_text("\n".join(lines).replace("../dbc/gearbox.dbc", str(shipped().dbc_path)) + "\n")


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 5000), st.sampled_from(["[", "{a: ", "- ", "a:\n  "]))
def test_deep_nesting_gives_only_config_errors(cached_dbc, depth, opener):
    closer = {"[": "]", "{a: ": "}", "- ": "", "a:\n  ": ""}[opener]
    if opener == "a:\n  ":
        text = "".join("  " * k + "a:\n" for k in range(min(depth, 800))) + "  " * min(depth, 800) + "1\n"
    elif opener == "- ":
        text = "rig: " + "".join("\n" + "  " * k + "- " for k in range(1, min(depth, 800))) + "1\n"
    else:
        text = "rig: " + opener * depth + "1" + closer * depth + "\n"
    result = load_text(text)
    assert isinstance(result, list)


@SETTINGS
@given(st.lists(st.one_of(st.text(max_size=60),
                          st.builds(lambda k, v: f"{k}={v}", st.sampled_from(
                              ["loop.rate_hz", "bus", "rig", "frames.position.message", "observer.params.A1",
                               "logging.max_bytes", "bus.bitrate", "safe_state.Solenoid1", "a..b", ".x", "dbc"]),
                              st.one_of(st.text(max_size=30), st.sampled_from(
                                  ["[", "{", "!!binary x", "&a [*a]", "9" * 5000, "null", "[1, 2]", "{a: 1}"])))),
                max_size=4))
def test_random_overrides_give_a_config_or_config_errors(cached_dbc, overrides):
    result = load_text(CONFIG.read_text().replace("../dbc/gearbox.dbc", str(shipped().dbc_path)), overrides)
    if not isinstance(result, list):
        assert result.loop.rate_hz > 0


def test_the_unmodified_config_loads_through_the_same_helper(cached_dbc):
    """The fixture and helpers above do reach a valid config (the properties are not vacuous)."""
    cfg = load_text(CONFIG.read_text().replace("../dbc/gearbox.dbc", str(shipped().dbc_path)))
    assert not isinstance(cfg, list) and cfg.rig == "gearbox"
    assert isinstance(load_text("rig: ["), list)
