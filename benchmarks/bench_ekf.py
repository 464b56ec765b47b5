"""Per-step cost of GearboxEKF (fast) vs GearboxFilterpyEKF (reference) on the same data.

Usage: .venv/bin/python benchmarks/bench_ekf.py [--dt 1e-3 1e-4] [--steps 3000] [--runs 3]
Prints one JSON dict: the machine, then per observer step dt the per-step cost (µs) of
both filters (median and p99 over the steps after the warm-up, the median over the runs
of each run's figure), the speedup of the medians, and the largest relative differences
of the states and covariances between the two filters. A measurement, not a test:
numbers vary on a shared machine. The two filters run interleaved in blocks of
``--block`` steps so that both see the same background load.

Both filters call the same model kernels (:mod:`hil_runtime.observers.gearbox_model`,
pure-Python floats); the reference adds filterpy's ExtendedKalmanFilter (numpy matrix
algebra, copies, the 1x1 inverse) and the array-based public model functions.

Measured on the 2-core shared VM (AMD EPYC, Python 3.11.7, numpy 2.4), load average
2.7-3.7 (another job's VM running beside): fast 27-40 µs median at 1 ms (10 substeps),
11.5-17 µs at 0.1 ms; filterpy 64-111 / 50-83 µs (it calls the same, now faster, model
kernels); max rel state diff 1e-11, covariance 3e-14. Interleaved in one process with
the code before the float kernels, under the same load: fast 2.3-2.6x (1 ms) and
3.1-3.4x (0.1 ms) cheaper than before (then 60-98 / 38-60 µs; the old docstring quoted
93 / 68 µs, filterpy 132 / 109 µs).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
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


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "platform": platform.platform(),
        "loadavg_1min_start": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }


def run_pair(p, dt, us, zs, block):
    """Step both filters over the data, interleaved in blocks; per-step ns, and the differences."""
    n = len(us)
    obs = (GearboxEKF(p, dt), GearboxFilterpyEKF(p, dt))
    times = (np.empty(n), np.empty(n))
    xs = (np.empty((n, 6)), np.empty((n, 6)))
    ps = (np.empty((n, 6, 6)), np.empty((n, 6, 6)))
    for ob in obs:
        ob.reset(zs[0])
    clock = time.perf_counter_ns
    for k0 in range(0, n, block):
        k1 = min(n, k0 + block)
        for ob, t, x, pp in zip(obs, times, xs, ps):
            step = ob.step
            for k in range(k0, k1):
                t0 = clock()
                step(us[k], zs[k], dt)
                t[k] = clock() - t0
                x[k] = ob.x
                pp[k] = ob.P
    floor = np.array([1.0, 1.0, 1e-9, 1e-9, 1e-9, 1e-9])
    rel_x = float(np.max(np.abs(xs[0] - xs[1]) / np.maximum(np.abs(xs[1]), floor)))
    d = np.sqrt(np.einsum("kii->ki", ps[1]))
    rel_p = float(np.max(np.abs(ps[0] - ps[1]) / (d[:, :, None] * d[:, None, :])))
    return times, rel_x, rel_p


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dt", type=float, nargs="+", default=[1e-3, 1e-4])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--block", type=int, default=100, help="steps per filter before switching to the other")
    a = ap.parse_args()
    # the shipped filter features: flow-proportional Q (the control chamber is always on)
    p = GearboxObserverParams(sigma_flow_rel=1.0, sigma_pdot=5.0e6)
    out = {"machine": machine(), "steps": a.steps, "warmup": a.warmup, "runs": a.runs, "results": []}
    for dt in a.dt:
        us, zs = make_data(p, dt, a.steps + a.warmup)
        med = ([], [])
        p99 = ([], [])
        rel_x = rel_p = 0.0
        for _ in range(a.runs):
            times, rx, rp = run_pair(p, dt, us, zs, a.block)
            rel_x, rel_p = max(rel_x, rx), max(rel_p, rp)
            for i in (0, 1):
                t = times[i][a.warmup:] / 1e3
                med[i].append(float(np.median(t)))
                p99[i].append(float(np.percentile(t, 99)))
        fast, ref = float(np.median(med[0])), float(np.median(med[1]))
        out["results"].append({
            "dt_s": dt,
            "substeps": gm.n_substeps(p, dt),
            "fast_ekf_us_median": round(fast, 2),
            "fast_ekf_us_p99": round(float(np.median(p99[0])), 2),
            "fast_ekf_us_median_per_run": [round(v, 2) for v in med[0]],
            "filterpy_ekf_us_median": round(ref, 2),
            "filterpy_ekf_us_p99": round(float(np.median(p99[1])), 2),
            "filterpy_ekf_us_median_per_run": [round(v, 2) for v in med[1]],
            "speedup_median": round(ref / fast, 2),
            "max_rel_state_diff": rel_x,
            "max_rel_cov_diff": rel_p,
        })
    if hasattr(os, "getloadavg"):
        out["machine"]["loadavg_1min_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
