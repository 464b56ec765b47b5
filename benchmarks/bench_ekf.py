"""Per-step cost of GearboxEKF (fast) vs GearboxFilterpyEKF (reference) on the same data.

Usage: .venv/bin/python benchmarks/bench_ekf.py [--dt 1e-3] [--steps 3000]
Prints one JSON dict. A measurement, not a test: numbers vary on a shared machine.

Last measured (2-core shared machine, noisy: p99 is dominated by other load), with the
control-chamber sub-model and the flow-proportional Q:
  --dt 1e-3 (10 substeps): fast 93 us median, filterpy 132 us, speedup 1.42, max rel diff 7e-12
  --dt 1e-4 (1 substep):   fast 68 us median, filterpy 109 us, speedup 1.61, max rel diff 2e-12
(before the control chamber: fast ~50-60 us, 1.3-1.7x.) Not yet optimised; cProfile split of
the fast step at 1 ms: propagate 44 % (its ISO 6358 calls alone 17 %), transition_jacobian 20 %,
measurement update 12 %, process_noise 9 %, ValveDelay 5 %.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hil_runtime.observers import gearbox_model as gm
from hil_runtime.observers.ekf import GearboxEKF, GearboxFilterpyEKF, GearboxObserverParams

SEQ = [(0.0, 1.0), (1.0, 1.0), (1.0, 0.0), (1.0, 1.0), (0.0, 0.0), (0.6, 0.3)]


def make_data(p, dt, n, seed=0):
    rng = np.random.default_rng(seed)
    xt = gm.rest_state(p, -0.012)
    cc = gm.control_rest_state(p, -0.012)
    valves = gm.ValveDelay(2, p.valve_delay_on_s, p.valve_delay_off_s, dt, p.valve_ramp_s)
    us, zs = [], []
    for k in range(n):
        u = SEQ[int(k * dt / 0.1) % len(SEQ)]
        gm.propagate(p, xt, valves.step(u, dt), dt, cc, out=xt)
        us.append(u)
        zs.append(float(np.round((xt[4] + rng.normal(0.0, 2e-5)) / 1e-5) * 1e-5))
    return us, zs


def time_steps(ob, us, zs, dt, warmup):
    ob.reset(zs[0])
    times = np.empty(len(us))
    xs = np.empty((len(us), 6))
    clock = time.perf_counter_ns
    for k in range(len(us)):
        t0 = clock()
        ob.step(us[k], zs[k], dt)
        times[k] = clock() - t0
        xs[k] = ob.x
    t = times[warmup:] / 1e3
    return float(np.median(t)), float(np.percentile(t, 99)), xs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=300)
    a = ap.parse_args()
    # the shipped filter features: flow-proportional Q (the control chamber is always on)
    p = GearboxObserverParams(sigma_flow_rel=1.0, sigma_pdot=5.0e6)
    us, zs = make_data(p, a.dt, a.steps + a.warmup)
    fast_med, fast_p99, xa = time_steps(GearboxEKF(p, a.dt), us, zs, a.dt, a.warmup)
    ref_med, ref_p99, xb = time_steps(GearboxFilterpyEKF(p, a.dt), us, zs, a.dt, a.warmup)
    floor = np.array([1.0, 1.0, 1e-9, 1e-9, 1e-9, 1e-9])
    rel = float(np.max(np.abs(xa - xb) / np.maximum(np.abs(xb), floor)))
    print(json.dumps({
        "dt_s": a.dt,
        "substeps": gm.n_substeps(p, a.dt),
        "steps": a.steps,
        "fast_ekf_us_median": round(fast_med, 2),
        "fast_ekf_us_p99": round(fast_p99, 2),
        "filterpy_ekf_us_median": round(ref_med, 2),
        "filterpy_ekf_us_p99": round(ref_p99, 2),
        "speedup_median": round(ref_med / fast_med, 2),
        "max_rel_state_diff": rel,
    }))


if __name__ == "__main__":
    main()
