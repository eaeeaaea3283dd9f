"""One car's estimator as the node runs it, without ROS: timing from stamps, the command in
effect, and what each kind of bad input gets. The node and the offline replay both drive this
class, so a bag replayed offline is estimated exactly as the live node would.

Times are seconds (floats) on the stamps' clock.
"""

from __future__ import annotations

import collections
import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .ekf import ThesisEKF
from .estimate import Estimate, UpdateStatus
from .params import EstimatorParams


@dataclass(frozen=True)
class PipelineConfig:
    camera_timeout_s: float = 0.5  # longer without an accepted frame: warn, re-initialise on return
    command_timeout_s: float = 0.1  # older command: D = 0, delta = 0 (neutral), flagged
    actuation_delay_s: float = 0.0  # the command acting at t is the latest stamped <= t - delay
    time_jump_back_s: float = 1.0  # a stamp this far behind the last: the source restarted, reset
    nis_reset_threshold: float = 50.0  # mean NIS over nis_window frames above this: reset
    nis_window: int = 100
    health_check_every: int = 10  # frames between positive-definiteness checks of P


class Event(enum.Enum):
    ESTIMATED = "estimated"
    INITIALISED = "initialised"
    REINITIALISED = "reinitialised"  # after a camera timeout, a time jump, a reset or divergence
    REJECTED_NONFINITE = "rejected_nonfinite"
    REJECTED_OUT_OF_ORDER = "rejected_out_of_order"
    REJECTED_DUPLICATE = "rejected_duplicate"


@dataclass
class Counters:
    frames: int = 0
    accepted: int = 0
    gated: int = 0
    rejected_nonfinite: int = 0
    rejected_out_of_order: int = 0
    rejected_duplicate: int = 0
    camera_timeouts: int = 0
    time_jumps: int = 0
    resets: int = 0
    divergences: int = 0
    commands: int = 0
    commands_clamped: int = 0
    commands_rejected: int = 0
    command_timeouts: int = 0  # frames estimated with the neutral command


@dataclass
class PoseResult:
    event: Event
    estimate: Estimate | None = None  # None when the frame was rejected
    command: tuple[float, float] = (0.0, 0.0)  # the input used over the step
    command_stale: bool = False
    log: str | None = None  # a line for the node's log, where something happened
    log_level: str = "warn"  # "info", "warn" or "error" (divergence)


