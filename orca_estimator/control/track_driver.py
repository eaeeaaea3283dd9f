"""A driver for the ORCA track: Stanley steering and a speed profile with a PI speed loop.

It drives from whatever state it is given (the simulator's truth, or an estimate in closed loop),
x = [Px, vx, Py, vy, psi, psi_dot], and returns u = [D, delta].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.track import Track


@dataclass
class DriverConfig:
    a_lat_mps2: float = 4.0  # lateral acceleration the speed profile plans for
    a_accel_mps2: float = 2.5  # acceleration the profile plans for
    a_brake_mps2: float = 1.5  # braking the profile plans for (D >= -0.1 brakes weakly)
    traction_share: float = 0.75  # duty is capped so Frx stays below this share of traction
    v_max_mps: float = 2.5
    lookahead_s: float = 0.05  # the reference is taken this far ahead in time [s]
    k_heading: float = 1.0
    k_lateral: float = 3.0  # [1/s] lateral-offset gain (Stanley)
    understeer_rad_s2_per_m: float = 0.011  # (m/L)(lr/Cf - lf/Cr) of the ORCA car
    kp_speed: float = 0.8  # [1/(m/s)] duty per speed error
    ki_speed: float = 1.5
    steering_max_rad: float = 0.35
    duty_min: float = -0.1
    duty_max: float = 1.0
    # drivetrain used for the speed feed-forward (ORCA values; the driver knows its car)
    cm1: float = 0.287
    cm2: float = 0.0545
    cr0: float = 0.0518
    cr2: float = 0.00035
    wheelbase_m: float = 0.062
    frx_traction_n: float = 0.1833  # E_eps * Dr / E_long of the ORCA model
    # Feedback on what only a dynamic estimator provides (0 / None: off, as the sim's driver):
    k_yaw_rate: float = 0.0  # steering per yaw-rate error against vx * curvature [rad/(rad/s)]
    slip_limit_deg: float | None = None  # rear slip beyond this cuts the throttle
    k_slip: float = 4.0  # duty cut per rad of slip beyond the limit


def speed_profile(track: Track, cfg: DriverConfig) -> np.ndarray:
    """Per track point: min(v_max, sqrt(a_lat/|kappa|)), then limited by the acceleration and
    braking limits over the closed loop (forward and backward passes, twice round)."""
    k = np.abs(track.curvature)
    v = np.minimum(cfg.v_max_mps, np.sqrt(cfg.a_lat_mps2 / np.maximum(k, 1e-6)))
    n = len(v)
    ds = track.seg_len
    for _ in range(2):
        for i in range(2 * n):  # accelerate forwards
            a, b = i % n, (i + 1) % n
            v[b] = min(v[b], math.sqrt(v[a] ** 2 + 2 * cfg.a_accel_mps2 * ds[a]))
        for i in range(2 * n, 0, -1):  # brake backwards
            a, b = i % n, (i - 1) % n
            v[b] = min(v[b], math.sqrt(v[a] ** 2 + 2 * cfg.a_brake_mps2 * ds[b]))
    return v


class TrackDriver:
    def __init__(
        self,
        track: Track,
        cfg: DriverConfig | None = None,
        speed_override: Callable[[float, float], float | None] | None = None,
        duty_override: Callable[[float, float, float], float | None] | None = None,
    ) -> None:
        self.track = track
        self.cfg = cfg or DriverConfig()
        self.profile = speed_profile(track, self.cfg)
        self.speed_override = speed_override  # (t, v_profile) -> v_ref or None
        self.duty_override = duty_override  # (t, curvature ahead, vx) -> duty or None
        self.reset()

    def reset(self) -> None:
        """Start again from wherever the car is: the speed loop from zero, the progress from a
        search of the whole track (the profile, the costly part, is kept)."""
        self._hint: int | None = None
        self._integral = 0.0
        self._t_last: float | None = None
        self.s = 0.0  # progress along the track [m], continuous over laps
        self._s_wrapped: float | None = None

    def feedforward_duty(self, v: float) -> float:
        c = self.cfg
        return (c.cr0 + c.cr2 * v * v) / (c.cm1 - c.cm2 * v) if v > 0.01 else 0.0

    def command(self, t: float, x, slip_rear: float | None = None) -> tuple[float, float]:
        """x = [Px, vx, Py, vy, psi, psi_dot]; slip_rear [rad] for the slip limiter."""
        c = self.cfg
        px, vx, py, _, psi, r = (float(v) for v in x)
        proj = self.track.project(px, py, self._hint)
        self._hint = proj.index
        if self._s_wrapped is not None:
            ds = proj.s - self._s_wrapped
            if ds < -0.5 * self.track.length:
                ds += self.track.length
            elif ds > 0.5 * self.track.length:
                ds -= self.track.length
            self.s += ds
        self._s_wrapped = proj.s

        # Stanley-type steering at a point slightly ahead (actuation lag), with curvature and
        # understeer feed-forward.
        look = c.lookahead_s * max(vx, 0.0)
        s_ahead = proj.s + look
        kappa = self.track.curvature_at(s_ahead)
        _, _, heading = self.track.point_at(s_ahead)
        heading_err = wrap(heading - psi)
        delta = (
            math.atan(c.wheelbase_m * kappa)
            + c.understeer_rad_s2_per_m * vx * vx * kappa
            + c.k_heading * heading_err
            - math.atan(c.k_lateral * proj.lateral / (abs(vx) + 0.3))
            + c.k_yaw_rate * (vx * kappa - r)
        )
        delta = max(-c.steering_max_rad, min(c.steering_max_rad, delta))

        v_ref = float(self.profile[proj.index])
        self.v_ref = v_ref
        if self.speed_override is not None:
            o = self.speed_override(t, v_ref)
            if o is not None:
                v_ref = o
        dt = 0.0 if self._t_last is None else max(0.0, t - self._t_last)
        self._t_last = t
        err = v_ref - vx
        self._integral = max(-0.3, min(0.3, self._integral + c.ki_speed * err * dt))
        if v_ref <= 0.0:
            self._integral = 0.0
            duty = 0.0 if abs(vx) < 0.05 else c.duty_min  # brake, then stand
        else:
            duty = self.feedforward_duty(v_ref) + c.kp_speed * err + self._integral
        v = max(vx, 0.0)
        duty_traction = (c.traction_share * c.frx_traction_n + c.cr0 + c.cr2 * v * v) / (
            c.cm1 - c.cm2 * v
        )
        duty = max(c.duty_min, min(c.duty_max, duty_traction, duty))
        if c.slip_limit_deg is not None and slip_rear is not None:
            excess = abs(slip_rear) - math.radians(c.slip_limit_deg)
            if excess > 0.0:
                duty = max(c.duty_min, min(duty, self.feedforward_duty(v_ref) - c.k_slip * excess))
        if self.duty_override is not None:
            o = self.duty_override(t, kappa, vx)
            if o is not None:
                duty = max(c.duty_min, min(c.duty_max, o))
        return duty, delta
