"""Control model of the electro-pneumatic gearbox actuator (what observers assume).

Structure and coordinates follow ``docs/gearbox-model.md``; the equations are the
nonlinear model behind seed 000 (Szabo et al., eq. 1 state vector). This is the
*control* model: simpler than the plant in ``sim_ecu`` and with its own parameter
values (DESIGN.md §4):

* no dry friction (the plant's Coulomb/Stribeck friction is lumped into ``d_f``),
* the control chamber is at constant pressure ``p_sup`` (no air-spring dynamics),
  so while the main piston (MP) is in contact with the floating piston (FP), i.e.
  ``x > 0``, the FP adds a constant force ``-(p_sup - p_atm) A_c`` and its mass,
* no valve dynamics: a command ``u in [0, 1]`` is a proportional opening, supply
  conductance ``u C_in`` and exhaust conductance ``(1 - u) C_ex`` (ISO 6358, shared
  helpers in :mod:`hil_runtime.physics`).

State ``x = [p1, p2, m1, m2, x_MP, v_MP]`` (Pa, Pa, kg, kg, m, m/s), inputs
``u = (sol1, sol2)``. Per chamber (open system, ideal gas, ``T_i = p_i V_i / (m_i R)``,
the temperature that mass and pressure imply)::

    dm_i/dt = q_sup,i - q_exh,i
    dp_i/dt = kappa R / V_i * (T_up q_sup,i - T_up q_exh,i)      (enthalpy flows)
              - kappa p_i / V_i * dV_i/dt                        (work term)
              + (kappa - 1) hA_i (T_amb - T_i) / V_i             (wall heat transfer)

with ``T_up`` the temperature of the upstream node of each path (``T_sup`` when
filling, ``T_i`` when exhausting, ``T_amb`` for back-flow from the exhaust).
Mechanics: ``M dv/dt = p1 A1 - p2 A2 - p_atm (A1 - A2) - d_f v [- (p_sup - p_atm) A_c]``.

Hybrid modes (seed §3.2 "multiple hybrid states", switched by piston position and
valve state through the forces):

* ``MODE_FREE``: the MP moves (mass ``m_MP``, plus ``m_FP`` and the FP force for x > 0);
* ``MODE_LOW`` / ``MODE_HIGH``: at an end stop with the net force pushing into it:
  x clamped, v = 0, dx/dt = dv/dt = 0;
* ``MODE_NEUTRAL``: x = 0 exactly, v = 0, the force pushes the MP up from below and the
  FP pushes it back from above (the pneumatic detent of the doc).

Discretisation (:func:`propagate`): **fixed explicit-Euler substeps** of at most
``max_substep_s`` (default 100 µs): ``n = ceil(dt / max_substep_s)``, ``h = dt / n``.
Why Euler and not RK4: the right-hand side is piecewise (flow regimes, FP contact,
stops) so the higher order of RK4 is mostly lost at the switching points, and an Euler
substep costs one evaluation instead of four (this runs inside the 1 kHz loop).
Stability: the fastest eigenvalue is the pressure/flow pole near equilibrium in the
laminar band (≈ 2.7e3 1/s for 15 cm^3 dead volume) and the pneumatic spring
(≈ 600 rad/s); with h = 100 µs, |lambda h| ≈ 0.27 and omega h ≈ 0.06, well inside the
Euler stability region, so any observer step (10 µs, 100 µs, 1 ms) is stable.
End-stop impacts are inelastic: a substep that would cross a stop ends on the stop with
v = 0; a substep that crosses x = 0 from above while the detent forces hold is captured
at the detent. Pressures are kept in [0.5 p_atm, 1.2 p_sup] and masses so that the
implied temperature stays in [T_MIN_K, T_MAX_K] (:func:`bound_state`).

The discrete transition Jacobian (:func:`transition_jacobian`) is
``F = (I + h J(x_k, u))^n``: the substep Jacobian of the explicit-Euler map, with the
continuous Jacobian ``J`` (:func:`jacobian`, analytic) frozen at the start of the step
(one Jacobian per observer step instead of one per substep; exact when n = 1).
The Dirac-like force jump at the FP contact and the mode switches are not
differentiated (standard for hybrid EKFs).

All functions take plain floats / small preallocated numpy arrays and allocate
nothing unless no ``out`` is given.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..params import param
from ..physics import (
    KAPPA_AIR,
    LAMINAR_RATIO,
    P_ATM,
    R_AIR,
    RHO_ANR,
    T_AMB,
    T_ANR,
    iso6358_mass_flow,
)

MODE_FREE = 0
MODE_LOW = 1
MODE_HIGH = 2
MODE_NEUTRAL = 3

# Bounds on the implied chamber temperature used to keep masses physical (K).
# Adiabatic exhaust from 9.5 bar could cool to ~155 K in the isentropic limit;
# filling from 293 K supply heats to at most kappa*T_sup ~ 410 K.
T_MIN_K = 120.0
T_MAX_K = 600.0

_K = KAPPA_AIR
_KR = KAPPA_AIR * R_AIR
_KM1 = KAPPA_AIR - 1.0


@dataclasses.dataclass
class GearboxModelParams:
    """Control-model parameters (SI). Defaults: nominal values near the plant's."""

    A1: float = param(2.4e-3, unit="m^2", min=0.0, min_exclusive=True, max=0.1,
                      doc="chamber-1 (Low side) piston area, pushes the MP towards +x")
    A2: float = param(1.6e-3, unit="m^2", min=0.0, min_exclusive=True, max=0.1,
                      doc="chamber-2 (High side, annular) piston area, pushes towards -x; A2 < A1")
    A_c: float = param(1.4e-3, unit="m^2", min=0.0, max=0.1,
                       doc="floating-piston (control chamber) area; A1 - A2 < A_c < A1")
    x_low: float = param(-0.012, unit="m", min=-0.2, max=0.0, min_exclusive=False,
                         doc="Low end stop (MP position, Neutral = 0)")
    x_high: float = param(0.012, unit="m", min=0.0, max=0.2,
                          doc="High end stop (MP position)")
    V1_dead: float = param(15e-6, unit="m^3", min=0.0, min_exclusive=True, max=1e-2,
                           doc="chamber-1 volume at x = x_low (dead volume incl. port and pipe)")
    V2_dead: float = param(15e-6, unit="m^3", min=0.0, min_exclusive=True, max=1e-2,
                           doc="chamber-2 volume at x = x_high")
    m_MP: float = param(1.5, unit="kg", min=0.0, min_exclusive=True, max=100.0,
                        doc="moving mass of the main piston, rod, shift finger and linkage")
    m_FP: float = param(0.25, unit="kg", min=0.0, max=100.0,
                        doc="floating-piston mass (added while in contact, x > 0)")
    p_sup: float = param(9.5e5, unit="Pa", min=1.2e5, max=3e6,
                         doc="supply pressure (absolute); also the assumed control-chamber pressure")
    T_sup: float = param(293.15, unit="K", min=200.0, max=400.0, doc="supply air temperature")
    p_atm: float = param(P_ATM, unit="Pa", min=5e4, max=1.2e5, doc="ambient (exhaust) pressure, absolute")
    T_amb: float = param(T_AMB, unit="K", min=200.0, max=400.0, doc="ambient and wall temperature")
    C_in: float = param(1.0e-8, unit="m^3/(s Pa)", min=0.0, max=1e-6,
                        doc="ISO 6358 sonic conductance supply -> chamber of a fully open valve")
    C_ex: float = param(1.2e-8, unit="m^3/(s Pa)", min=0.0, max=1e-6,
                        doc="ISO 6358 sonic conductance chamber -> exhaust of a fully closed valve")
    b: float = param(0.3, unit="1", min=0.0, max=0.99, doc="ISO 6358 critical pressure ratio of the valve paths")
    hA1: float = param(0.3, unit="W/K", min=0.0, max=100.0, doc="heat-transfer coefficient x area, chamber 1 wall")
    hA2: float = param(0.3, unit="W/K", min=0.0, max=100.0, doc="heat-transfer coefficient x area, chamber 2 wall")
    d_f: float = param(150.0, unit="N s/m", min=0.0, max=1e5,
                       doc="viscous friction of the MP (lumps the plant's Coulomb friction)")
    max_substep_s: float = param(1e-4, unit="s", min=1e-7, max=5e-4,
                                 doc="largest explicit-Euler substep inside propagate (stability: <= 5e-4)")

    def __post_init__(self) -> None:
        problems = []
        if isinstance(self.A1, float) and isinstance(self.A2, float) and not self.A2 < self.A1:
            problems.append(f"A2: {self.A2!r} must be < A1 ({self.A1!r})")
        if all(isinstance(v, float) for v in (self.A1, self.A2, self.A_c)) and not (
            self.A1 - self.A2 < self.A_c < self.A1
        ):
            problems.append(f"A_c: {self.A_c!r} must lie between A1 - A2 and A1 (detent needs it)")
        if isinstance(self.x_low, float) and isinstance(self.x_high, float) and not self.x_low < 0.0 < self.x_high:
            problems.append("x_low/x_high: need x_low < 0 < x_high (Neutral = 0)")
        if isinstance(self.p_sup, float) and isinstance(self.p_atm, float) and not self.p_sup > self.p_atm:
            problems.append(f"p_sup: {self.p_sup!r} must exceed p_atm ({self.p_atm!r})")
        if problems:
            raise ValueError("; ".join(problems))


