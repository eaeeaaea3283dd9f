"""One car's estimator as the node runs it, without ROS: timing from stamps, the command in
effect, the order of measurements, and what each kind of bad input gets. The node and the offline
replay both drive this class, so a bag replayed offline is estimated exactly as the live node
would.

Measurements (camera, IMU, wheel speed) are applied at their own timestamps, in time order. The
filter keeps a history of its state after each measurement over the last `history_s`; one that
arrives older than the newest applied is inserted at its time and the filter re-runs from there
(robot_localization's smooth_lagged_data). Older than the history: rejected and counted.

Times are seconds (floats) on the stamps' clock.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import enum
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.filters.horizon import Horizon, predict_horizon


@dataclass(frozen=True)
class PipelineConfig:
    camera_timeout_s: float = 0.5  # longer without an accepted frame: warn, re-initialise on return
    command_timeout_s: float = 0.1  # older command: D = 0, delta = 0 (neutral), flagged
    actuation_delay_s: float = 0.0  # the command acting at t is the latest stamped <= t - delay
    time_jump_back_s: float = 1.0  # a stamp this far behind the last: the source restarted, reset
    nis_reset_threshold: float = 50.0  # mean NIS over nis_window frames above this: reset
    nis_window: int = 100
    health_check_every: int = 10  # frames between positive-definiteness checks of P
    history_s: float = 0.1  # late measurements up to this much older than the newest: inserted
    camera_latency_s: float = 0.0  # a pose measures the car at its stamp minus this
    publish_time: str = "measurement"  # or "now": the output predicted to the caller's now
    wheel_timeout_s: float = 0.1  # older wheel speed: slip ratio from the model instead

    def __post_init__(self) -> None:
        if self.publish_time not in PUBLISH_TIMES:
            raise ValueError(f"publish_time must be one of {PUBLISH_TIMES}, "
                             f"got {self.publish_time!r}")
        if not (self.history_s >= 0.0 and self.camera_latency_s >= 0.0):
            raise ValueError("history_s and camera_latency_s must be >= 0")


PUBLISH_TIMES = ("measurement", "now")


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
    late_inserted: int = 0  # measurements (any sensor) older than the newest, inserted
    imu_samples: int = 0
    imu_fused: int = 0
    imu_rejected: int = 0  # NaN/Inf, gated, or older than the history
    wheel_samples: int = 0
    wheel_fused: int = 0
    wheel_rejected: int = 0
    sensor_ignored: int = 0  # IMU/wheel before the first camera frame, or with the sensor off


@dataclass
class _Applied:
    """A measurement the filter has fused, and its state afterwards (for re-runs)."""

    t: float
    kind: str  # "camera", "imu" or "wheel"
    z: tuple
    x: np.ndarray
    P: np.ndarray
    gated_in_a_row: int
    wheel_kappa: float | None


@dataclass
class PoseResult:
    event: Event
    estimate: Estimate | None = None  # None when the frame was rejected
    command: tuple[float, float] = (0.0, 0.0)  # the input used over the step
    command_stale: bool = False
    log: str | None = None  # a line for the node's log, where something happened
    log_level: str = "warn"  # "info", "warn" or "error" (divergence)
    stamp: float = math.nan  # time of the estimate: the measurement's, the newest's, or now
    late: bool = False  # the frame was older than the newest measurement: inserted


@dataclass
class CarEstimator:
    params: EstimatorParams
    config: PipelineConfig = field(default_factory=PipelineConfig)
    filter_factory: Callable = FusionEKF  # or ThesisEKF, AppendixAFilter (camera only)

    def __post_init__(self) -> None:
        self.ekf = self.filter_factory(self.params)
        self.counters = Counters()
        self._t_head: float | None = None  # time of the newest measurement applied
        self._t_cam: float | None = None  # measurement time of the newest camera frame
        self._t_accepted: float | None = None
        self._t_wheel = -math.inf
        self._history: list[_Applied] = []
        self._ordered = hasattr(self.ekf, "predict_update")  # else (baseline): no history
        self._commands: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=256
        )
        self._nis: collections.deque[float] = collections.deque(maxlen=self.config.nis_window)
        self._reset_pending = False
        self.last_estimate: Estimate | None = None
        self.last_stamp = math.nan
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
        if delay <= 0.0:  # the latest stamped before t (left limit); clocks apart: the latest
            for c in reversed(self._commands):
                if c[0] < t:
                    chosen = c
                    break
            else:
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
        cmds = self._commands
        j = max(len(cmds) - 1, 0)  # the newest command acting by a: older ones do not matter
        while j > 0 and cmds[j][0] + delay > a:
            j -= 1
        for stamp, d, s in itertools.islice(cmds, j, None):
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

    def on_pose(self, t: float, z: np.ndarray, now: float | None = None) -> PoseResult:
        """A camera frame stamped t with z = [x, y, yaw]. It measured the car at
        t - camera_latency_s. `now` (the caller's clock) is where publish_time "now" predicts
        the output to."""
        c = self.counters
        c.frames += 1
        zx, zy, zpsi = (float(v) for v in z)
        if not (math.isfinite(t) and math.isfinite(zx) and math.isfinite(zy)
                and math.isfinite(zpsi)):
            c.rejected_nonfinite += 1
            return PoseResult(Event.REJECTED_NONFINITE)
        tm = t - self.config.camera_latency_s
        log = None
        reinit = late = False
        if self._t_head is not None:
            if tm == self._t_cam or (tm < self._t_head and any(
                    e.kind == "camera" and e.t == tm for e in self._history)):
                c.rejected_duplicate += 1
                return PoseResult(Event.REJECTED_DUPLICATE)
            if tm < self._t_head:
                if self._t_head - tm >= self.config.time_jump_back_s:
                    c.time_jumps += 1
                    reinit = True
                    log = (f"time jumped back by {self._t_head - tm:.3f} s (a restarted source?): "
                           "filter reset")
                    self._commands.clear()
                elif not self._insertable(tm):
                    c.rejected_out_of_order += 1
                    return PoseResult(Event.REJECTED_OUT_OF_ORDER)
                else:
                    late = True
            elif self.camera_age(tm) > self.config.camera_timeout_s:
                c.camera_timeouts += 1
                reinit = True
                log = f"no camera frame for {self.camera_age(tm):.3f} s: re-initialised"
        if self._reset_pending:
            reinit, self._reset_pending, late = True, False, False
            c.resets += 1
            log = log or "reset requested: re-initialised from this frame"
        if reinit:
            self._reset_filter()

        if (getattr(self.ekf, "wheel_kappa", None) is not None
                and tm - self._t_wheel > self.config.wheel_timeout_s):
            self.ekf.wheel_kappa = None  # the wheel went quiet: the model's slip ratio
        u, stale = self.command_at(tm)
        if stale:
            c.command_timeouts += 1
        self.command_stale = stale
        zz = np.array((zx, zy, zpsi))
        if not self.ekf.initialized or not self._ordered:
            dt = 0.0 if self._t_head is None or not self.ekf.initialized else tm - self._t_head
            est = self.ekf.step(zz, np.array(u), dt)
            self._t_head = tm
            self._record(tm, "camera", (zx, zy, zpsi))
            stamp = tm
        else:
            if late:
                c.late_inserted += 1
            status, nis, innovation = self._apply(tm, "camera", (zx, zy, zpsi))
            stamp = tm
            if late:  # the state at this frame's time, from the history, with its own NIS
                est = dataclasses.replace(self._estimate_at(tm, np.array(u), status), nis=nis,
                                          innovation=innovation)
            else:
                est = self.ekf.estimate(np.array(u), status)
        self._t_cam = tm if self._t_cam is None or tm > self._t_cam else self._t_cam
        event = Event.ESTIMATED
        if est.status is UpdateStatus.INITIALISED:
            event = Event.REINITIALISED if reinit else Event.INITIALISED
            self._t_accepted = tm
        elif est.status is UpdateStatus.ACCEPTED:
            c.accepted += 1
            self._t_accepted = max(tm, self._t_accepted or tm)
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
            self._reset_filter()
            est = self.ekf.step(zz, np.array(u), 0.0)  # re-initialise from this frame
            self._t_head = self._t_cam = stamp = tm
            self._record(tm, "camera", (zx, zy, zpsi))
            event = Event.REINITIALISED
        else:
            self.healthy = True
        if (self.config.publish_time == "now" and now is not None and now > stamp
                and math.isfinite(now) and now - stamp < self.config.camera_timeout_s):
            est, stamp = self.predict_to(now, est.status), now
        self.last_estimate, self.last_stamp = est, stamp
        return PoseResult(event, est, u, stale, log, level, stamp, late)

    def on_imu(self, t: float, gyro_z: float, accel_x: float, accel_y: float) -> UpdateStatus:
        """An IMU sample stamped t (gyro z [rad/s], specific force x, y [m/s^2], car frame)."""
        c = self.counters
        c.imu_samples += 1
        status = self._sensor(t, "imu", (gyro_z, accel_x, accel_y), "imu_enabled")
        if status is UpdateStatus.ACCEPTED:
            c.imu_fused += 1
        elif status is not None:
            c.imu_rejected += 1
        return status

    def on_wheel(self, t: float, omega: float) -> UpdateStatus:
        """A rear wheel speed [rad/s] stamped t."""
        c = self.counters
        c.wheel_samples += 1
        status = self._sensor(t, "wheel", (omega,), "wheel_enabled")
        if status is UpdateStatus.ACCEPTED:
            c.wheel_fused += 1
            self._t_wheel = max(self._t_wheel, t)
        elif status is not None:
            c.wheel_rejected += 1
        return status

    def _sensor(self, t: float, kind: str, z: tuple, enabled: str) -> UpdateStatus | None:
        """None: ignored (sensor off, or no camera frame yet); else the update's status, with
        REJECTED_TOO_OLD for a sample older than the history."""
        if not getattr(self.ekf, enabled, False) or not self.ekf.initialized or not self._ordered:
            self.counters.sensor_ignored += 1
            return None
        if not (math.isfinite(t) and all(math.isfinite(v) for v in z)):
            return UpdateStatus.REJECTED_NONFINITE
        for e in reversed(self._history):  # the same sample twice (a duplicated message)
            if e.t < t:
                break
            if e.t == t and e.kind == kind:
                return UpdateStatus.REJECTED_DUPLICATE
        if t < self._t_head:
            if not self._insertable(t):
                return UpdateStatus.REJECTED_TOO_OLD
            self.counters.late_inserted += 1
        status = self._apply(t, kind, z)[0]
        if status is UpdateStatus.DIVERGED:
            self.request_reset()
        return status

    # -- time order ----------------------------------------------------------------------------
    def _insertable(self, t: float) -> bool:
        """A late measurement at t can be inserted: within history_s of the newest, and after
        the oldest state kept."""
        h = self._history
        return (self.config.history_s > 0.0 and bool(h) and h[0].t <= t
                and self._t_head - t <= self.config.history_s)

    def _apply(self, t: float, kind: str, z: tuple) -> tuple[UpdateStatus, float, np.ndarray]:
        """Fuse a measurement at t: in order, predict to t and update; late, go back to the
        state before t, fuse it there and re-run every later measurement. Returns the update's
        status, NIS and (camera) innovation."""
        if t >= self._t_head:
            out = self._advance(self._t_head, t, kind, z)
            self._t_head = t
            self._record(t, kind, z)
            return out
        h = self._history
        i = bisect.bisect_right([e.t for e in h], t) - 1
        anchor, redo = h[i], h[i + 1:]
        del h[i + 1:]
        self._restore(anchor)
        out = self._advance(anchor.t, t, kind, z)
        self._record(t, kind, z)
        t_prev = t
        for e in redo:
            self._advance(t_prev, e.t, e.kind, e.z)
            self._record(e.t, e.kind, e.z)
            t_prev = e.t
        return out

    def _advance(self, t0: float, t1: float, kind: str, z: tuple):
        """Predict from t0 to t1 through the commands, then fuse z (eqs. 2.1-2.7)."""
        ekf = self.ekf
        u = None
        if t1 > t0:
            for u, dt in self.input_segments(t0, t1):
                ekf.predict(np.asarray(u, float), dt)
        u_now = np.asarray(u if u is not None else self.command_at(t1)[0], float)
        if kind == "camera":
            ekf.last_nis, ekf.last_innovation = math.nan, np.zeros(3)
            status = ekf.update(np.asarray(z))
            return status, ekf.last_nis, ekf.last_innovation
        if kind == "imu":
            status = ekf.update_imu(z[0], z[1], z[2], u_now)
        else:
            status = ekf.update_wheel(z[0], u_now)
        return status, ekf.last_sensor_nis, np.zeros(3)

    def _record(self, t: float, kind: str, z: tuple) -> None:
        hist_s = self.config.history_s
        if hist_s <= 0.0 or not self._ordered:
            return
        h = self._history
        h.append(self._snapshot(t, kind, z))
        limit = self._t_head - hist_s
        while len(h) >= 2 and h[1].t <= limit:  # keep one state at or before the limit
            h.pop(0)

    def _snapshot(self, t: float, kind: str, z: tuple) -> _Applied:
        ekf = self.ekf
        return _Applied(t, kind, z, ekf.x.copy(), ekf.P.copy(), ekf.gated_in_a_row,
                        getattr(ekf, "wheel_kappa", None))

    def _restore(self, e: _Applied) -> None:
        ekf = self.ekf
        ekf.x, ekf.P = e.x.copy(), e.P.copy()
        ekf.gated_in_a_row = e.gated_in_a_row
        if hasattr(ekf, "wheel_kappa"):
            ekf.wheel_kappa = e.wheel_kappa

    def _estimate_at(self, t: float, u: np.ndarray, status: UpdateStatus) -> Estimate:
        """The estimate after the measurement at t (kept in the history), not the newest."""
        entry = next(e for e in reversed(self._history) if e.t == t)
        keep = self._snapshot(t, "", ())
        self._restore(entry)
        est = self.ekf.estimate(u, status)
        self._restore(keep)
        return est

    def _reset_filter(self) -> None:
        self.ekf.reset()
        self._nis.clear()
        self._history.clear()
        self._t_head = self._t_cam = None
        self._t_wheel = -math.inf

    # -- outputs for the MPC -------------------------------------------------------------------
    def predict_to(self, t: float, status: UpdateStatus) -> Estimate:
        """The newest estimate predicted on to t with the commands known; the filter itself is
        left as it was (latency compensation)."""
        ekf = self.ekf
        x, P = ekf.x.copy(), ekf.P.copy()
        for u, dt in self.input_segments(self._t_head, t):
            ekf.predict(np.asarray(u, float), dt)
        est = ekf.estimate(np.array(self.command_at(t)[0]), status)
        ekf.x, ekf.P = x, P
        return est

    def horizon(self, steps: int) -> Horizon | None:
        """The last output predicted over `steps` steps of Ts with the latest command held
        (neutral if it is stale). None before the first estimate."""
        est = self.last_estimate
        if est is None or not self.ekf.initialized:
            return None
        u = self.command_at(self.last_stamp)[0]
        f = self.params.filter
        dist = getattr(self.ekf, "accel_disturbance", (0.0, 0.0))
        tau = self.params.sensors.accel_disturbance_tau_s
        return predict_horizon(self.ekf.model, est.x, self.last_stamp, u, steps, f.ts_s,
                               f.substeps, dist, tau)

    # -- state ---------------------------------------------------------------------------------
    def camera_age(self, now: float) -> float:
        return math.inf if self._t_accepted is None else now - self._t_accepted

    def update_params(self, params: EstimatorParams) -> None:
        """New model or noise parameters; the state and covariance carry over."""
        old = self.ekf
        self.params = params
        self.ekf = self.filter_factory(params)
        self._history.clear()  # states of the old filter: late data before now is refused
        if old.initialized and old.x.shape == self.ekf.x.shape:
            self.ekf.x, self.ekf.P, self.ekf.initialized = old.x.copy(), old.P.copy(), True
        else:  # a sensor switched on or off: the state changed shape
            self._reset_filter()


def _finite(e: Estimate) -> bool:
    """Every number finite (a sum is: NaN and Inf propagate through it)."""
    t = e.tyres
    return math.isfinite(float(e.x.sum()) + float(e.P.sum()) + t.slip_angle_front
                         + t.slip_angle_rear + t.Ffy + t.Fry + t.Frx)