@dataclass
class CarEstimator:
    params: EstimatorParams
    config: PipelineConfig = field(default_factory=PipelineConfig)
    filter_factory: Callable = ThesisEKF  # or AppendixAFilter: anything with the EKF's API

    def __post_init__(self) -> None:
        self.ekf = self.filter_factory(self.params)
        self.counters = Counters()
        self._t_last: float | None = None  # stamp of the last frame the filter stepped on
        self._t_accepted: float | None = None
        self._commands: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=256
        )
        self._nis: collections.deque[float] = collections.deque(maxlen=self.config.nis_window)
        self._reset_pending = False
        self.last_estimate: Estimate | None = None
        self.last_nis = math.nan
        self.command_stale = False
        self.healthy = True

    # -- inputs --------------------------------------------------------------------------------
    def on_command(self, t: float, duty: float, steering: float) -> bool:
        """Store a command; out-of-range values are clamped and counted, NaN is refused."""
        self.counters.commands += 1
        if not (math.isfinite(t) and math.isfinite(duty) and math.isfinite(steering)):
            self.counters.commands_rejected += 1
            return False
        lim = self.params.limits
        d = min(max(duty, lim.duty_min), lim.duty_max)
        s = min(max(steering, -lim.steering_max_rad), lim.steering_max_rad)
        if d != duty or s != steering:
            self.counters.commands_clamped += 1
        self._commands.append((t, d, s))
        return True

    def command_at(self, t: float) -> tuple[tuple[float, float], bool]:
        """The input acting at t, and whether it is stale (then neutral: D = 0, delta = 0)."""
        delay = self.config.actuation_delay_s
        chosen = None
        if delay <= 0.0:
            chosen = self._commands[-1] if self._commands else None
        else:
            for c in reversed(self._commands):
                if c[0] <= t - delay:
                    chosen = c
                    break
        if chosen is None or t - delay - chosen[0] > self.config.command_timeout_s:
            return (0.0, 0.0), True
        return (chosen[1], chosen[2]), False

    def input_segments(self, a: float, b: float) -> list[tuple[tuple[float, float], float]]:
        """The input over (a, b] as (u, duration) pieces: each command acts from its stamp plus
        the actuation delay until the next one; one older than the timeout gives the neutral
        input. A command stamped later than b (clocks apart) acts from a."""
        delay, timeout = self.config.actuation_delay_s, self.config.command_timeout_s
        u: tuple[float, float] | None = None
        since = -math.inf  # when u started to act
        out, t = [], a
        for stamp, d, s in self._commands:
            start = stamp + delay
            if start <= a:
                u, since = (d, s), start
            elif start < b:
                if u is None:
                    u, since = (d, s), a  # nothing acted before: this one from the start
                    continue
                out.append((u, start - t))
                u, since, t = (d, s), start, start
        if u is None:  # no command at all, or only ones stamped beyond b
            if not self._commands:
                return [((0.0, 0.0), b - a)]
            u, since = self._commands[-1][1:], a
        t_stale = since + timeout
        if t_stale < b:
            if t_stale > t:
                out.append((u, t_stale - t))
            out.append(((0.0, 0.0), b - max(t, t_stale)))
        else:
            out.append((u, b - t))
        return [(uu, dt) for uu, dt in out if dt > 0.0]

    def request_reset(self) -> None:
        """Re-initialise from the next camera frame (the node's ~/reset service)."""
        self._reset_pending = True

    def on_pose(self, t: float, z: np.ndarray) -> PoseResult:
        """Step the filter on a camera frame stamped t with z = [x, y, yaw]."""
        c = self.counters
        c.frames += 1
        zx, zy, zpsi = (float(v) for v in z)
        if not (math.isfinite(t) and math.isfinite(zx) and math.isfinite(zy)
                and math.isfinite(zpsi)):
            c.rejected_nonfinite += 1
            return PoseResult(Event.REJECTED_NONFINITE)
        log = None
        reinit = False
        if self._t_last is not None:
            if t == self._t_last:
                c.rejected_duplicate += 1
                return PoseResult(Event.REJECTED_DUPLICATE)
            if t < self._t_last:
                if self._t_last - t < self.config.time_jump_back_s:
                    c.rejected_out_of_order += 1
                    return PoseResult(Event.REJECTED_OUT_OF_ORDER)
                c.time_jumps += 1
                reinit = True
                log = (f"time jumped back by {self._t_last - t:.3f} s (a restarted source?): "
                       "filter reset")
                self._commands.clear()
            elif self.camera_age(t) > self.config.camera_timeout_s:
                c.camera_timeouts += 1
                reinit = True
                log = f"no camera frame for {self.camera_age(t):.3f} s: re-initialised"
        if self._reset_pending:
            reinit, self._reset_pending = True, False
            c.resets += 1
            log = log or "reset requested: re-initialised from this frame"
        if reinit:
            self.ekf.reset()
            self._nis.clear()

        u, stale = self.command_at(t)
        if stale:
            c.command_timeouts += 1
        self.command_stale = stale
        dt = 0.0 if self._t_last is None or not self.ekf.initialized else t - self._t_last
        if dt > 0.0 and hasattr(self.ekf, "predict_update"):
            # piecewise-constant input: the command changed inside the frame interval
            est = self.ekf.predict_update(z, self.input_segments(self._t_last, t), u)
        else:
            est = self.ekf.step(z, np.array(u), dt)
        self._t_last = t
        event = Event.ESTIMATED
        if est.status is UpdateStatus.INITIALISED:
            event = Event.REINITIALISED if reinit else Event.INITIALISED
            self._t_accepted = t
        elif est.status is UpdateStatus.ACCEPTED:
            c.accepted += 1
            self._t_accepted = t
        elif est.status is UpdateStatus.GATED:
            c.gated += 1
        if math.isfinite(est.nis):
            self.last_nis = est.nis
            if est.status is UpdateStatus.ACCEPTED:  # gated outliers are not the filter's fault
                self._nis.append(est.nis)

        diverged = est.status is UpdateStatus.DIVERGED or not _finite(est)
        if not diverged and c.frames % self.config.health_check_every == 0:
            diverged = not self.ekf.healthy()
        if not diverged and len(self._nis) == self._nis.maxlen:
            mean_nis = sum(self._nis) / len(self._nis)
            if mean_nis > self.config.nis_reset_threshold:
                diverged = True
                log = f"mean NIS {mean_nis:.1f} over {len(self._nis)} frames: filter reset"
        level = "warn"
        if diverged:
            level = "error"
            c.divergences += 1
            self.healthy = False
            log = log or "covariance not positive definite or state not finite: filter reset"
            self.ekf.reset()
            self._nis.clear()
            est = self.ekf.step(z, np.array(u), 0.0)  # re-initialise from this frame
            event = Event.REINITIALISED
        else:
            self.healthy = True
        self.last_estimate = est
        return PoseResult(event, est, u, stale, log, level)

    # -- state ---------------------------------------------------------------------------------
    def camera_age(self, now: float) -> float:
        return math.inf if self._t_accepted is None else now - self._t_accepted

    def update_params(self, params: EstimatorParams) -> None:
        """New model or noise parameters; the state and covariance carry over."""
        old = self.ekf
        self.params = params
        self.ekf = self.filter_factory(params)
        if old.initialized:
            self.ekf.x, self.ekf.P, self.ekf.initialized = old.x.copy(), old.P.copy(), True


def _finite(e: Estimate) -> bool:
    """Every number finite (a sum is: NaN and Inf propagate through it)."""
    t = e.tyres
    return math.isfinite(float(e.x.sum()) + float(e.P.sum()) + t.slip_angle_front
                         + t.slip_angle_rear + t.Ffy + t.Fry + t.Frx)
