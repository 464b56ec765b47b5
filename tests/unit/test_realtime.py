"""Real-time set-up (hil_runtime.realtime): applied where permitted, one clear line where not, and the program runs on.

The "with permission" case runs in a child process, so the test process itself never
becomes SCHED_FIFO, locked or GC-frozen. The "not permitted" cases simulate the OS's
refusals (EPERM, ENOMEM, EINVAL) by monkeypatching the system calls.
"""

import errno
import gc
import json
import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil_runtime import realtime
from hil_runtime.config import RealtimeConfig, load_config
from hil_runtime.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "gearbox.yaml"


@pytest.fixture
def restore_process():
    """Put back whatever apply_realtime may change in this process."""
    gc_was = gc.isenabled()
    slack = realtime.get_timer_slack()
    switch = sys.getswitchinterval()
    aff = os.sched_getaffinity(0)
    set_slack = realtime.set_timer_slack  # captured before a test monkeypatches it
    yield
    gc.unfreeze()
    (gc.enable if gc_was else gc.disable)()
    realtime.gc_idle = None
    set_slack(slack)
    sys.setswitchinterval(switch)
    os.sched_setaffinity(0, aff)
    if os.sched_getscheduler(0) != os.SCHED_OTHER:  # pragma: no cover - only if a test leaked
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _refuse(code):
    def f(*_a, **_k):
        raise OSError(code, os.strerror(code))
    return f


def test_disabled_applies_nothing(caplog, restore_process):
    caplog.set_level(logging.INFO, logger="hil_runtime.realtime")
    before = realtime.current_state()
    out = realtime.apply_realtime(RealtimeConfig(enabled=False))
    assert out["enabled"] is False and out["applied"] == [] and out["refused"] == []
    assert realtime.current_state() == before
    assert any("realtime (daemon): off" in r.getMessage() for r in caplog.records)


def test_config_without_realtime_section_is_off():
    class Bare:  # a config object from before the realtime section existed
        pass

    assert realtime.apply_realtime(Bare())["enabled"] is False


def test_every_refusal_is_one_warning_and_the_program_runs_on(monkeypatch, caplog, restore_process):
    monkeypatch.setattr(realtime, "set_fifo", _refuse(errno.EPERM))
    monkeypatch.setattr(realtime, "mlockall", _refuse(errno.ENOMEM))
    monkeypatch.setattr(realtime, "set_affinity", _refuse(errno.EINVAL))
    monkeypatch.setattr(realtime, "set_timer_slack", _refuse(errno.EPERM))
    caplog.set_level(logging.INFO, logger="hil_runtime.realtime")
    cfg = RealtimeConfig(enabled=True, priority=80, cpus=[7], gc_freeze=False)
    out = realtime.apply_realtime(cfg)
    assert out["enabled"] is True
    assert sorted(out["refused"]) == ["cpu_affinity", "mlockall", "sched_fifo", "timer_slack"]
    assert out["applied"] == []
    s = out["settings"]
    assert all(s[n]["status"] == "refused" for n in out["refused"])
    fifo = s["sched_fifo"]["detail"]
    assert "EPERM" in fifo and "CAP_SYS_NICE" in fifo and "RLIMIT_RTPRIO >= 80" in fifo and "LimitRTPRIO=80" in fifo
    assert "ENOMEM" in s["mlockall"]["detail"] and "RLIMIT_MEMLOCK" in s["mlockall"]["detail"]
    assert "EINVAL" in s["cpu_affinity"]["detail"] and "[7]" in s["cpu_affinity"]["detail"]
    assert "EPERM" in s["timer_slack"]["detail"]
    # the thread policy is not touched when the loop itself could not become SCHED_FIFO
    assert "sched_fifo_threads" not in s
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 4
    for name in out["refused"]:
        [line] = [w for w in warnings if w.startswith(f"realtime: {name} not applied")]
        assert line.endswith("running on without it")
        assert "\n" not in line
    summary = [r.getMessage() for r in caplog.records if r.getMessage().startswith("realtime (daemon):")]
    assert summary == ["realtime (daemon): applied -; refused timer_slack, cpu_affinity, mlockall, sched_fifo; "
                       "off gc_freeze, switch_interval"]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_ecu_role_uses_its_own_priority_and_cpus(monkeypatch, restore_process):
    calls = {}
    monkeypatch.setattr(realtime, "set_fifo", lambda prio: calls.setdefault("prio", prio) and _refuse(errno.EPERM)())
    monkeypatch.setattr(realtime, "set_affinity", lambda cpus: calls.setdefault("cpus", cpus) and _refuse(errno.EPERM)())
    monkeypatch.setattr(realtime, "mlockall", lambda: None)
    cfg = RealtimeConfig(enabled=True, priority=80, ecu_priority=33, cpus=[1], ecu_cpus=[0], gc_freeze=False)
    out = realtime.apply_realtime(cfg, role="ecu")
    assert calls == {"prio": 33, "cpus": [0]}
    assert out["role"] == "ecu" and "mlockall" in out["applied"]
    assert "RLIMIT_RTPRIO >= 33" in out["settings"]["sched_fifo"]["detail"]


