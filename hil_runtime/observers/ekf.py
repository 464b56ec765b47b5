"""Extended Kalman filters of the gearbox actuator (seed 000 §3.3) on the control model.

Two implementations of the *same* filter (same model, same maths, same clipping):

* :class:`GearboxFilterpyEKF`: the reference, ``filterpy.kalman.ExtendedKalmanFilter``
  with ``predict_x`` replaced by the nonlinear propagation of
  :mod:`~hil_runtime.observers.gearbox_model` and ``F`` set to its transition Jacobian.
* :class:`GearboxEKF`: the fast one for the 1 kHz loop: preallocated arrays, scalar
  measurement exploited (S scalar, K = P[:, 4] / S, structured Joseph update).

Per step: the valve command of one dead time ago (:class:`~hil_runtime.observers.gearbox_model.ValveDelay`),
``F = transition_jacobian(x_k, cc_k)``, ``x = propagate(x_k)`` (which also advances the
control-chamber sub-state ``cc = [p_c, m_c, V_c]``, a deterministic part of the model that
both filters carry identically, not a filter state), ``P = F P F' + Q(dt)``;
then, with a measurement, the Joseph-form update with ``H = [0 0 0 0 1 -pos_delay_s]``
(the measured position is ``pos_delay_s`` old; 0 in the shipped config); finally
:func:`~hil_runtime.observers.gearbox_model.bound_state` (pressures in
[0.5 p_atm, 1.2 p_sup], masses positive with a sane implied temperature, x within the stops).

Noise model (see :class:`GearboxObserverParams`): the model errors are treated as white
noise on the state rates with standard deviation ``sigma_*`` and correlation time
``tau_model_s``, i.e. a continuous PSD ``sigma^2 tau``; so ``Q = diag(sigma^2) tau dt``,
which keeps the filter's behaviour independent of the observer step (10 µs .. 1 ms).
On top, :func:`process_noise` adds per chamber a rank-1 (p_i, m_i) block proportional to
the modelled valve flow (``sigma_flow_rel``): conductance errors (the control model's
C_in/C_ex are deliberately 10-12 % off) scale with the flow, change mass and pressure
together, and vanish at equilibrium, so the filter knows *which* chamber's pressure is
uncertain when the motion reveals a force error (closed-loop SIL: ch1/ch2 RMSE 18.8/19.6
-> 16.4/16.5 kPa). Both filters build the same Q at the start-of-step state.
``R = sigma_pos^2 + q_pos^2 / 12`` (sensor noise plus uniform quantization).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ..params import param
from ..physics import KAPPA_AIR, R_AIR
from . import gearbox_model as gm
from .base import Observer
from .gearbox_model import GearboxModelParams

_KR = KAPPA_AIR * R_AIR
_IX = 4  # index of the measured state (x_MP)
_IV = 5  # index of the velocity (enters H through the sensor delay)


@dataclasses.dataclass
class GearboxObserverParams(GearboxModelParams):
    """Control model (inherited fields) plus the filter's noise and initial covariance."""

    sigma_pdot: float = param(
        1.0e7, unit="Pa/s", min=0.0, max=1e9,
        doc="std of the pressure-rate model error per chamber (10-15 % conductance/volume errors "
            "on filling rates of up to ~9e7 Pa/s, plus unmodelled valve dynamics; tuned on a 10-15 % "
            "mismatched-model run: 1e7 gave the lowest pressure RMSE of 5e5..2e7)")
    sigma_mdot: float = param(
        1.0e-3, unit="kg/s", min=0.0, max=1.0,
        doc="std of the chamber mass-flow model error (~10 % of the choked supply flow)")
    sigma_xdot: float = param(
        1.0e-3, unit="m/s", min=0.0, max=10.0,
        doc="std of the position-rate error (small: x' = v is exact up to the FP/stop modes)")
    sigma_acc: float = param(
        60.0, unit="m/s^2", min=0.0, max=1e5,
        doc="std of the acceleration model error (Coulomb friction lumped as viscous, mass errors)")
    sigma_flow_rel: float = param(
        0.0, unit="1", min=0.0, max=100.0,
        doc="std of the valve-flow model error relative to the modelled flow, per chamber: a conductance "
            "error is proportional to the flow, so it enters Q as a rank-1 (p, m) block "
            "(sigma_flow_rel * [kappa R H / V, mdot])^2 * tau * dt, large while a chamber fills or vents "
            "and zero at equilibrium")
    tau_model_s: float = param(
        1e-3, unit="s", min=0.0, min_exclusive=True, max=1.0,
        doc="correlation time of the model errors: Q = diag(sigma^2) * tau * dt")
    pos_noise_std: float = param(2e-5, unit="m", min=0.0, max=1e-2, doc="position sensor noise std")
    pos_quant: float = param(1e-5, unit="m", min=0.0, max=1e-2, doc="position sensor quantization step")
    pos_delay_s: float = param(
        0.0, unit="s", min=0.0, max=5e-3,
        doc="age of the position measurement (sensor filtering, ADC, ECU sampling): the measurement model "
            "is z = x(t - tau) ~ x - tau v")
    p0_std: float = param(2e5, unit="Pa", min=0.0, max=2e6, doc="initial pressure std after reset")
    p0_mass_corr: float = param(
        0.9, unit="1", min=0.0, max=0.999,
        doc="initial correlation of pressure and mass errors (temperature near ambient at reset)")
    x0_std: float = param(1e-4, unit="m", min=0.0, max=0.1, doc="initial position std after reset")
    v0_std: float = param(0.05, unit="m/s", min=0.0, max=10.0, doc="initial velocity std after reset")