# --------------------------------------------------------------------------- helpers


def volumes(mp: GearboxModelParams, x: float) -> tuple[float, float]:
    """Chamber volumes (m^3) at MP position ``x`` (doc: V1 grows with x, V2 shrinks)."""
    return mp.V1_dead + mp.A1 * (x - mp.x_low), mp.V2_dead + mp.A2 * (mp.x_high - x)


def temperatures(mp: GearboxModelParams, x: Sequence[float]) -> tuple[float, float]:
    """Implied chamber temperatures T_i = p_i V_i / (m_i R) (K)."""
    v1, v2 = volumes(mp, x[4])
    return x[0] * v1 / (x[2] * R_AIR), x[1] * v2 / (x[3] * R_AIR)


def iso6358_flow_partials(p_up: float, t_up: float, p_dn: float, c: float, b: float) -> tuple[float, float, float, float]:
    """ISO 6358 flow q (kg/s) and its partials (dq/dp_up, dq/dp_dn, dq/dT_up).

    Same value (same operation order) as :func:`hil_runtime.physics.iso6358_mass_flow`,
    including the laminar band near r = 1.
    """
    if p_up <= p_dn or c <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    k = c * RHO_ANR * math.sqrt(T_ANR / t_up)
    q_choked = c * p_up * RHO_ANR * math.sqrt(T_ANR / t_up)
    r = p_dn / p_up
    if r <= b:
        return q_choked, k, 0.0, -q_choked / (2.0 * t_up)
    r_lam = 1.0 - LAMINAR_RATIO
    if r < r_lam:
        s = (r - b) / (1.0 - b)
        root = math.sqrt(1.0 - s * s)
        phi = root
        dphi = -s / (root * (1.0 - b))
        q = q_choked * root
    else:
        s = (r_lam - b) / (1.0 - b)
        q_lam = q_choked * math.sqrt(1.0 - s * s)
        phi_lam = math.sqrt(1.0 - s * s)
        q = q_lam * (1.0 - r) / LAMINAR_RATIO
        phi = phi_lam * (1.0 - r) / LAMINAR_RATIO
        dphi = -phi_lam / LAMINAR_RATIO
    return q, k * (phi - r * dphi), k * dphi, -q / (2.0 * t_up)


