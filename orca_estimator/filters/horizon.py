"""The prediction horizon the MPC asks for: the filter's model run forward from the current
estimate over N steps of Ts, with the last command held (the thesis' "estimation and
prediction"). No covariance: the MPC takes the mean path."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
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


def ctrv_pose(x0: Sequence[float], dt: float) -> tuple[float, float, float]:
    """The pose (Px, Py, psi) of constant turn rate and velocity from the state x0, dt after
    it: the speed and the course rate held."""
    px, vx, py, vy, psi, r = x0[:NX]
    course, v = psi + math.atan2(vy, vx), math.hypot(vx, vy)
    if abs(r) > 1e-6:
        a = course + r * dt
        return (px + v / r * (math.sin(a) - math.sin(course)),
                py - v / r * (math.cos(a) - math.cos(course)), psi + r * dt)
    return px + v * math.cos(course) * dt, py + v * math.sin(course) * dt, psi + r * dt


def ctrv_poses(x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[len(t), 3] poses of ctrv_pose at each of t."""
    x = [float(v) for v in x0[:NX]]
    return np.array([ctrv_pose(x, dt) for dt in np.asarray(t, float).tolist()]).reshape(-1, 3)


class HorizonBlend:
    """The horizon's poses as a forecast combination of the model's prediction and constant
    turn rate and velocity (CTRV) from the same estimate, weighted by how each has done lately.

    A model identified on one day predicts worse on another (another floor, another battery):
    on the DART car's other days the model's 100 ms horizon was 1.1 to 1.2x CTRV's error, on
    the day it was identified 0.4 to 0.8x. Which holds is not known in advance, but it is
    measured as the car drives: each horizon requested is judged when the estimate at its end
    time arrives, by its end's error and CTRV's, along and across the heading it started from
    and in yaw. Per component, the model's weight is the least-squares one over the last tau_s,
    w = E[(e_c - e_m) e_c] / E[(e_c - e_m)^2] clipped to [0, 1]; before any judgement, 1 (the
    model). Velocities and slip angles stay the model's: the MPC's path is the poses. Plain
    floats throughout: it runs every frame, on 11 poses."""

    __slots__ = ("_pending", "_sums", "_t_sums", "tau_s")

    def __init__(self, tau_s: float) -> None:
        self.tau_s = tau_s
        # (end time, the model's end pose, CTRV's, the start's heading)
        self._pending: list[tuple[float, tuple, tuple, float]] = []
        # per component (along, across, yaw): sum (e_c - e_m) e_c, sum (e_c - e_m)^2
        self._sums = [0.0] * 6
        self._t_sums = -math.inf

    @classmethod
    def configured(cls, tau_s: float) -> HorizonBlend | None:
        return cls(tau_s) if tau_s > 0.0 else None

    def reset(self) -> None:
        self._pending.clear()
        self._sums = [0.0] * 6
        self._t_sums = -math.inf

    def weights(self) -> tuple[float, float, float]:
        """The model's weight along, across and in yaw."""
        s = self._sums
        return tuple(min(1.0, max(0.0, s[i] / s[i + 1])) if s[i + 1] > 0.0 else 1.0
                     for i in (0, 2, 4))

    def blend(self, h: Horizon, x0: np.ndarray) -> Horizon:
        """h with its poses blended, and its end (and CTRV's) kept to be judged."""
        x = x0[:NX].tolist()
        t = h.t.tolist()
        rows = h.x.tolist()
        wa, wc, wy = self.weights()
        blended = not wa == wc == wy == 1.0
        ctrv = [ctrv_pose(x, tk - t[0]) for tk in (t if blended else t[-1:])]
        if h.steps > 0:
            end = rows[-1]
            self._pending.append((t[-1], (end[0], end[2], end[4]), ctrv[-1], x[4]))
            if len(self._pending) > 4 * h.steps + 8:  # no estimate came to judge them
                del self._pending[0]
        if not blended:
            return h
        c, s = math.cos(x[4]), math.sin(x[4])
        for row, (cx, cy, cpsi) in zip(rows, ctrv):
            dx, dy = row[0] - cx, row[2] - cy
            along, across = wa * (c * dx + s * dy), wc * (c * dy - s * dx)
            row[0], row[2] = cx + c * along - s * across, cy + s * along + c * across
            row[4] = cpsi + wy * (row[4] - cpsi)
        return Horizon(h.t, np.array(rows), h.slip_angle_front, h.slip_angle_rear, h.u)

    def observe(self, t: float, x: np.ndarray, ts: float) -> None:
        """The in-order estimate x at t: judges the horizons that end at t (within ts / 2);
        those that ended before it (frames dropped) are let go."""
        pend = self._pending
        while pend and pend[0][0] < t - 0.5 * ts:
            del pend[0]
        if not pend or pend[0][0] > t + 0.5 * ts:
            return
        px, py, psi = float(x[0]), float(x[2]), float(x[4])
        while pend and pend[0][0] <= t + 0.5 * ts:
            _, (mx, my, mpsi), (cx, cy, cpsi), psi0 = pend.pop(0)
            c, s = math.cos(psi0), math.sin(psi0)
            em = (c * (mx - px) + s * (my - py), c * (my - py) - s * (mx - px), mpsi - psi)
            ec = (c * (cx - px) + s * (cy - py), c * (cy - py) - s * (cx - px), cpsi - psi)
            if not all(math.isfinite(v) for v in em + ec):
                continue
            decay = math.exp(-max(0.0, t - self._t_sums) / self.tau_s)
            sums = self._sums
            for i in range(3):
                d = ec[i] - em[i]
                sums[2 * i] = decay * sums[2 * i] + d * ec[i]
                sums[2 * i + 1] = decay * sums[2 * i + 1] + d * d
            self._t_sums = t
