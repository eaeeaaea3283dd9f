"""The prediction horizon the MPC asks for: the filter's model run forward from the current
estimate over N steps of Ts, with the last command held (the thesis' "estimation and
prediction"). No covariance: the MPC takes the mean path."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from orca_estimator.core import jit
from orca_estimator.core.model import NX, PSI_DOT, VX, VY, SingleTrackModel
from orca_estimator.filters.kalman import NO_DISTURBANCE, Disturbance

if jit.NUMBA:
    from orca_estimator.filters import compiled


@dataclass(frozen=True)
class Horizon:
    t: np.ndarray  # [N+1] stamps [s]: t0 + k Ts, k = 0 is the estimate itself
    x: np.ndarray  # [N+1, 6] predicted states [Px, vx, Py, vy, psi, psi_dot]
    slip_angle_front: np.ndarray  # [N+1] [rad]
    slip_angle_rear: np.ndarray  # [N+1] [rad]
    u: tuple[float, float]  # the held command (D, delta)

    @property
    def steps(self) -> int:
        return len(self.t) - 1


def predict_horizon(model: SingleTrackModel, x0: np.ndarray, t0: float, u: tuple[float, float],
                    steps: int, ts: float, substeps: int = 1,
                    disturbance: Disturbance = NO_DISTURBANCE,
                    inputs: list[tuple[float, float]] | None = None) -> Horizon:
    """Euler steps of eq. 4.2 from x0 at t0 with u held. Where the filter carries the model's
    acceleration error (the IMU's d, or the disturbance states), it acts along the horizon,
    decaying with its correlation time."""
    if steps < 0:
        raise ValueError("steps must be >= 0")
    us = [float(u[0]), float(u[1])]
    plan = [us] * steps if inputs is None else [[float(a), float(b)] for a, b in inputs]
    plan.append(plan[-1] if plan else us)  # the last state's slip angles: the last input
    dx, dy, dr = disturbance.x, disturbance.y, disturbance.yaw
    phi_xy, phi_r = (math.exp(-ts / tau) for tau in (disturbance.tau_xy_s,
                                                     disturbance.tau_yaw_s))
    t = t0 + ts * np.arange(steps + 1)
    if jit.COMPILED:
        X, front, rear = np.empty((steps + 1, NX)), np.empty(steps + 1), np.empty(steps + 1)
        compiled.horizon(model.constants_record, model.kinematic, np.asarray(x0, float),
                         np.array(plan), steps, ts, substeps, np.array((dx, dy, dr)), phi_xy,
                         phi_r, X, front, rear)
        return Horizon(t, X, front, rear, (us[0], us[1]))
    x = [float(v) for v in x0[:NX]]
    X = np.empty((steps + 1, NX))
    alpha = np.empty((steps + 1, 2))
    h = ts / substeps
    for k in range(steps + 1):
        X[k] = x
        us = plan[k]
        alpha[k] = model.forces(x[VX], x[VY], x[PSI_DOT], us[0], us[1])[:2]
        if k == steps:
            break
        for _ in range(substeps):
            xdot, _ = model.evaluate(x, us, False)
            x = [a + h * b for a, b in zip(x, xdot)]
        if dx or dy or dr:
            x[VX] += ts * dx
            x[VY] += ts * dy
            x[PSI_DOT] += ts * dr
            dx, dy, dr = dx * phi_xy, dy * phi_xy, dr * phi_r
    return Horizon(t, X, alpha[:, 0].copy(), alpha[:, 1].copy(), (float(u[0]), float(u[1])))


class HorizonBias:
    """The horizon's own one-step error, averaged, as an acceleration it adds.

    The disturbance states carry a lasting model error only in part: a Gauss-Markov state
    decays by exp(-Ts / tau) each step and the camera's update restores only a share of that,
    so a persistent yaw-moment error settles at a fraction of its size. The filter hides the
    rest (the camera pulls its state back every frame); a horizon, which has no camera, shows
    it: the model relaxes to its own equilibrium within 100 ms. So at each frame the horizon
    from the previous estimate is run one step to this one, and what it missed in vx, vy and
    the yaw rate, per second, is averaged over tau_s and added to the disturbance the horizon
    carries. Where the model and its disturbances fit, the average is zero."""

    MAX_GAP_S = 0.05  # a longer gap (dropped frames) is another prediction: not averaged

    __slots__ = ("_prev", "tau_s", "value")

    def __init__(self, tau_s: float) -> None:
        self.tau_s = tau_s
        self.value = np.zeros(3)  # [m/s^2, m/s^2, rad/s^2]
        self._prev: tuple[float, np.ndarray, Disturbance] | None = None

    def reset(self) -> None:
        self.value = np.zeros(3)
        self._prev = None

    def observe(self, t: float, x: np.ndarray, disturbance: Disturbance,
                one_step: Callable[[np.ndarray, float, float, Disturbance], np.ndarray],
                ) -> None:
        """The estimate x at t, with the filter's disturbance then. one_step(x0, t0, dt, d):
        the horizon's state dt after x0 at t0 with disturbance d (the filter's alone: the
        average is of the horizon's error without the bias)."""
        x = np.array(x[:NX], float)
        if self._prev is not None:
            t0, x0, d0 = self._prev
            dt = t - t0
            if 0.0 < dt <= self.MAX_GAP_S:
                miss = (x[_RATES] - one_step(x0, t0, dt, d0)[_RATES]) / dt
                if np.all(np.isfinite(miss)):
                    self.value = self.value + min(1.0, dt / self.tau_s) * (miss - self.value)
        self._prev = (t, x, disturbance)

    @classmethod
    def configured(cls, tau_s: float) -> HorizonBias | None:
        """The bias for a configured averaging time; None where it is off (0)."""
        return cls(tau_s) if tau_s > 0.0 else None

    def applied(self, d: Disturbance) -> Disturbance:
        """d with the averaged error added (it decays along the horizon as d does)."""
        bx, by, br = self.value.tolist()
        return d._replace(x=d.x + bx, y=d.y + by, yaw=d.yaw + br)


_RATES = np.array([VX, VY, PSI_DOT])