def chamber_flows(mp: GearboxModelParams, p: float, t: float, u: float) -> tuple[float, float]:
    """Net mass flow into a chamber (kg/s) and its enthalpy-temperature flow (K kg/s).

    ``H = sum(T_up * q)`` over the supply and exhaust paths (signed into the chamber),
    so the energy equation reads ``dp/dt = kappa R H / V + ...``.
    """
    cs = u * mp.C_in
    ce = (1.0 - u) * mp.C_ex
    b = mp.b
    mdot = 0.0
    h = 0.0
    if cs > 0.0:
        if mp.p_sup >= p:
            q = iso6358_mass_flow(mp.p_sup, mp.T_sup, p, cs, b)
            mdot += q
            h += mp.T_sup * q
        else:  # back-flow into the supply line
            q = iso6358_mass_flow(p, t, mp.p_sup, cs, b)
            mdot -= q
            h -= t * q
    if ce > 0.0:
        if p >= mp.p_atm:
            q = iso6358_mass_flow(p, t, mp.p_atm, ce, b)
            mdot -= q
            h -= t * q
        else:  # back-flow from atmosphere
            q = iso6358_mass_flow(mp.p_atm, mp.T_amb, p, ce, b)
            mdot += q
            h += mp.T_amb * q
    return mdot, h