def test_priority_zero_and_null_settings_are_off(monkeypatch, restore_process):
    monkeypatch.setattr(realtime, "set_fifo", _refuse(errno.EPERM))  # must not be called
    cfg = RealtimeConfig(enabled=True, priority=0, mlockall=False, gc_freeze=False, timer_slack_ns=None)
    out = realtime.apply_realtime(cfg)
    assert out["refused"] == [] and out["applied"] == []
    assert {n: v["status"] for n, v in out["settings"].items()} == {
        "timer_slack": "off", "cpu_affinity": "off", "gc_freeze": "off", "switch_interval": "off",
        "mlockall": "off", "sched_fifo": "off"}


def test_gc_freeze_turns_automatic_gc_off_and_installs_the_idle_collector(monkeypatch, restore_process):
    monkeypatch.setattr(realtime, "mlockall", lambda: None)
    cfg = RealtimeConfig(enabled=True, priority=0, gc_freeze=True, gc_threshold=123, gc_budget_us=250.0,
                         timer_slack_ns=None)
    out = realtime.apply_realtime(cfg)
    assert "gc_freeze" in out["applied"]
    assert not gc.isenabled()
    assert gc.get_freeze_count() > 1000  # the start-up heap (modules, classes) is frozen
    assert isinstance(realtime.gc_idle, realtime.GcIdle)
    assert realtime.gc_idle.threshold == 123 and realtime.gc_idle.budget_s == pytest.approx(250e-6)


class FakeGc:
    def __init__(self, count):
        self.count = count
        self.calls = []

    def get_count(self):
        return (self.count, 0, 0)

    def collect(self, gen=2):
        self.calls.append(gen)
        self.count = 0
        return 0


def test_idle_gc_collects_only_with_enough_objects_and_enough_time(monkeypatch):
    fake = FakeGc(count=50)
    monkeypatch.setattr(realtime, "gc", fake)
    idle = realtime.GcIdle(threshold=100, budget_s=300e-6)
    idle(900e-6)
    assert fake.calls == []  # too few young objects
    fake.count = 150
    idle(200e-6)
    assert fake.calls == []  # not enough time left before the wake-up
    idle(900e-6)
    assert fake.calls == [0]
    for _ in range(9):
        fake.count = 150
        idle(900e-6)
    assert fake.calls == [0] * 9 + [1]  # every 10th collection includes generation 1
    assert idle.stats()["collections"] == 10


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root (CAP_SYS_NICE, CAP_IPC_LOCK) for the permitted case")
def test_with_permission_everything_is_applied_in_a_child_process():
    # low priority and a 2-second life: it cannot starve the machine even if it misbehaved
    code = textwrap.dedent("""
        import json, logging, os, sys, threading, time
        logging.basicConfig(level=logging.INFO)
        from hil_runtime import realtime
        from hil_runtime.config import RealtimeConfig
        ev = threading.Event()
        th = threading.Thread(target=ev.wait, name="writer", daemon=True)
        th.start()
        cpu = sorted(os.sched_getaffinity(0))[0]
        cfg = RealtimeConfig(enabled=True, priority=10, cpus=[cpu], mlockall=True, gc_freeze=True,
                             timer_slack_ns=1, switch_interval_us=500.0)
        out = realtime.apply_realtime(cfg)
        st = realtime.current_state()
        st["thread_policy"] = os.sched_getscheduler(th.native_id)
        st["thread_priority"] = os.sched_getparam(th.native_id).sched_priority
        st["cpu"] = cpu
        st["vmlck_kb"] = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmLck")][0]
        ev.set()
        print(json.dumps({"out": out, "state": st}))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=str(REPO))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    out, st = res["out"], res["state"]
    if "sched_fifo" in out["refused"]:  # root without CAP_SYS_NICE (a container): the message says why
        pytest.skip(out["settings"]["sched_fifo"]["detail"])
    assert out["refused"] == []
    assert set(out["applied"]) == {"timer_slack", "cpu_affinity", "gc_freeze", "switch_interval", "mlockall",
                                   "sched_fifo", "sched_fifo_threads"}
    assert st["policy"] == "SCHED_FIFO" and st["priority"] == 10
    assert st["thread_policy"] == os.SCHED_FIFO and st["thread_priority"] == 9
    assert st["cpus"] == [st["cpu"]]
    assert st["gc_enabled"] is False and st["gc_frozen"] > 1000
    assert out["settings"]["timer_slack"]["status"] == "applied"
    assert st["timer_slack_ns"] in (0, 1)  # 1 as set; Linux zeroes the slack of a task that becomes real-time
    assert st["switch_interval_us"] == pytest.approx(500.0)
    assert st["vmlck_kb"] > 0
    assert "realtime (daemon): applied" in r.stderr


def test_config_section_is_validated():
    c = load_config(CONFIG)
    assert isinstance(c.realtime, RealtimeConfig)
    with pytest.raises(ConfigError) as ei:
        load_config(CONFIG, ["realtime.priority=120", "realtime.cpus=[-1]", "realtime.enable=true",
                             "realtime.timer_slack_ns=0"])
    text = "\n".join(ei.value.problems)
    assert "realtime.priority: 120 out of range, must be <= 99" in text
    assert "realtime.cpus[0]" not in text or "out of range" in text
    assert "realtime.cpus: -1 out of range, must be >= 0" in text
    assert "realtime.enable: unknown key" in text
    assert "realtime.timer_slack_ns: 0 out of range, must be >= 1 ns" in text
    c = load_config(CONFIG, ["realtime.enabled=true", "realtime.cpus=[0]"])
    assert c.realtime.enabled is True and c.realtime.cpus == [0]
