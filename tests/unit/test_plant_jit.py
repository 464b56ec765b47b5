"""The gearbox plant's numba build (plant.params.jit) against its pure-Python kernel.

Both run the same source (sim_ecu.plants.gearbox.advance_kernel / history_at); numba compiles
it without fast-math, so every float must come out the same: the trajectories are compared
with ==, not a tolerance. The sensor noise stays in Python (numpy Generator): the random
sequence, hence every SIL number, is the same either way.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_runtime.errors import ConfigError
from hil_runtime.params import build
from sim_ecu.plants import gearbox
from sim_ecu.plants.gearbox import GearboxPlant, GearboxPlantParams


def _plant(jit: str, seed: int = 7, **over) -> GearboxPlant:
    return GearboxPlant(GearboxPlantParams(jit=jit, **over), np.random.default_rng(seed))


def _snapshot(pl: GearboxPlant) -> tuple:
    tr = pl.truth
    return (pl.time_s, pl._x, pl._v, pl._xf, pl._vf, pl._m1, pl._u1, pl._m2, pl._u2, pl._mc, pl._uc,
            tuple(pl._open), tuple(pl._target), tuple(tuple(q) for q in pl._pending), pl._hist_i,
            tuple(float(t) for t in pl._hist_t), tuple(float(x) for x in pl._hist_x),
            tr.position_m, tr.velocity_m_s, tuple(tr.pressures_pa), tuple(tr.temperatures_k),
            tuple(sorted(tr.extra.items())))


def _commands(n: int, seed: int, dt: float) -> list[tuple[float, float]]:
    """Shifts N -> High -> N -> Low -> N (into both end stops: impacts, the FP shoulder), then
    random switching patterns held 1-60 ms with a few proportional and out-of-range values (the
    clamp) and NaN (counts as vented)."""
    def held(u, ms):
        return [u] * max(1, round(ms * 1e-3 / dt))

    out = held((1.0, 0.0), 150) + held((1.0, 1.0), 60) + held((0.0, 1.0), 150) + held((1.0, 1.0), 60)
    rng = np.random.default_rng(seed)
    patterns = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
    while len(out) < n:
        u = patterns[int(rng.integers(4))]
        r = rng.random()
        if r < 0.05:
            u = (float(rng.random()), 1.7)
        elif r < 0.07:
            u = (math.nan, -0.5)
        out += held(u, float(rng.integers(1, 60)))
    return out[:n]


def _run(pl: GearboxPlant, cmds, dt: float) -> list[tuple]:
    traj = []
    for k, u in enumerate(cmds):
        pl.advance(dt, u)
        if k == len(cmds) // 3:
            pl.set_supply_pa(7.0e5)  # a supply drop mid-run (fault injection's path)
        if k == len(cmds) // 2:
            pl.set_chamber_state(2, 1.2e6)  # a scenario setting a chamber directly
        traj.append(_snapshot(pl) + (pl.measure(), pl.measure_supply(), pl.delayed_position()))
    return traj


@pytest.fixture(scope="module")
def numba_kernels():
    pytest.importorskip("numba")
    from sim_ecu.plants import _jit

    return _jit.build()


@pytest.mark.parametrize("dt,n,seed", [(1e-3, 600, 1),  # the SIL and sim-ecu period: 20 substeps
                                       (0.37e-3, 1500, 2),  # not a multiple of the step: 8 substeps of 46.25 us
                                       (2e-5, 25000, 3)])  # shorter than the step: 1 substep each
def test_numba_trajectory_equals_python_bit_for_bit(numba_kernels, dt, n, seed):
    cmds = _commands(n, seed, dt)
    py = _plant("python")
    nb = _plant("numba")
    assert py._kernel is gearbox.advance_kernel and nb._kernel is numba_kernels["advance_kernel"]
    a = _run(py, cmds, dt)
    b = _run(nb, cmds, dt)
    assert len(a) == len(b) == n
    for k, (sa, sb) in enumerate(zip(a, b)):
        assert sa == sb, f"tick {k}: first difference at field {next(i for i, (x, y) in enumerate(zip(sa, sb)) if x != y)}"
    # the run went through the interesting paths: moves to both end stops and back, valve events
    xs = [s[1] for s in a]
    assert max(xs) > 0.011 and min(xs) < -0.011
    # the same random sequence was drawn (sensor noise): the generators end in the same state
    assert py.rng.bit_generator.state == nb.rng.bit_generator.state
    assert all(type(v) is float for v in a[-1][-3:]) and all(type(v) is float for v in b[-1][-3:])


def test_numba_equals_python_after_reset_and_from_an_end_stop(numba_kernels):
    cmds = _commands(300, 4, 1e-3)
    py, nb = _plant("python", seed=3), _plant("numba", seed=3)
    _run(py, cmds, 1e-3)
    _run(nb, cmds, 1e-3)
    py.reset(0.012)
    nb.reset(0.012)
    assert _snapshot(py) == _snapshot(nb)
    assert _run(py, cmds, 1e-3) == _run(nb, cmds, 1e-3)


def test_numba_kernels_are_the_python_source(numba_kernels):
    assert numba_kernels["advance_kernel"].py_func.__code__ is gearbox.advance_kernel.__code__
    assert numba_kernels["history_at"].py_func.__code__ is gearbox.history_at.__code__
    # compiled once, for the argument types advance() passes (warm-up at build)
    pl = _plant("numba")
    for _ in range(5):
        pl.advance(1e-3, (1.0, 0.0))
    assert len(numba_kernels["advance_kernel"].signatures) == 1


def test_jit_numba_without_numba_is_a_clear_error_and_auto_falls_back(monkeypatch, caplog):
    from sim_ecu.plants import _jit

    def no_numba():
        raise ImportError("No module named 'numba'")

    monkeypatch.setattr(_jit, "build", no_numba)
    monkeypatch.setattr(gearbox, "_JIT_NOTED", [])
    with pytest.raises(ConfigError, match=r"plant.params.jit: 'numba' needs numba .*pip install 'hil-runtime\[jit\]'"):
        _plant("numba")
    with caplog.at_level("INFO", logger="sim_ecu.plants.gearbox"):
        pl = _plant("auto")
    assert pl._kernel is gearbox.advance_kernel and pl._history_at is gearbox.history_at
    assert isinstance(pl._hist_t, list)
    assert "pure-Python kernel" in caplog.text
    assert _plant("python")._kernel is gearbox.advance_kernel


def test_jit_param_is_checked_and_settable_from_the_command_line():
    from pathlib import Path

    from hil_runtime.config import load_config

    assert build(GearboxPlantParams, {}, "plant.params").jit == "auto"
    with pytest.raises(ConfigError, match="plant.params.jit"):
        build(GearboxPlantParams, {"jit": "on"}, "plant.params")
    cfg = Path(__file__).resolve().parents[2] / "configs" / "gearbox.yaml"
    assert load_config(cfg, []).plant.params.jit == "auto"  # documented in the shipped config
    assert load_config(cfg, ["plant.params.jit=python"]).plant.params.jit == "python"