def _chamber_flows_partials(mp: GearboxModelParams, p: float, t: float, u: float) -> tuple[float, float, float, float, float, float]:
    """(mdot, H, dmdot/dp, dmdot/dT, dH/dp, dH/dT) of :func:`chamber_flows` (p, T independent)."""
    cs = u * mp.C_in
    ce = (1.0 - u) * mp.C_ex
    b = mp.b
    mdot = h = md_p = md_t = h_p = h_t = 0.0
    if cs > 0.0:
        if mp.p_sup >= p:
            q, _, q_dn, _ = iso6358_flow_partials(mp.p_sup, mp.T_sup, p, cs, b)
            mdot += q
            h += mp.T_sup * q
            md_p += q_dn
            h_p += mp.T_sup * q_dn
        else:
            q, q_up, _, q_t = iso6358_flow_partials(p, t, mp.p_sup, cs, b)
            mdot -= q
            h -= t * q
            md_p -= q_up
            md_t -= q_t
            h_p -= t * q_up
            h_t -= q + t * q_t
    if ce > 0.0:
        if p >= mp.p_atm:
            q, q_up, _, q_t = iso6358_flow_partials(p, t, mp.p_atm, ce, b)
            mdot -= q
            h -= t * q
            md_p -= q_up
            md_t -= q_t
            h_p -= t * q_up
            h_t -= q + t * q_t
        else:
            q, _, q_dn, _ = iso6358_flow_partials(mp.p_atm, mp.T_amb, p, ce, b)
            mdot += q
            h += mp.T_amb * q
            md_p += q_dn
            h_p += mp.T_amb * q_dn
    return mdot, h, md_p, md_t, h_p, h_t


def mech_mode(mp: GearboxModelParams, p1: float, p2: float, x: float, v: float) -> tuple[int, float, float]:
    """Hybrid mode, net force (N, incl. viscous) and moving mass (kg) at this state."""
    f_p = p1 * mp.A1 - p2 * mp.A2 - mp.p_atm * (mp.A1 - mp.A2)
    if x > 0.0:
        f = f_p - (mp.p_sup - mp.p_atm) * mp.A_c - mp.d_f * v
        m = mp.m_MP + mp.m_FP
    else:
        f = f_p - mp.d_f * v
        m = mp.m_MP
    if x <= mp.x_low and v <= 0.0 and f <= 0.0:
        return MODE_LOW, f, m
    if x >= mp.x_high and v >= 0.0 and f >= 0.0:
        return MODE_HIGH, f, m
    if x == 0.0 and v == 0.0 and f_p > 0.0 and f_p - (mp.p_sup - mp.p_atm) * mp.A_c < 0.0:
        return MODE_NEUTRAL, f, m
    return MODE_FREE, f, m


def _rates(mp: GearboxModelParams, p1: float, p2: float, m1: float, m2: float, x: float, v: float,
           u1: float, u2: float) -> tuple[float, float, float, float, float, float, int]:
    v1 = mp.V1_dead + mp.A1 * (x - mp.x_low)
    v2 = mp.V2_dead + mp.A2 * (mp.x_high - x)
    t1 = p1 * v1 / (m1 * R_AIR)
    t2 = p2 * v2 / (m2 * R_AIR)
    md1, h1 = chamber_flows(mp, p1, t1, u1)
    md2, h2 = chamber_flows(mp, p2, t2, u2)
    mode, f, m = mech_mode(mp, p1, p2, x, v)
    if mode == MODE_FREE:
        dx = v
        dv = f / m
    else:
        dx = dv = 0.0
    # dV1/dt = A1 dx, dV2/dt = -A2 dx (0 in a stop mode)
    dp1 = (_KR * h1 - _K * p1 * mp.A1 * dx + _KM1 * mp.hA1 * (mp.T_amb - t1)) / v1
    dp2 = (_KR * h2 + _K * p2 * mp.A2 * dx + _KM1 * mp.hA2 * (mp.T_amb - t2)) / v2
    return dp1, dp2, md1, md2, dx, dv, mode


def _clip_pm(mp: GearboxModelParams, p: float, m: float, vol: float) -> tuple[float, float]:
    lo = 0.5 * mp.p_atm
    hi = 1.2 * mp.p_sup
    if p < lo:
        p = lo
    elif p > hi:
        p = hi
    m_lo = p * vol / (R_AIR * T_MAX_K)
    m_hi = p * vol / (R_AIR * T_MIN_K)
    if not m >= m_lo:  # also catches NaN
        m = m_lo
    elif m > m_hi:
        m = m_hi
    return p, m


