"""Cost of the gearbox truth plant per 1 ms ``advance`` (pure Python inner loop).

    .venv/bin/python benchmarks/bench_plant.py [--reps N] [--step S]

Prints median / p99 / max microseconds per ``advance(0.001, u)`` and per ``measure()``
in three phases: at rest (valves vented), during shifts (a repeating Neutral -> High ->
Neutral -> Low -> Neutral valve sequence, 150 ms per phase) and holding a gear with
supply on. The target (issue) is a median of about 150-250 us per 1 ms advance.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from hil_runtime.params import build
from sim_ecu.plants.gearbox import GearboxPlant, GearboxPlantParams

SHIFT_SEQUENCE = ((1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (1.0, 1.0))  # High, Neutral, Low, Neutral


def _stats(samples_ns: list[int]) -> str:
    us = sorted(s / 1000.0 for s in samples_ns)
    p99 = us[min(len(us) - 1, int(0.99 * len(us)))]
    return f"median {statistics.median(us):7.1f} us   p99 {p99:7.1f} us   max {us[-1]:8.1f} us   (n={len(us)})"


def bench(reps: int, step_s: float | None) -> None:
    overrides = {} if step_s is None else {"integration_step_s": step_s}
    params = build(GearboxPlantParams, overrides, "plant.params")
    plant = GearboxPlant(params, np.random.default_rng(1))
    dt = 1e-3
    clock = time.perf_counter_ns
    print(f"integration_step_s = {params.integration_step_s:g} s "
          f"({int(round(dt / params.integration_step_s))} substeps per 1 ms advance), {reps} advances per phase")

    # warm-up
    plant.reset(0.0)
    for _ in range(200):
        plant.advance(dt, (1.0, 0.0))

    # at rest, valves vented
    plant.reset(0.0)
    u = (0.0, 0.0)
    rest = []
    for _ in range(reps):
        t0 = clock()
        plant.advance(dt, u)
        rest.append(clock() - t0)

    # shifting: 150 ms per phase of the sequence
    plant.reset(0.0)
    shift = []
    meas = []
    for k in range(reps):
        u = SHIFT_SEQUENCE[(k // 150) % len(SHIFT_SEQUENCE)]
        t0 = clock()
        plant.advance(dt, u)
        t1 = clock()
        plant.measure()
        t2 = clock()
        shift.append(t1 - t0)
        meas.append(t2 - t1)

    # holding High with supply on (settled)
    hold = []
    plant.reset(0.0)
    for _ in range(400):
        plant.advance(dt, (1.0, 0.0))
    for _ in range(reps):
        t0 = clock()
        plant.advance(dt, (1.0, 0.0))
        hold.append(clock() - t0)

    print(f"advance(1 ms) at rest, vented : {_stats(rest)}")
    print(f"advance(1 ms) shifting        : {_stats(shift)}")
    print(f"advance(1 ms) holding High    : {_stats(hold)}")
    print(f"measure()                     : {_stats(meas)}")
    med = statistics.median(shift) / 1e9
    print(f"real-time factor while shifting (median): {dt / med:.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3000, help="advances per phase (default 3000)")
    ap.add_argument("--step", type=float, default=None, help="override integration_step_s (s)")
    args = ap.parse_args()
    bench(args.reps, args.step)


if __name__ == "__main__":
    main()
