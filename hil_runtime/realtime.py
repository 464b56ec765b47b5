"""Real-time process setup from the ``realtime:`` config section (issue 6).

:func:`apply_realtime` is called once by each real-time program (``hil-runtime
run`` and ``sim-ecu``) after start-up, just before its loop. It applies, in this
order, each setting the section enables:

1. timer slack (``prctl(PR_SET_TIMERSLACK)``): the kernel may end a SCHED_OTHER
   thread's sleep up to 50 µs late by default, to batch wake-ups; 1 ns asks for
   none. (The kernel ignores slack for real-time threads, so this matters when
   SCHED_FIFO is refused.)
2. CPU affinity (``os.sched_setaffinity``).
3. ``gc.collect()`` then ``gc.freeze()`` (the start-up heap moves to the
   permanent generation and is never scanned again) and ``gc.disable()``:
   no automatic collection can start inside a tick. Instead the loop's
   :class:`~hil_runtime.scheduler.RateKeeper` calls :func:`gc_idle` while it
   waits for the next deadline: it runs ``gc.collect(0)`` (``gc.collect(1)``
   every 10th time) only when the young generation holds at least
   ``gc_threshold`` objects *and* at least ``gc_budget_us`` are left before the
   wake-up. Why not no collection at all: reference cycles made by a library or
   by an exception's traceback would then leak for as long as the daemon runs
   (days on a bench). Why young generations only: their size is bounded by the
   threshold, so the cost is bounded (tens of µs); the old generation is what
   makes a full collection take milliseconds, and it only holds start-up objects
   (frozen) and long-lived survivors.
4. ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (libc via ctypes): no page of the
   process is paged out, so no tick waits for a major fault.
5. SCHED_FIFO at the configured priority (``os.sched_setscheduler``), last, so
   the set-up work above does not run at real-time priority; then, with
   ``fifo_threads``, the process's other Python threads (the frame-log writer)
   at one priority below (see :func:`_fifo_threads`). Threads started later
   inherit the loop thread's policy, priority and affinity (Linux semantics).

Python's GIL switch interval (``sys.setswitchinterval``) is also set when
configured: it bounds how long the loop thread waits for the GIL that a
background thread (the frame-log writer) holds.

Each setting that the OS refuses (EPERM without CAP_SYS_NICE / RLIMIT_RTPRIO,
ENOMEM over RLIMIT_MEMLOCK, EINVAL for a CPU that is not there) is logged as one
warning line naming the setting, the error and the fix, and the program runs on
without it. The returned dict (in report.json under ``"realtime"``) says what was
applied, refused or left off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import logging
import os
import resource
import sys
import time
from typing import Any

log = logging.getLogger("hil_runtime.realtime")

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30

APPLIED, REFUSED, OFF = "applied", "refused", "off"

_libc: Any = None


def _get_libc() -> Any:
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    return _libc


def _errname(code: int) -> str:
    return errno.errorcode.get(code, str(code))


def _rlimit(which: int) -> str:
    soft, hard = resource.getrlimit(which)

    def fmt(v: int) -> str:
        return "unlimited" if v == resource.RLIM_INFINITY else str(v)

    return fmt(soft) if soft == hard else f"{fmt(soft)} (hard {fmt(hard)})"


def _libc_call(name: str, *args: int) -> None:
    """Call a libc function that returns -1 and sets errno on failure; raise OSError."""
    fn = getattr(_get_libc(), name)
    ctypes.set_errno(0)
    if fn(*args) != 0:
        code = ctypes.get_errno()
        raise OSError(code, os.strerror(code))


# --------------------------------------------------------------------------- the settings

def set_timer_slack(ns: int) -> None:
    _libc_call("prctl", PR_SET_TIMERSLACK, int(ns), 0, 0, 0)


def get_timer_slack() -> int:
    return int(_get_libc().prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))


def mlockall() -> None:
    _libc_call("mlockall", MCL_CURRENT | MCL_FUTURE)


def set_fifo(priority: int) -> None:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))


def set_affinity(cpus: list[int]) -> None:
    os.sched_setaffinity(0, set(cpus))


class GcIdle:
    """Young-generation collections in the loop's idle time (automatic GC is off).

    Called by the :class:`~hil_runtime.scheduler.RateKeeper` with the time left
    before it must wake; collects only if enough objects are waiting and enough
    time is left, so a collection never runs into a deadline it can know about.
    """

    def __init__(self, threshold: int, budget_s: float, gen1_every: int = 10) -> None:
        self.threshold = int(threshold)
        self.budget_s = float(budget_s)
        self.gen1_every = int(gen1_every)
        self.collections = 0
        self.max_s = 0.0

    def __call__(self, remaining_s: float) -> None:
        if remaining_s < self.budget_s or gc.get_count()[0] < self.threshold:
            return
        t0 = time.perf_counter()
        self.collections += 1
        gc.collect(1 if self.collections % self.gen1_every == 0 else 0)
        dt = time.perf_counter() - t0
        if dt > self.max_s:
            self.max_s = dt

    def stats(self) -> dict[str, Any]:
        return {"collections": self.collections, "max_us": round(self.max_s * 1e6, 1)}


#: the idle-time GC of this process (set by :func:`apply_realtime`); the scheduler calls it
gc_idle: GcIdle | None = None


# --------------------------------------------------------------------------- apply

def _fifo_threads(priority: int, record: Any) -> None:
    """SCHED_FIFO for the other Python threads of this process (not for native helper threads).

    A SCHED_OTHER thread that holds the GIL when a CPU-bound task preempts it
    keeps the GIL for that task's time slice (milliseconds): the loop thread,
    real-time or not, waits for it (priority inversion through the GIL). At
    SCHED_FIFO one below the loop it is never preempted by ordinary tasks and
    never preempts the loop. Native threads (OpenBLAS workers, which busy-wait)
    are left alone: busy-waiting under SCHED_FIFO would starve the core.
    """
    import threading

    me = threading.get_ident()
    done, failed = [], []
    for t in threading.enumerate():
        if t.ident == me or not t.is_alive() or t.native_id is None:
            continue
        try:
            os.sched_setscheduler(t.native_id, os.SCHED_FIFO, os.sched_param(priority))
            done.append(t.name)
        except OSError as exc:
            failed.append(f"{t.name}: {_errname(exc.errno)}")
    if failed:
        record("sched_fifo_threads", REFUSED, f"SCHED_FIFO {priority} for threads failed: {', '.join(failed)}"
                                              + (f" (applied to {', '.join(done)})" if done else ""))
    elif done:
        record("sched_fifo_threads", APPLIED, f"SCHED_FIFO priority {priority} for threads {', '.join(done)}")
    else:
        record("sched_fifo_threads", OFF, "no other Python threads")


def _section(cfg: Any) -> Any:
    """The realtime section of a Config, or the section itself; None if there is none."""
    rt = getattr(cfg, "realtime", None)
    if rt is None and hasattr(cfg, "enabled"):
        rt = cfg
    return rt


def apply_realtime(cfg: Any, role: str = "daemon") -> dict[str, Any]:
    """Apply the real-time settings of ``cfg.realtime`` (or of a RealtimeConfig) to this process.

    :param cfg: a loaded :class:`~hil_runtime.config.Config`, or its ``realtime`` section.
    :param role: ``"daemon"`` or ``"ecu"``: sim-ecu uses ``ecu_priority`` and ``ecu_cpus``.
    :returns: ``{"enabled", "role", "settings": {name: {"status", "detail"}}, "applied": [...],
        "refused": [...]}``, ``status`` one of ``applied``, ``refused``, ``off``.
    """
    global gc_idle
    rt = _section(cfg)
    out: dict[str, Any] = {"enabled": bool(rt is not None and rt.enabled), "role": role, "settings": {},
                           "applied": [], "refused": [], "off": []}
    if not out["enabled"]:
        log.info("realtime (%s): off (realtime.enabled: false): SCHED_OTHER, automatic GC", role)
        return out
    ecu = role == "ecu"
    priority = rt.ecu_priority if ecu else rt.priority
    cpus = list(rt.ecu_cpus if ecu else rt.cpus)
    prefix = "ecu_" if ecu else ""

    def record(name: str, status: str, detail: str) -> None:
        out["settings"][name] = {"status": status, "detail": detail}
        if status == APPLIED:
            out["applied"].append(name)
            log.info("realtime: %s: %s", name, detail)
        elif status == REFUSED:
            out["refused"].append(name)
            log.warning("realtime: %s not applied: %s; running on without it", name, detail)
        else:
            out["off"].append(name)

    # 1. timer slack
    if rt.timer_slack_ns is None:
        record("timer_slack", OFF, "realtime.timer_slack_ns: null (kernel default, 50 us)")
    else:
        try:
            set_timer_slack(rt.timer_slack_ns)
            record("timer_slack", APPLIED, f"{rt.timer_slack_ns} ns")
        except OSError as exc:
            record("timer_slack", REFUSED, f"prctl(PR_SET_TIMERSLACK, {rt.timer_slack_ns}) failed: "
                                           f"{_errname(exc.errno)} ({exc.strerror})")

    # 2. CPU affinity
    if not cpus:
        record("cpu_affinity", OFF, f"realtime.{prefix}cpus: [] (any CPU)")
    else:
        try:
            set_affinity(cpus)
            record("cpu_affinity", APPLIED, f"CPUs {sorted(os.sched_getaffinity(0))}")
        except OSError as exc:
            try:
                allowed = sorted(os.sched_getaffinity(0))
            except OSError:
                allowed = []
            record("cpu_affinity", REFUSED, f"sched_setaffinity({cpus}) failed: {_errname(exc.errno)} "
                                            f"({exc.strerror}); this process may use CPUs {allowed}")

    # 3. GC: collect the start-up garbage, freeze the start-up heap, no automatic collection
    if not rt.gc_freeze:
        gc_idle = None
        record("gc_freeze", OFF, "realtime.gc_freeze: false (automatic GC stays on)")
    else:
        gc.collect()
        gc.freeze()
        gc.disable()
        gc_idle = GcIdle(rt.gc_threshold, rt.gc_budget_us * 1e-6)
        record("gc_freeze", APPLIED, f"gc.freeze() of {gc.get_freeze_count()} start-up objects, automatic GC off; "
                                     f"gc.collect(0) in idle time when >= {rt.gc_threshold} young objects and "
                                     f">= {rt.gc_budget_us:g} us left")

    # GIL switch interval (not an OS permission; cannot be refused)
    if rt.switch_interval_us is not None:
        sys.setswitchinterval(rt.switch_interval_us * 1e-6)
        record("switch_interval", APPLIED, f"GIL switch interval {sys.getswitchinterval() * 1e6:g} us")
    else:
        record("switch_interval", OFF, f"realtime.switch_interval_us: null (Python default "
                                       f"{sys.getswitchinterval() * 1e6:g} us)")

    # 4. mlockall
    if not rt.mlockall:
        record("mlockall", OFF, "realtime.mlockall: false")
    else:
        try:
            mlockall()
            record("mlockall", APPLIED, "MCL_CURRENT | MCL_FUTURE")
        except OSError as exc:
            hint = (f"needs CAP_IPC_LOCK or a larger RLIMIT_MEMLOCK (now {_rlimit(resource.RLIMIT_MEMLOCK)} bytes; "
                    f"systemd LimitMEMLOCK=infinity, ulimit -l)")
            record("mlockall", REFUSED, f"mlockall(MCL_CURRENT|MCL_FUTURE) failed: {_errname(exc.errno)} "
                                        f"({exc.strerror}); {hint}")

    # 5. SCHED_FIFO, last
    if priority == 0:
        record("sched_fifo", OFF, f"realtime.{prefix}priority: 0 (SCHED_OTHER)")
    else:
        try:
            set_fifo(priority)
            record("sched_fifo", APPLIED, f"SCHED_FIFO priority {priority}")
        except OSError as exc:
            hint = ""
            if exc.errno == errno.EPERM:
                hint = (f"; needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {priority} (now "
                        f"{_rlimit(resource.RLIMIT_RTPRIO)}; systemd LimitRTPRIO={priority}, "
                        f"limits.conf rtprio, ulimit -r); in a container or cgroup also an RT runtime budget")
            record("sched_fifo", REFUSED, f"sched_setscheduler(SCHED_FIFO, {priority}) failed: "
                                          f"{_errname(exc.errno)} ({exc.strerror}){hint}")
    # the process's other Python threads (the frame-log writer): one priority below the loop
    if not rt.fifo_threads:
        record("sched_fifo_threads", OFF, "realtime.fifo_threads: false")
    elif "sched_fifo" in out["applied"]:
        _fifo_threads(max(1, priority - 1), record)
    log.info("realtime (%s): applied %s; refused %s; off %s", role, ", ".join(out["applied"]) or "-",
             ", ".join(out["refused"]) or "-", ", ".join(out["off"]) or "-")
    return out


def current_state() -> dict[str, Any]:
    """What this process runs with now (for reports and tests)."""
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    return {
        "policy": names.get(policy, str(policy)),
        "priority": os.sched_getparam(0).sched_priority,
        "cpus": sorted(os.sched_getaffinity(0)),
        "gc_enabled": gc.isenabled(),
        "gc_frozen": gc.get_freeze_count(),
        "timer_slack_ns": get_timer_slack(),
        "switch_interval_us": round(sys.getswitchinterval() * 1e6, 3),
    }


__all__ = ["apply_realtime", "current_state", "GcIdle", "gc_idle"]