# --------------------------------------------------------------------------- public API


def n_substeps(mp: GearboxModelParams, dt: float) -> int:
    """Number of Euler substeps :func:`propagate` uses for a step of ``dt`` seconds."""
    if dt <= 0.0:
        return 0
    return max(1, math.ceil(dt / mp.max_substep_s - 1e-9))


def f(mp: GearboxModelParams, x: Sequence[float], u: Sequence[float], out: np.ndarray | None = None) -> np.ndarray:
    """Continuous dynamics dx/dt (seed eq. 1 state) into ``out`` (shape (6,))."""
    if out is None:
        out = np.empty(6)
    r = _rates(mp, float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5]),
               _sat(u[0]), _sat(u[1]))
    out[0], out[1], out[2], out[3], out[4], out[5] = r[:6]
    return out


def mode_of(mp: GearboxModelParams, x: Sequence[float]) -> int:
    """Hybrid mode (MODE_*) at state ``x``."""
    return mech_mode(mp, float(x[0]), float(x[1]), float(x[4]), float(x[5]))[0]


def jacobian(mp: GearboxModelParams, x: Sequence[float], u: Sequence[float], out: np.ndarray | None = None) -> np.ndarray:
    """Analytic Jacobian d f / d x (6x6) into ``out`` (mode-aware; the FP force jump is not differentiated)."""
    if out is None:
        out = np.empty((6, 6))
    out.fill(0.0)
    p1, p2, m1, m2, xp, v = (float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5]))
    u1, u2 = _sat(u[0]), _sat(u[1])
    mode, _, m = mech_mode(mp, p1, p2, xp, v)
    free = mode == MODE_FREE
    vel = v if free else 0.0
    # chamber i: (row p, row m, col p, col m, V, dV/dx, dV/dt per unit v, hA, u)
    for i, (pi, mi, vol, dvdx, hA, ui) in enumerate((
        (p1, m1, mp.V1_dead + mp.A1 * (xp - mp.x_low), mp.A1, mp.hA1, u1),
        (p2, m2, mp.V2_dead + mp.A2 * (mp.x_high - xp), -mp.A2, mp.hA2, u2),
    )):
        t = pi * vol / (mi * R_AIR)
        md, h, md_p, md_t, h_p, h_t = _chamber_flows_partials(mp, pi, t, ui)
        t_p = t / pi
        t_m = -t / mi
        t_x = t * dvdx / vol
        vdot = dvdx * vel  # dV/dt
        inv_v = 1.0 / vol
        # dp_i/dt = (kR H - k p vdot + (k-1) hA (T_amb - T)) / V
        out[i, i] = (_KR * (h_p + h_t * t_p) - _K * vdot - _KM1 * hA * t_p) * inv_v
        out[i, 2 + i] = (_KR * h_t * t_m - _KM1 * hA * t_m) * inv_v
        num = _KR * h - _K * pi * vdot + _KM1 * hA * (mp.T_amb - t)
        out[i, 4] = (_KR * h_t * t_x - _KM1 * hA * t_x) * inv_v - num * dvdx * inv_v * inv_v
        if free:
            out[i, 5] = -_K * pi * dvdx * inv_v
        # dm_i/dt = mdot
        out[2 + i, i] = md_p + md_t * t_p
        out[2 + i, 2 + i] = md_t * t_m
        out[2 + i, 4] = md_t * t_x
    if free:
        out[4, 5] = 1.0
        out[5, 0] = mp.A1 / m
        out[5, 1] = -mp.A2 / m
        out[5, 5] = -mp.d_f / m
    return out