def model_params(p: GearboxObserverParams) -> GearboxModelParams:
    """The control-model part of the observer params (the object itself: it is a subclass)."""
    return p


def q_rate_diag(p: GearboxObserverParams, out: np.ndarray | None = None) -> np.ndarray:
    """Diagonal of Q per second of step: ``sigma_i^2 * tau`` (Q = this * dt)."""
    if out is None:
        out = np.empty(6)
    out[0] = out[1] = p.sigma_pdot ** 2
    out[2] = out[3] = p.sigma_mdot ** 2
    out[4] = p.sigma_xdot ** 2
    out[5] = p.sigma_acc ** 2
    out *= p.tau_model_s
    return out


def process_noise(p: GearboxObserverParams, x: Sequence[float], u: Sequence[float], dt: float,
                  qrate: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Q(dt) (6x6) at the step's start state ``x`` and effective valve opening ``u``.

    ``diag(qrate) dt`` (:func:`q_rate_diag`) plus, per chamber i, the flow-proportional
    block ``g g' tau dt`` with ``g = sigma_flow_rel [kappa R H_i / V_i, mdot_i]`` on
    (p_i, m_i): a conductance error changes mass and pressure rates together.
    """
    if out is None:
        out = np.empty((6, 6))
    out.fill(0.0)
    for i in range(6):
        out[i, i] = qrate[i] * dt
    a = p.sigma_flow_rel
    if a > 0.0:
        c = p.tau_model_s * dt
        v1, v2 = gm.volumes(p, float(x[4]))
        for i, vol in ((0, v1), (1, v2)):
            pi = float(x[i])
            t = pi * vol / (float(x[2 + i]) * R_AIR)
            md, h = gm.chamber_flows(p, pi, t, gm._sat(u[i]))
            gp = a * _KR * h / vol
            gmd = a * md
            out[i, i] += c * gp * gp
            out[i, 2 + i] = out[2 + i, i] = c * gp * gmd
            out[2 + i, 2 + i] += c * gmd * gmd
    return out


def measurement_variance(p: GearboxObserverParams) -> float:
    """R (m^2): sensor noise plus quantization (uniform, q^2/12)."""
    return p.pos_noise_std ** 2 + p.pos_quant ** 2 / 12.0


def initial_covariance(p: GearboxObserverParams, x: Sequence[float], out: np.ndarray | None = None) -> np.ndarray:
    """P0 at a rest state ``x``: mass std = p0_std V/(R T_amb), correlated with pressure."""
    if out is None:
        out = np.empty((6, 6))
    out.fill(0.0)
    v1, v2 = gm.volumes(p, float(x[4]))
    for i, vol in ((0, v1), (1, v2)):
        sp = p.p0_std
        sm = p.p0_std * vol / (R_AIR * p.T_amb)
        out[i, i] = sp * sp
        out[2 + i, 2 + i] = sm * sm
        out[i, 2 + i] = out[2 + i, i] = p.p0_mass_corr * sp * sm
    out[4, 4] = p.x0_std ** 2
    out[5, 5] = p.v0_std ** 2
    return out


def _fill_estimate(est, x: np.ndarray) -> None:
    est.position_m = float(x[4])
    est.velocity_m_s = float(x[5])
    est.pressures_pa[0] = x[0]
    est.pressures_pa[1] = x[1]
    est.valid = True


def scalar_position_update(x: np.ndarray, P: np.ndarray, z: float, R: float, tau: float, k: np.ndarray,
                           col: np.ndarray, row: np.ndarray, tmp: np.ndarray) -> None:
    """In-place Kalman update with ``H = e_4 - tau e_5`` (scalar z), Joseph form as filterpy writes it.

    The measured position is ``tau`` old (sensor delay): ``z = x(t - tau) ~ x4 - tau x5``.
    ``PH = P H' = P[:, 4] - tau P[:, 5]``, ``S = H PH + R``, ``K = PH S^-1``,
    ``x += K (z - H x)``, ``P = (I - K H) P (I - K H)' + K R K'`` computed with outer
    products: ``A = P - K (H P)``, ``P = A - (A H') K' + R K K' = A - (A H' - R K) K'``.
    ``k``, ``col``, ``row`` (6,) and ``tmp`` (6, 6) are scratch arrays.
    """
    # PH (into col) and S
    np.multiply(P[:, _IV], tau, out=col)
    np.subtract(P[:, _IX], col, out=col)
    s = col[_IX] - tau * col[_IV] + R
    np.multiply(col, 1.0 / s, out=k)
    y = z - (x[_IX] - tau * x[_IV])
    np.multiply(k, y, out=row)
    x += row
    # H P (into row)
    np.multiply(P[_IV, :], tau, out=row)
    np.subtract(P[_IX, :], row, out=row)
    np.multiply.outer(k, row, out=tmp)
    np.subtract(P, tmp, out=tmp)  # A = (I - K H) P
    # A (I - KH)' + R K K' = A - (A H' - R K) K'
    np.multiply(tmp[:, _IV], tau, out=col)
    np.subtract(tmp[:, _IX], col, out=col)
    np.multiply(k, R, out=row)
    np.subtract(col, row, out=col)
    np.multiply.outer(col, k, out=P)
    np.subtract(tmp, P, out=P)


class GearboxEKF(Observer):
    """Fast hand-written EKF (same model and maths as :class:`GearboxFilterpyEKF`).

    Attributes ``x`` (6,) and ``P`` (6, 6) are the current estimate and covariance.
    """

    Params = GearboxObserverParams
    inputs = ("Solenoid1", "Solenoid2")

    def __init__(self, params: GearboxObserverParams, dt_s: float) -> None:
        super().__init__(params, dt_s)
        self.x = np.zeros(6)
        self.P = np.zeros((6, 6))
        self._F = np.eye(6)
        self._work = np.empty((3, 6, 6))
        self._tmp = np.empty((6, 6))
        self._qrate = q_rate_diag(params)
        self._Q = np.empty((6, 6))
        self._k = np.empty(6)
        self._col = np.empty(6)
        self._row = np.empty(6)
        self._u = np.zeros(2)
        self.cc = np.empty(3)  # control-chamber sub-state [p_c, m_c, V_c] (model, not a filter state)
        self.valves = gm.ValveDelay(2, params.valve_delay_on_s, params.valve_delay_off_s, dt_s,
                                     params.valve_ramp_s)
        self.R = measurement_variance(params)
        self._tau = params.pos_delay_s
        self.reset(0.0)
        self.estimate.valid = False

    def reset(self, position_m: float) -> None:
        self.valves.reset()
        gm.rest_state(self.params, position_m, out=self.x)
        gm.control_rest_state(self.params, position_m, out=self.cc)
        initial_covariance(self.params, self.x, out=self.P)
        _fill_estimate(self.estimate, self.x)

    def step(self, u: Sequence[float], z: float | None, dt_s: float) -> None:
        mp = self.params
        x = self.x
        P = self.P
        F = self._F
        uu = self._u
        ue = self.valves.step(u, dt_s)  # what the valves do now: the command of one dead time ago
        uu[0] = ue[0]
        uu[1] = ue[1]
        # --- predict
        gm.transition_jacobian(mp, x, uu, dt_s, self.cc, out=F, work=self._work)
        process_noise(mp, x, uu, dt_s, self._qrate, out=self._Q)
        gm.propagate(mp, x, uu, dt_s, self.cc, out=x)
        np.dot(F, P, out=self._tmp)
        np.dot(self._tmp, F.T, out=P)
        np.add(P, self._Q, out=P)
        # --- update (scalar measurement of x[4])
        if z is not None:
            scalar_position_update(x, P, float(z), self.R, self._tau, self._k, self._col, self._row, self._tmp)
            gm.bound_state(mp, x)
        _fill_estimate(self.estimate, x)


class GearboxFilterpyEKF(Observer):
    """Reference EKF: ``filterpy.kalman.ExtendedKalmanFilter(dim_x=6, dim_z=1)`` on the control model."""

    Params = GearboxObserverParams
    inputs = ("Solenoid1", "Solenoid2")

    def __init__(self, params: GearboxObserverParams, dt_s: float) -> None:
        super().__init__(params, dt_s)
        self.kf = ExtendedKalmanFilter(dim_x=6, dim_z=1)
        self.kf.predict_x = self._predict_x  # nonlinear propagation instead of F x + B u
        self.kf.R = np.array([[measurement_variance(params)]])
        self._qrate = q_rate_diag(params)
        self._dt = float(dt_s)
        self._H = np.zeros((1, 6))
        self._H[0, _IX] = 1.0
        self._H[0, _IV] = -params.pos_delay_s
        self.cc = np.empty(3)  # control-chamber sub-state [p_c, m_c, V_c] (model, not a filter state)
        self.valves = gm.ValveDelay(2, params.valve_delay_on_s, params.valve_delay_off_s, dt_s,
                                     params.valve_ramp_s)
        self.reset(0.0)
        self.estimate.valid = False

    @property
    def x(self) -> np.ndarray:
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    def _predict_x(self, u=0) -> None:
        self.kf.x = gm.propagate(self.params, self.kf.x[:, 0], u, self._dt, self.cc).reshape(6, 1)

    def _hjac(self, x: np.ndarray) -> np.ndarray:
        return self._H

    def _hx(self, x: np.ndarray) -> np.ndarray:
        return self._H @ x

    def reset(self, position_m: float) -> None:
        self.valves.reset()
        x = gm.rest_state(self.params, position_m)
        gm.control_rest_state(self.params, position_m, out=self.cc)
        self.kf.x = x.reshape(6, 1).copy()
        self.kf.P = initial_covariance(self.params, x)
        _fill_estimate(self.estimate, x)

    def step(self, u: Sequence[float], z: float | None, dt_s: float) -> None:
        mp = self.params
        ue = self.valves.step(u, dt_s)
        uu = np.array([float(ue[0]), float(ue[1])])
        self._dt = float(dt_s)
        self.kf.F = gm.transition_jacobian(mp, self.kf.x[:, 0], uu, dt_s, self.cc)
        self.kf.Q = process_noise(mp, self.kf.x[:, 0], uu, dt_s, self._qrate)
        self.kf.predict(uu)
        if z is not None:
            self.kf.update(float(z), self._hjac, self._hx)
            gm.bound_state(mp, self.kf.x[:, 0])
        _fill_estimate(self.estimate, self.kf.x[:, 0])


__all__ = ["GearboxObserverParams", "GearboxEKF", "GearboxFilterpyEKF", "model_params",
           "q_rate_diag", "process_noise", "measurement_variance", "initial_covariance", "scalar_position_update"]
