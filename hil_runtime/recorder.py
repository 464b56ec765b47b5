"""Per-tick recording of internal signals, and the report built from it.

The recorder appends into preallocated numpy columns (grown by doubling, so a
tick costs a few scalar stores, not an allocation). Both the SIL runner and the
real-time daemon fill it the same way, so ``report.json`` has the same keys and
meaning in both (issue 2).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .core import RuntimeCore, State

TICK_COLUMNS = (
    "t_s", "z_m", "est_x_m", "est_v_m_s", "est_p1_pa", "est_p2_pa",
    "cmd0", "cmd1", "state", "setpoint", "enable",
    "period_err_us", "step_us", "rx_us", "observer_us", "controller_us", "tx_us",
)
TRUTH_COLUMNS = ("t_s", "p1_pa", "p2_pa", "T1_k", "T2_k", "x_m", "v_m_s")
_TRUTH_MAP = {
    "TruePressure1": "p1_pa", "TruePressure2": "p2_pa",
    "TrueTemperature1": "T1_k", "TrueTemperature2": "T2_k",
    "TruePosition": "x_m", "TrueVelocity": "v_m_s",
}


class _Columns:
    """Rows of float columns; grows by doubling up to ``max_rows``, then keeps the newest half."""

    def __init__(self, names: tuple[str, ...], capacity: int, max_rows: int | None = None) -> None:
        self.names = names
        self.index = {n: i for i, n in enumerate(names)}
        self.data = np.full((max(1, capacity), len(names)), np.nan)
        self.n = 0
        self.max_rows = max_rows
        self.dropped = 0

    def row(self) -> np.ndarray:
        if self.n == self.data.shape[0]:
            if self.max_rows is not None and self.n >= self.max_rows:
                keep = self.n // 2
                self.data[:keep] = self.data[self.n - keep: self.n]
                self.dropped += self.n - keep
                self.n = keep
                r = self.data[self.n]
                self.n += 1
                return r
            grown = np.full((2 * self.data.shape[0], len(self.names)), np.nan)
            grown[: self.n] = self.data
            self.data = grown
        r = self.data[self.n]
        self.n += 1
        return r

    def col(self, name: str) -> np.ndarray:
        return self.data[: self.n, self.index[name]]


class Recorder:
    """Records what the daemon core saw and did, tick by tick, plus received truth."""

    def __init__(self, capacity_ticks: int = 20_000, max_ticks: int | None = None) -> None:
        # a daemon running for days keeps a bounded window (the frame log keeps everything)
        self.ticks = _Columns(TICK_COLUMNS, capacity_ticks, max_ticks)
        self.truth = _Columns(TRUTH_COLUMNS, max(16, capacity_ticks // 10),
                              None if max_ticks is None else max(16, max_ticks // 5))
        self._pending: dict[str, float] = {}
        self._truth_t = math.nan

    # the core calls this for monitor-only (truth) frames
    def truth_sink(self, t_s: float, name: str, values: dict[str, float]) -> None:
        if self._pending and t_s != self._truth_t:
            self._flush_truth()
        self._truth_t = t_s
        for sig, v in values.items():
            col = _TRUTH_MAP.get(sig)
            if col is not None:
                self._pending[col] = v
        if "p1_pa" in self._pending and "x_m" in self._pending:
            self._flush_truth()

    def _flush_truth(self) -> None:
        r = self.truth.row()
        r[:] = np.nan
        r[0] = self._truth_t
        idx = self.truth.index
        for k, v in self._pending.items():
            r[idx[k]] = v
        self._pending.clear()

    def record(self, core: RuntimeCore, period_err_us: float = 0.0,
               stamps: tuple[float, float, float, float, float] | None = None) -> None:
        """One tick. ``stamps``: perf-counter seconds before rx, after rx, observer, controller and tx."""
        r = self.ticks.row()
        est = core.observer.estimate
        r[0] = core.t_s
        r[1] = core.z if core.z is not None else math.nan
        r[2] = est.position_m if core.observer_started else math.nan
        r[3] = est.velocity_m_s if core.observer_started else math.nan
        r[4] = est.pressures_pa[0] if core.observer_started else math.nan
        r[5] = est.pressures_pa[1] if core.observer_started else math.nan
        cmd = core.command
        r[6] = cmd[0]
        r[7] = cmd[1] if cmd.shape[0] > 1 else math.nan
        r[8] = int(core.state)
        r[9] = core.setpoint
        r[10] = 1.0 if core.enable else 0.0
        r[11] = period_err_us
        if stamps is not None:
            t0, t1, t2, t3, t4 = stamps
            r[12] = (t4 - t0) * 1e6
            r[13] = (t1 - t0) * 1e6
            r[14] = (t2 - t1) * 1e6
            r[15] = (t3 - t2) * 1e6
            r[16] = (t4 - t3) * 1e6

    def window_s(self) -> float:
        t = self.ticks.col("t_s")
        return float(t[-1] - t[0]) if t.size else 0.0

    def arrays(self) -> dict[str, np.ndarray]:
        out = {n: self.ticks.col(n).copy() for n in TICK_COLUMNS}
        if self._pending:
            self._flush_truth()
        for n in TRUTH_COLUMNS:
            out["truth_" + n] = self.truth.col(n).copy()
        return out


def _stats(values: np.ndarray) -> dict[str, float | None]:
    v = values[np.isfinite(values)]
    if not v.size:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": round(float(np.percentile(v, 50)), 3), "p99": round(float(np.percentile(v, 99)), 3),
            "max": round(float(v.max()), 3)}


def pressure_rmse_kpa(arrays: dict[str, np.ndarray]) -> dict[str, float | None]:
    """RMS of estimated minus true chamber pressure, over the truth samples (kPa).

    Each truth frame is paired with the estimate of the tick that received it;
    the ECU sends truth and position from the same plant instant, so that
    estimate is the one that has just used that position sample.
    """
    t = arrays["t_s"]
    tt = arrays["truth_t_s"]
    out: dict[str, float | None] = {}
    if not tt.size or not t.size:
        return {"ch1": None, "ch2": None}
    # only truth received inside the recorded tick window, paired with exactly its tick
    idx = np.clip(np.searchsorted(t, tt), 0, t.size - 1)
    paired = (tt >= t[0]) & (tt <= t[-1]) & (np.abs(t[idx] - tt) < 1e-9)
    idx = idx[paired]
    for ch, est_col, true_col in (("ch1", "est_p1_pa", "truth_p1_pa"), ("ch2", "est_p2_pa", "truth_p2_pa")):
        err = arrays[est_col][idx] - arrays[true_col][paired]
        err = err[np.isfinite(err)]
        out[ch] = round(float(np.sqrt(np.mean(err * err))) / 1e3, 3) if err.size else None
    return out


def moves(arrays: dict[str, np.ndarray], target_of, name_of, tol_m: float = 0.5e-3,
          final_window_s: float = 0.02, safe_command: tuple[float, ...] | None = None) -> list[dict[str, Any]]:
    """One entry per setpoint change while ACTIVE (and per re-activation): settle time,
    overshoot, final error, valve switches. A move ends at the next move or when the daemon
    leaves ACTIVE; ``safe_command`` is what the valves held before the first tick."""
    t = arrays["t_s"]
    sp = arrays["setpoint"]
    state = arrays["state"]
    z = arrays["z_m"].copy()
    # hold the last measurement through ticks without a fresh one
    for i in range(1, z.size):
        if not np.isfinite(z[i]):
            z[i] = z[i - 1]
    cmd = np.stack([arrays["cmd0"], np.nan_to_num(arrays["cmd1"])], axis=1)
    active = state == int(State.ACTIVE)
    starts: list[int] = []
    ends: list[int] = []
    prev = math.nan
    for i in range(t.size):
        if not active[i] or not np.isfinite(sp[i]):
            if not active[i]:
                prev = math.nan  # re-activation with the same gear is a new move
            continue
        if sp[i] != prev:
            starts.append(i)
            prev = sp[i]
    for k, i0 in enumerate(starts):
        nxt = starts[k + 1] if k + 1 < len(starts) else t.size
        inactive = np.nonzero(~active[i0:nxt])[0]
        ends.append(i0 + int(inactive[0]) if inactive.size else nxt)
    result = []
    for k, i0 in enumerate(starts):
        i1 = ends[k]
        target = target_of(sp[i0])
        x0 = z[i0]
        if k == 0:
            # from: the gear whose position is nearest to where the piston started
            cands = [(abs(target_of(g) - x0), g) for g in (0, 1, 2)]
            from_name = name_of(min(cands)[1]) if np.isfinite(x0) else None
        else:
            from_name = name_of(sp[starts[k - 1]])
        seg = slice(i0, i1)
        ts, zs = t[seg], z[seg]
        err = np.abs(zs - target)
        outside = np.nonzero(~(err <= tol_m))[0]
        if outside.size == 0:
            settle_i = 0
        elif outside[-1] + 1 < zs.size:
            settle_i = int(outside[-1]) + 1
        else:
            settle_i = None
        direction = math.copysign(1.0, target - x0) if np.isfinite(x0) and target != x0 else 1.0
        over = np.nanmax(direction * (zs - target)) if zs.size else math.nan
        tail = ts >= ts[-1] - final_window_s
        final_err = abs(float(np.nanmean(zs[tail])) - target) if zs.size else math.nan
        c = cmd[seg]
        switches = int(np.count_nonzero(np.any(np.diff(c, axis=0) != 0, axis=1))) if c.shape[0] > 1 else 0
        before = cmd[i0 - 1] if i0 > 0 else (np.asarray(safe_command, dtype=float) if safe_command is not None else None)
        if before is not None and np.any(cmd[i0] != before):
            switches += 1
        superseded = settle_i is None and k + 1 < len(starts)
        entry = {
            "from": from_name,
            "to": name_of(sp[i0]),
            "t_start_s": round(float(t[i0]), 6),
            "settle_time_s": None if settle_i is None else round(float(ts[settle_i] - t[i0]), 6),
            "overshoot_mm": round(max(0.0, float(over)) * 1e3, 4),
            "final_error_mm": round(final_err * 1e3, 4),
            "valve_switches": switches,
            "target_mm": round(target * 1e3, 4),
        }
        if superseded:
            entry["superseded"] = True
        result.append(entry)
    return result


def build_report(*, rig: str, scenario: str | None, duration_s: float, rate_hz: float, core: RuntimeCore,
                 arrays: dict[str, np.ndarray], missed: int, observer_type: str, target_of, name_of,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    report: dict[str, Any] = {
        "rig": rig,
        "scenario": scenario,
        "duration_s": round(duration_s, 6),
        "loop": {
            "rate_hz": rate_hz,
            "ticks": int(arrays["t_s"].size),
            "missed": int(missed),
            "period_error_us": _stats(arrays["period_err_us"]),
            "step_us": _stats(arrays["step_us"]),
            "stage_us": {name: _stats(arrays[f"{name}_us"]) for name in ("rx", "observer", "controller", "tx")},
        },
        "observer": {"type": observer_type, "pressure_rmse_kpa": pressure_rmse_kpa(arrays)},
        "moves": moves(arrays, target_of, name_of, safe_command=tuple(core.safe_command[:2])),
        "frames": core.summary(),
        "state_changes": [c.as_dict() for c in core.state_changes],
    }
    if extra:
        report.update(extra)
    return report
