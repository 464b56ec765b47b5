"""``hil-runtime run``: the control daemon on a real bus and a wall clock.

Each tick, on an absolute deadline of the monotonic clock: drain the bus, run
the core's four stages (timed separately), send, record. A tick that overruns
skips the deadlines it missed (counted, reported in the status frame), never
bursts. SIGINT/SIGTERM: the safe command is sent, logs are flushed, the report
is written, exit 0.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import can

from .core import RuntimeCore
from .framelog import FrameLog
from .recorder import Recorder, build_report
from .rt import StopFlag, accepted_ids, drain, open_bus, own_echo_ids
from .scheduler import RateKeeper
from .sil import gear_names

log = logging.getLogger("hil_runtime.daemon")

SIGNAL_COLUMNS = ("t_s", "state", "z_mm", "est_x_mm", "est_v_m_s", "est_p1_kpa", "est_p2_kpa", "cmd0", "cmd1",
                  "setpoint")


def run_daemon(config: Any, out_dir: str | Path, *, duration_s: float | None = None,
               stop: StopFlag | None = None, scenario_name: str | None = None) -> dict[str, Any]:
    out = Path(out_dir)
    dt = 1.0 / config.loop.rate_hz
    observer = config.observer.cls(config.observer.params, dt)
    controller = config.controller.cls(config.controller.params, dt)
    core = RuntimeCore(config, observer, controller)
    max_ticks = int(min(duration_s or 600.0, 600.0) * config.loop.rate_hz) + 16
    rec = Recorder(capacity_ticks=max_ticks, max_ticks=max_ticks)
    core.truth_sink = rec.truth_sink
    stop = stop if stop is not None else StopFlag()
    truth = config.frames.truth.messages if config.frames.truth is not None else []
    consumed = [config.frames.position.message, config.frames.setpoint.message, *truth]
    bus = open_bus(config, consumed)
    f = config.frames
    skip = own_echo_ids(config, [f.command.message, f.status.message, f.estimate.message])
    accept = accepted_ids(config, consumed)
    flog = FrameLog(out, config.logging.frame_format, flush_interval_s=config.logging.flush_interval_s,
                    threaded=True, signal_columns=SIGNAL_COLUMNS if config.logging.signals else None)
    log.info("running %s on %s:%s at %.0f Hz, logging to %s", config.rig, config.bus.interface,
             config.bus.channel, config.loop.rate_hz, out)
    rk = RateKeeper(dt, spin_s=config.loop.spin_us * 1e-6)
    frames: list = []
    msgs: list = []
    perf = time.perf_counter
    tx_errors = 0
    prev_wake = None
    t_origin = rk.start_s
    try:
        while not stop:
            rk.wait()
            woke = rk.last_wakeup_s
            period_err_us = abs((woke - prev_wake) - dt) * 1e6 if prev_wake is not None else 0.0
            prev_wake = woke
            t = woke - t_origin
            if duration_s is not None and t >= duration_s:
                break
            core.missed_ticks = rk.missed
            core.logging_degraded = flog.degraded
            t0 = perf()
            drain(bus, frames, msgs, skip, accept)
            core.rx(t, frames)
            t1 = perf()
            core.observe()
            t2 = perf()
            core.control()
            t3 = perf()
            for fid, data in core.tx():
                m = can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=time.time())
                try:
                    bus.send(m, timeout=0)
                except can.CanError as exc:
                    tx_errors += 1
                    if tx_errors == 1 or tx_errors % 1000 == 0:
                        log.warning("send failed (%d so far): %s", tx_errors, exc)
                    continue
                msgs.append(m)
            t4 = perf()
            rec.record(core, period_err_us, (t0, t1, t2, t3, t4))
            for m in msgs:
                flog.frame(m)
            if config.logging.signals:
                est = core.observer.estimate
                flog.signals((round(t, 6), core.state.name, _mm(core.z), _mm(est.position_m),
                              round(est.velocity_m_s, 5), round(float(est.pressures_pa[0]) / 1e3, 3),
                              round(float(est.pressures_pa[1]) / 1e3, 3), core.command[0], core.command[1],
                              core.setpoint))
    finally:
        # safe output on the way out, whatever stopped us; then close the bus and flush the
        # logs even if announcing failed
        reason = "shutdown" if stop.signum is None else f"signal {stop.signum}"
        try:
            for fid, data in core.shutdown(reason):
                m = can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=time.time())
                bus.send(m, timeout=0.05)
                flog.frame(m)
        except Exception as exc:  # noqa: BLE001 - the bus and the logs must still be closed
            log.error("could not send the safe command on shutdown: %s", exc)
        finally:
            try:
                bus.shutdown()
            finally:
                flog.close()
    arrays = rec.arrays()
    names = gear_names(config)
    report = build_report(
        rig=config.rig, scenario=scenario_name, duration_s=float(arrays["t_s"][-1]) if arrays["t_s"].size else 0.0,
        rate_hz=config.loop.rate_hz, core=core, arrays=arrays, missed=rk.missed, observer_type=config.observer.type,
        target_of=controller.target_position, name_of=lambda v: names.get(int(v), str(v)),
        extra={"mode": "realtime", "tx_errors": tx_errors, "logging_degraded": flog.degraded,
               "frame_log": str(flog.path), "recorded_window_s": rec.window_s()},
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    log.info("stopped; report in %s", out / "report.json")
    return report


def _mm(v: float | None) -> float | str:
    return "" if v is None else round(v * 1e3, 4)
