"""Allocation profile of the daemon's tick (``hil-runtime bench alloc``, tests/unit/test_alloc.py).

Issue 6 asks for "no allocation per tick in the hot path that a profile can find". This is
that profile. It runs the daemon's own tick (:meth:`hil_runtime.daemon._Loop.tick`, the
scheduler's wait included) in virtual time, on a :class:`ReplayLink`: the raw-link API of
:class:`hil_runtime.rawcan.RawCanLink` fed with the frames a simulated ECU and bench
supervisor sent in a closed-loop SIL run of the same config (gear changes, status and
estimate frames, truth frames). After a warm-up it records every allocation with memray
(Python allocators included, with native stacks) over the measured ticks and attributes
each one to the innermost Python line.

Left out, each for a stated reason:

* objects memray's own profile hook makes (frame objects and bound methods for the hook,
  line tables): recognised by ``call_trace`` / ``trace_call_function`` / ... in the native
  stack; without the profiler they do not exist;
* the log writer thread (it turns ring records into python-can Messages and CSV rows off
  the hot path, on purpose);
* the kernel side: :class:`ReplayLink` stands in for the memory-mapped receive ring and the
  send socket (the real link is profiled the same way in the vcan tier, tests/vcan).
"""

from __future__ import annotations

import collections
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from .scenario import Scenario, Step, Supervisor, setpoint_choices

#: native frames that mark an allocation made by memray's profile hook, not by the code
PROFILER_FRAMES = frozenset({"call_trace", "call_trace_protected", "trace_function_entry", "trace_call_function",
                             "_PyEval_SetProfile", "call_trampoline"})
_FREES = frozenset({"FREE", "PYMALLOC_FREE", "MUNMAP"})


def can_frame(can_id: int, data: bytes) -> bytearray:
    """A Linux ``struct can_frame`` (16 bytes: id, dlc, 3 pad, 8 data) for a standard-id frame."""
    f = bytearray(16)
    f[0:4] = int(can_id).to_bytes(4, "little")
    f[4] = len(data)
    f[8:8 + len(data)] = data
    return f


class ReplayLink:
    """The receive/send API of :class:`~hil_runtime.rawcan.RawCanLink` over recorded frames.

    ``batches[k]`` are the frames the daemon finds waiting at its tick ``k``; each drain
    (``next_frame`` until None) returns one batch. Like the real link it makes no Python object
    per frame: frames, views and ids are built here, indices advance by table lookup.
    Sent frames are counted (:attr:`sent`), not kept.
    """

    is_error = False
    is_remote = False
    is_extended = False
    data_offset = 8

    def __init__(self, batches: list[list[bytearray]], wall: Any, arrivals_s: list[float] | None = None) -> None:
        """:param wall: the receive timestamp of a frame is ``wall()`` when it is read ...
        :param arrivals_s: ... or, if given, ``arrivals_s[k]`` for the frames of batch ``k`` (epoch s):
            frames that arrive on their own schedule (the phase-lock tests)."""
        self._wall = wall
        self._arrivals = tuple(arrivals_s) if arrivals_s is not None else None
        self._views = tuple(tuple(memoryview(f) for f in b) for b in batches)
        self._ids = tuple(tuple(float(int.from_bytes(f[0:4], "little") & 0x7FF) for f in b) for b in batches)
        self._dlcs = tuple(tuple(f[4] for f in b) for b in batches)
        self._succ = tuple(range(1, len(batches) + 1))
        self._n = len(batches)
        self._b = 0
        self._j = 0
        self.can_id = 0.0
        self.dlc = 0
        self.timestamp = 0.0
        self.frames = 0.0
        self.sent = 0.0
        self.skipped = 0.0  # (RawCanLink's counts: nothing is skipped or filtered in a replay)
        self.unknown = 0.0

    @property
    def exhausted(self) -> bool:
        return self._b >= self._n

    def next_frame(self) -> memoryview | None:
        b = self._b
        if b >= self._n:
            return None
        batch = self._views[b]
        j = self._j
        if j == len(batch):  # this tick's frames are all read: the next drain gets the next tick's
            self._j = 0
            self._b = self._succ[b]
            return None
        self.can_id = self._ids[b][j]
        self.dlc = self._dlcs[b][j]
        self.timestamp = self._wall() if self._arrivals is None else self._arrivals[b]
        self._j = j + 1
        self.frames += 1.0
        return batch[j]

    def release(self) -> None:
        pass

    def send(self, frame: bytearray) -> None:
        self.sent += 1.0

    def send_message(self, msg: Any, timeout: float | None = None) -> None:
        self.sent += 1.0

    def drops(self) -> int:
        return 0

    def message(self) -> Any:  # pragma: no cover - replays carry no error frames
        raise AssertionError("no error frames in a replay")

    def shutdown(self) -> None:
        pass


