"""Extended Kalman filters of the gearbox actuator (seed 000 §3.3) on the control model.

Two implementations of the *same* filter (same model, same maths, same clipping):

* :class:`GearboxFilterpyEKF`: the reference, ``filterpy.kalman.ExtendedKalmanFilter``
  with ``predict_x`` replaced by the nonlinear propagation of
  :mod:`~hil_runtime.observers.gearbox_model` and ``F`` set to its transition Jacobian.
* :class:`GearboxEKF`: the fast one for the 1 kHz loop: preallocated arrays, scalar
  measurement exploited (S scalar, K = P[:, 4] / S, structured Joseph update).

Per step: ``F = transition_jacobian(x_k)``, ``x = propagate(x_k)``, ``P = F P F' + Q(dt)``;
then, with a measurement, the Joseph-form update with ``H = [0 0 0 0 1 0]``; finally
:func:`~hil_runtime.observers.gearbox_model.bound_state` (pressures in
[0.5 p_atm, 1.2 p_sup], masses positive with a sane implied temperature, x within the stops).

Noise model (see :class:`GearboxObserverParams`): the model errors are treated as white
noise on the state rates with standard deviation ``sigma_*`` and correlation time
``tau_model_s``, i.e. a continuous PSD ``sigma^2 tau``; so ``Q = diag(sigma^2) tau dt``,
which keeps the filter's behaviour independent of the observer step (10 µs .. 1 ms).
``R = sigma_pos^2 + q_pos^2 / 12`` (sensor noise plus uniform quantization).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ..params import param
from ..physics import R_AIR
from . import gearbox_model as gm
from .base import Observer
from .gearbox_model import GearboxModelParams

_IX = 4  # index of the measured state (x_MP)


@dataclasses.dataclass
class GearboxObserverParams(GearboxModelParams):
    """Control model (inherited fields) plus the filter's noise and initial covariance."""

    sigma_pdot: float = param(
        1.5e6, unit="Pa/s", min=0.0, max=1e9,
        doc="std of the pressure-rate model error per chamber (conductance/volume errors of 10-15 % "
            "on rates of up to ~1e7 Pa/s, plus unmodelled valve dynamics)")
    sigma_mdot: float = param(
        1.0e-3, unit="kg/s", min=0.0, max=1.0,
        doc="std of the chamber mass-flow model error (~10 % of the choked supply flow)")
    sigma_xdot: float = param(
        1.0e-3, unit="m/s", min=0.0, max=10.0,
        doc="std of the position-rate error (small: x' = v is exact up to the FP/stop modes)")
    sigma_acc: float = param(
        60.0, unit="m/s^2", min=0.0, max=1e5,
        doc="std of the acceleration model error (Coulomb friction lumped as viscous, mass errors)")
    tau_model_s: float = param(
        1e-3, unit="s", min=0.0, min_exclusive=True, max=1.0,
        doc="correlation time of the model errors: Q = diag(sigma^2) * tau * dt")
    pos_noise_std: float = param(2e-5, unit="m", min=0.0, max=1e-2, doc="position sensor noise std")
    pos_quant: float = param(1e-5, unit="m", min=0.0, max=1e-2, doc="position sensor quantization step")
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
        self._qd = np.empty(6)
        self._k = np.empty(6)
        self._col = np.empty(6)
        self._row = np.empty(6)
        self._u = np.zeros(2)
        self.R = measurement_variance(params)
        self.reset(0.0)
        self.estimate.valid = False

    def reset(self, position_m: float) -> None:
        gm.rest_state(self.params, position_m, out=self.x)
        initial_covariance(self.params, self.x, out=self.P)
        _fill_estimate(self.estimate, self.x)

    def step(self, u: Sequence[float], z: float | None, dt_s: float) -> None:
        mp = self.params
        x = self.x
        P = self.P
        F = self._F
        uu = self._u
        uu[0] = u[0]
        uu[1] = u[1]
        # --- predict
        gm.transition_jacobian(mp, x, uu, dt_s, out=F, work=self._work)
        gm.propagate(mp, x, uu, dt_s, out=x)
        np.dot(F, P, out=self._tmp)
        np.dot(self._tmp, F.T, out=P)
        np.multiply(self._qrate, dt_s, out=self._qd)
        P.flat[::7] += self._qd
        # --- update (scalar measurement of x[4])
        if z is not None:
            k = self._k
            R = self.R
            s = P[_IX, _IX] + R
            np.multiply(P[:, _IX], 1.0 / s, out=k)  # K = P H' S^-1
            y = float(z) - x[_IX]
            np.multiply(k, y, out=self._col)
            x += self._col
            # Joseph form: P = (I - K H) P (I - K H)' + K R K'
            # (I - K H) P = P - K P[4, :]
            tmp = self._tmp
            self._row[:] = P[_IX, :]
            np.multiply.outer(k, self._row, out=tmp)
            np.subtract(P, tmp, out=tmp)  # A = (I - KH) P
            # A (I - KH)' = A - A[:, 4] K'
            self._col[:] = tmp[:, _IX]
            np.multiply.outer(self._col, k, out=P)
            np.subtract(tmp, P, out=P)
            np.multiply.outer(k, k, out=tmp)
            tmp *= R
            P += tmp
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
        self.reset(0.0)
        self.estimate.valid = False

    @property
    def x(self) -> np.ndarray:
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    def _predict_x(self, u=0) -> None:
        self.kf.x = gm.propagate(self.params, self.kf.x[:, 0], u, self._dt).reshape(6, 1)

    def _hjac(self, x: np.ndarray) -> np.ndarray:
        return self._H

    def _hx(self, x: np.ndarray) -> np.ndarray:
        return x[_IX:_IX + 1]

    def reset(self, position_m: float) -> None:
        x = gm.rest_state(self.params, position_m)
        self.kf.x = x.reshape(6, 1).copy()
        self.kf.P = initial_covariance(self.params, x)
        _fill_estimate(self.estimate, x)

    def step(self, u: Sequence[float], z: float | None, dt_s: float) -> None:
        mp = self.params
        uu = np.array([float(u[0]), float(u[1])])
        self._dt = float(dt_s)
        self.kf.F = gm.transition_jacobian(mp, self.kf.x[:, 0], uu, dt_s)
        self.kf.Q = np.diag(self._qrate * dt_s)
        self.kf.predict(uu)
        if z is not None:
            self.kf.update(float(z), self._hjac, self._hx)
            gm.bound_state(mp, self.kf.x[:, 0])
        _fill_estimate(self.estimate, self.kf.x[:, 0])


__all__ = ["GearboxObserverParams", "GearboxEKF", "GearboxFilterpyEKF", "model_params",
           "q_rate_diag", "measurement_variance", "initial_covariance"]