def propagate(mp: GearboxModelParams, x: Sequence[float], u: Sequence[float], dt: float,
              out: np.ndarray | None = None) -> np.ndarray:
    """State after ``dt`` s with ``u`` held: explicit-Euler substeps (module doc). ``out`` may be ``x``."""
    if out is None:
        out = np.empty(6)
    p1, p2, m1, m2, xp, v = (float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5]))
    u1, u2 = _sat(u[0]), _sat(u[1])
    n = n_substeps(mp, dt)
    h = dt / n if n else 0.0
    x_low, x_high = mp.x_low, mp.x_high
    f_fp = (mp.p_sup - mp.p_atm) * mp.A_c
    da = mp.A1 - mp.A2
    for _ in range(n):
        dp1, dp2, dm1, dm2, dx, dv, _mode = _rates(mp, p1, p2, m1, m2, xp, v, u1, u2)
        x_old = xp
        p1 += h * dp1
        p2 += h * dp2
        m1 += h * dm1
        m2 += h * dm2
        xp += h * dx
        v += h * dv
        if xp <= x_low:
            xp = x_low
            if v < 0.0:
                v = 0.0
        elif xp >= x_high:
            xp = x_high
            if v > 0.0:
                v = 0.0
        elif x_old > 0.0 >= xp:
            # crossing the detent from above: the FP lands on its shoulder; capture if it holds
            f_p = p1 * mp.A1 - p2 * mp.A2 - mp.p_atm * da
            if f_p > 0.0 and f_p - f_fp < 0.0:
                xp = 0.0
                v = 0.0
        p1, m1 = _clip_pm(mp, p1, m1, mp.V1_dead + mp.A1 * (xp - x_low))
        p2, m2 = _clip_pm(mp, p2, m2, mp.V2_dead + mp.A2 * (x_high - xp))
    out[0] = p1
    out[1] = p2
    out[2] = m1
    out[3] = m2
    out[4] = xp
    out[5] = v
    return out


def transition_jacobian(mp: GearboxModelParams, x: Sequence[float], u: Sequence[float], dt: float,
                        out: np.ndarray | None = None, work: np.ndarray | None = None) -> np.ndarray:
    """Discrete transition Jacobian ``F = (I + h J(x))^n`` of :func:`propagate` (6x6).

    ``work``: optional preallocated (3, 6, 6) scratch array (no allocation if given).
    """
    if out is None:
        out = np.empty((6, 6))
    if work is None:
        work = np.empty((3, 6, 6))
    n = n_substeps(mp, dt)
    if n == 0:
        out.fill(0.0)
        out.flat[::7] = 1.0
        return out
    h = dt / n
    base = work[0]
    jacobian(mp, x, u, out=base)
    base *= h
    base.flat[::7] += 1.0  # I + h J
    if n == 1:
        out[...] = base
        return out
    # binary exponentiation: out = base^n
    tmp = work[1]
    acc_set = False
    while True:
        if n & 1:
            if acc_set:
                np.dot(out, base, out=tmp)
                out[...] = tmp
            else:
                out[...] = base
                acc_set = True
        n >>= 1
        if not n:
            break
        np.dot(base, base, out=tmp)
        base[...] = tmp
    return out


def bound_state(mp: GearboxModelParams, x: np.ndarray) -> np.ndarray:
    """Clip in place: position to the stops, pressures to [0.5 p_atm, 1.2 p_sup], masses so T_i in [T_MIN_K, T_MAX_K]."""
    xp = float(x[4])
    if xp < mp.x_low:
        xp = mp.x_low
    elif xp > mp.x_high:
        xp = mp.x_high
    x[4] = xp
    v1, v2 = volumes(mp, xp)
    x[0], x[2] = _clip_pm(mp, float(x[0]), float(x[2]), v1)
    x[1], x[3] = _clip_pm(mp, float(x[1]), float(x[3]), v2)
    return x


def rest_state(mp: GearboxModelParams, position_m: float, out: np.ndarray | None = None) -> np.ndarray:
    """``[p_atm, p_atm, m1, m2, x, 0]`` with the air masses at p_atm, T_amb in each chamber volume."""
    if out is None:
        out = np.empty(6)
    xp = min(max(float(position_m), mp.x_low), mp.x_high)
    v1, v2 = volumes(mp, xp)
    out[0] = mp.p_atm
    out[1] = mp.p_atm
    out[2] = mp.p_atm * v1 / (R_AIR * mp.T_amb)
    out[3] = mp.p_atm * v2 / (R_AIR * mp.T_amb)
    out[4] = xp
    out[5] = 0.0
    return out


def _sat(u: float) -> float:
    u = float(u)
    if u <= 0.0 or u != u:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u


__all__ = [
    "GearboxModelParams",
    "MODE_FREE",
    "MODE_LOW",
    "MODE_HIGH",
    "MODE_NEUTRAL",
    "T_MIN_K",
    "T_MAX_K",
    "volumes",
    "temperatures",
    "iso6358_flow_partials",
    "chamber_flows",
    "mech_mode",
    "mode_of",
    "n_substeps",
    "f",
    "jacobian",
    "propagate",
    "transition_jacobian",
    "bound_state",
    "rest_state",
]