def cycling_scenario(config: Any, seconds: float, every_s: float = 0.4) -> Scenario:
    """A gear rig: Neutral, then High / Neutral / Low / Neutral ... every ``every_s`` for ``seconds``.
    A position rig: a 0.5 Hz sine over the middle third of its range."""
    from .scenario import PositionTarget, Trajectory, scenario_target

    target = scenario_target(config)
    if isinstance(target, PositionTarget):
        lo = target.lo_m if math.isfinite(target.lo_m) else -0.1
        hi = target.hi_m if math.isfinite(target.hi_m) else 0.1
        mid, amp = 0.5 * (lo + hi), (hi - lo) / 6.0
        traj = Trajectory("sine", 0.3, amplitude_m=amp, frequency_hz=0.5, offset_m=mid)
        return Scenario("alloc-profile", (Step(0.0, "sine trajectory", mid),), seconds, kind="trajectory",
                        trajectory=traj)
    sp = config.frames.setpoint
    choices = setpoint_choices(config.db, sp.message, sp.signal)
    names = [n for n in ("Neutral", "High", "Neutral", "Low") if n in choices] or sorted(choices)
    steps = []
    k = 0
    while k * every_s < seconds:
        name = names[k % len(names)]
        steps.append(Step(round(k * every_s, 6), name, float(choices[name])))
        k += 1
    return Scenario("alloc-profile", tuple(steps), seconds)


def record_batches(config: Any, ticks: int) -> list[list[bytearray]]:
    """The frames the daemon receives at each of ``ticks`` ticks of a closed-loop SIL run
    (simulated ECU and supervisor, the daemon core closing the loop), as can_frames."""
    from sim_ecu.ecu import EcuCore

    from .core import RuntimeCore
    from .sil import build_plugins

    observer, controller, plant = build_plugins(config)
    core = RuntimeCore(config, observer, controller)
    ecu = EcuCore(config, plant, period_s=1.0 / config.loop.rate_hz)
    sup = Supervisor(config, cycling_scenario(config, ticks / config.loop.rate_hz))
    dt = 1.0 / config.loop.rate_hz
    cmd: list[tuple[int, bytes, bool]] = []
    out: list[list[bytearray]] = []
    for k in range(ticks):
        t = k * dt
        got = [(fid, d, False) for fid, d in ecu.step(t, cmd)] + [(fid, d, False) for fid, d in sup.step(t)]
        out.append([can_frame(fid, d) for fid, d, _ in got])
        cmd = [(fid, d, False) for fid, d in core.step(t, got)]
    return out


class VirtualTime:
    """A clock and a sleep for the scheduler: sleeping advances the clock; every reading
    advances it by ``tick_s`` too, so a busy-wait ends."""

    def __init__(self, epoch_s: float = 1.8e9, tick_s: float = 1e-7) -> None:
        self.now = 1000.0
        self.epoch_s = epoch_s
        self.tick_s = tick_s

    def clock(self) -> float:
        self.now += self.tick_s
        return self.now

    def sleep(self, seconds: float) -> None:
        if seconds > 0.0:
            self.now += seconds

    def wall(self) -> float:
        return self.epoch_s + self.now


def attribute(path: Path, skip_threads: frozenset[int] = frozenset()) -> collections.Counter:
    """Allocations in a memray capture by innermost Python line (``file:line function``),
    without memray's own (:data:`PROFILER_FRAMES`) and the given memray thread ids."""
    import memray

    sites: collections.Counter = collections.Counter()
    for rec in memray.FileReader(str(path)).get_allocation_records():
        if memray.AllocatorType(rec.allocator).name in _FREES or rec.tid in skip_threads:
            continue
        native = [fn for fn, _, _ in rec.native_stack_trace()][:16]
        if PROFILER_FRAMES.intersection(native) or any("memray" in fn for fn in native):
            continue
        stack = rec.stack_trace()
        if stack and any(fn.endswith("framelog.py") and func in ("_run", "_loop", "drain_ring")
                         for func, fn, _ in stack):
            continue  # the log writer's work (its thread, or the ring drained between ticks)
        where = f"{os.path.basename(stack[0][1])}:{stack[0][2]} {stack[0][0]}" if stack else "(no Python frame)"
        sites[(where, native[0] if native else "?")] += rec.n_allocations
    return sites


def profile_loop(config: Any, ticks: int = 2000, warmup: int = 1500, out_dir: str | Path | None = None,
                 hook: Any = None, writer_thread: bool = False) -> dict[str, Any]:
    """Allocations per tick of the daemon's tick over ``ticks`` ticks after ``warmup`` ticks.

    :param hook: called as ``hook(loop)`` before the measured ticks (tests inject a fault).
    :param writer_thread: run the log writer thread beside the ticks, as the daemon does (it
        then shares CPython's float free list with the loop: when it holds many floats at
        once, a float of the loop is now and then allocated: see docs/limits.md), instead of
        draining the log ring between ticks.
    :returns: ``{"ticks", "allocations", "per_tick", "sites": [[where, native, count], ...],
        "state", "frames", "sent"}``.
    """
    import memray

    from .daemon import _Lifecycle, _Loop
    from .rt import ReloadFlag
    from .sdnotify import Notifier

    batches = record_batches(config, warmup + ticks + 2)
    vt = VirtualTime()
    link = ReplayLink(batches, vt.wall)
    tmp = tempfile.TemporaryDirectory(prefix="hil-alloc-")
    out = Path(out_dir) if out_dir is not None else Path(tmp.name) / "logs"
    life = _Lifecycle(Notifier(environ={}), ReloadFlag(), config.path, [])
    loop = _Loop(config, out, None, lambda cfg, consumed: link, life, clock=vt.clock, sleep=vt.sleep, wall=vt.wall,
                 threaded_log=writer_thread)
    drain = None if writer_thread else loop.flog.drain_ring
    try:
        for _ in range(warmup):
            loop.rk.wait()
            loop.tick()
            if drain is not None:
                drain()
        if hook is not None:
            hook(loop)
        capture = Path(tmp.name) / "ticks.bin"
        left = float(ticks)  # (a float counter: range() would make an int object per tick here)
        _fill_float_free_list()
        with memray.Tracker(str(capture), trace_python_allocators=True, native_traces=True):
            while left > 0.0:
                loop.rk.wait()
                loop.tick()
                if drain is not None:
                    drain()
                left -= 1.0
        sites = attribute(capture)
        total = sum(sites.values())
        state = loop.core.state.name
        frames, sent = link.frames, link.sent
    finally:
        loop.flog.close()
        loop.link.close()
        tmp.cleanup()
    return {"ticks": ticks, "warmup": warmup, "allocations": total, "per_tick": total / ticks,
            "sites": [[w, n, c] for (w, n), c in sites.most_common(40)], "state": state,
            "frames_received": int(frames), "frames_sent": int(sent), "writer_thread": writer_thread,
            "io": "replay of the raw link (kernel side not profiled here; see tests/vcan)"}


def _fill_float_free_list() -> None:
    """Leave CPython's float free list full (100 floats) before the capture starts. The list is
    shared by every thread: what the warm-up left in it, minus what memray's own machinery takes
    now and then during the capture, is all the slack the measured ticks have, and with a few
    floats less it ran dry once in some 300-2000 ticks (one PyFloat_FromDouble, at a varying tick:
    seen while adding the safety state of docs/safety.md). A tick that makes objects is still
    found (tests/unit/test_alloc.py injects one)."""
    floats = [i + 0.5 for i in range(300)]
    del floats


def format_profile(res: dict[str, Any]) -> str:
    lines = [f"daemon tick, {res['ticks']} ticks after {res['warmup']} warm-up ticks (state {res['state']}, "
             f"{res['frames_received']} frames received, {res['frames_sent']} sent): "
             f"{res['allocations']} allocations ({res['per_tick']:.3g} per tick)"]
    for where, native, n in res["sites"][:20]:
        lines.append(f"  {n:8d}  {where}  [{native}]")
    return "\n".join(lines)


__all__ = ["ReplayLink", "VirtualTime", "attribute", "can_frame", "cycling_scenario", "format_profile",
           "profile_loop", "record_batches", "PROFILER_FRAMES"]
