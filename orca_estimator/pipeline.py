"""One car's estimator as the node runs it, without ROS: timing from stamps, the command in
effect, the order of measurements, and what each kind of bad input gets. The node and the offline
replay both drive this class, so a bag replayed offline is estimated as the live node would.

Measurements (camera, IMU, wheel speed) are applied at their own timestamps, in time order. The
filter keeps a history of its state after each measurement over the last `history_s`; one that
arrives older than the newest applied is inserted at its time and the filter re-runs from there
(robot_localization's smooth_lagged_data). Older than the history: rejected and counted.

The filter is used only through filters.kalman.Filter. Times are seconds (floats) on the stamps'
clock.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from orca_estimator.commands import CommandBuffer, Input
from orca_estimator.core import jit
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.params import (
    EstimatorParams,
    ParameterError,
    coerce_number,
    load_section,
    spec,
    validate_fields,
)
from orca_estimator.core.stability import integration
from orca_estimator.filters.adaptive_r import CameraNoiseTimeline, CameraNoiseTracker
from orca_estimator.filters.camera import two_point_rates
from orca_estimator.filters.factory import make_ekf
from orca_estimator.filters.horizon import Horizon, HorizonBias, HorizonBlend, predict_horizon
from orca_estimator.filters.kalman import (
    CAMERA,
    IMU,
    INITIALISED,
    STEP_FIRST_NIS,
    WHEEL,
    Disturbance,
    Filter,
    FilterState,
    Rates,
    Update,
    finite_sum,
)
from orca_estimator.waiting import WaitingSamples

if jit.NUMBA:
    from orca_estimator.filters import compiled

PUBLISH_TIMES = ("measurement", "now")
_FUSED = (UpdateStatus.ACCEPTED, UpdateStatus.FORCED)
TWO_POINT_MAX_FRAMES = 3.5  # a restart's partner frame at most this many Ts before it
MAX_HELD_FRAMES = 3  # a restart mid-run holds at most this many frames waiting for a partner
DROP_NOTE_EVERY_S = 1.0  # dropped waiting samples: a log line at most this often [s]
# a measured value (pose [m, rad], IMU, wheel speed) larger than this is a corrupted one, refused
# with NaN and Inf: nothing measured comes near, and at 1e300 an innovation overflows
MEASUREMENT_MAX = 1e6
# stamps on a camera's grid differ from whole periods by rounding: a gap of exactly
# camera_timeout_s (25 frames at 100 Hz for 0.25 s) is no timeout
STAMP_EPS_S = 1e-6


def _measured(t: float, values: Sequence[float]) -> bool:
    """A finite stamp and values within MEASUREMENT_MAX (NaN and Inf are not)."""
    return math.isfinite(t) and all(abs(v) <= MEASUREMENT_MAX for v in values)


@dataclass(frozen=True)
class PipelineConfig:
    """How the pipeline treats time and bad input. The node declares each field as a ROS
    parameter of the same name, with this doc and range."""

    camera_timeout_s: float = spec(
        0.5, 0.02, 60.0, "no accepted frame for longer: WARN, re-initialise on return [s]")
    command_timeout_s: float = spec(
        0.1, 0.005, 60.0, "older command: neutral input (D 0, delta 0), flagged [s]")
    actuation_delay_s: float = spec(
        0.0, 0.0, 1.0, "a command acts this long after its stamp [s]")
    time_jump_back_s: float = spec(
        1.0, 0.01, 3600.0, "a stamp this far behind the newest: the source restarted, reset [s]")
    nis_reset_threshold: float = spec(
        50.0, 3.0, 1e9, "mean camera NIS over nis_window accepted frames above this: reset")
    nis_window: int = field(default=100, metadata={
        "min": 1, "max": 100000, "doc": "accepted frames in the mean NIS of divergence checks"})
    health_check_every: int = field(default=10, metadata={
        "min": 1, "max": 100000, "doc": "frames between positive-definiteness checks of P"})
    history_s: float = spec(
        0.1, 0.0, 5.0, "late measurements up to this much older than the newest are inserted "
        "and the filter re-runs; older: rejected, counted. IMU/wheel samples more than this "
        "ahead of the newest frame wait for the frames [s]")
    camera_latency_s: float = spec(
        0.0, 0.0, 1.0, "a pose measured the car this long before its stamp [s]")
    publish_time: str = field(default="measurement", metadata={
        "choices": PUBLISH_TIMES, "doc": "measurement: the state at the frame's time; now: "
        "predicted to the node's clock"})
    wheel_timeout_s: float = spec(
        0.1, 0.001, 60.0, "older wheel speed: slip ratio from the model instead [s]")
    command_time_uncertainty_s: float = spec(
        0.0, 0.0, 1.0, "a command may have acted this much earlier or later than its stamp "
        "says (a log that samples the commands at 10 Hz: 0.05): within that of a change of "
        "command, the prediction carries either input's effect as noise [s]")

    horizon_bias_tau_s: float = spec(
        0.0, 0.0, 60.0, "the horizon adds its own one-step error, averaged over this long "
        "(filters.horizon.HorizonBias); 0: off [s]")
    horizon_blend_tau_s: float = spec(
        0.0, 0.0, 600.0, "the horizon's poses blend the model's with constant turn rate by "
        "their errors over this long (filters.horizon.HorizonBlend); 0: the model's [s]")

    def __post_init__(self) -> None:
        try:
            validate_fields("", self)
        except ParameterError as exc:
            raise ValueError(str(exc)) from None

    @classmethod
    def from_params_file(cls, path: str | Path, node_name: str = "estimator_node",
                         **overrides: Any) -> PipelineConfig:
        """The node's pipeline settings in a params file (the defaults where it has none), so
        the offline tools estimate as the node configured by the same file does."""
        section = load_section(path, node_name)
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        vals = {k: coerce_number(defaults[k], v) for k, v in section.items() if k in defaults}
        return cls(**{**vals, **overrides})


class Event(enum.Enum):
    ESTIMATED = "estimated"
    INITIALISED = "initialised"
    REINITIALISED = "reinitialised"  # after a camera timeout, a time jump, a reset or divergence
    HELD = "held"  # a restart mid-run with no recent frame waits for the next: nothing published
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
    commands_late: int = 0  # acted before the newest measurement: the history re-runs with them
    command_reruns: int = 0  # history re-runs for late commands (one for any number at a time)
    late_inserted: int = 0  # measurements (any sensor) older than the newest, inserted
    imu_samples: int = 0
    imu_fused: int = 0
    imu_rejected: int = 0  # NaN/Inf, gated, or older than the history
    wheel_samples: int = 0
    wheel_fused: int = 0
    wheel_rejected: int = 0
    sensor_ignored: int = 0  # IMU/wheel before the first camera frame, or with the sensor off
    sensor_waited: int = 0  # IMU/wheel samples held until the camera's frames caught up
    sensor_dropped: int = 0  # held samples no frame caught up with (camera_timeout_s, restart)
    pose_steps: int = 0  # the camera's level jumped and stayed: the pose moved to it
    tracker_faults: int = 0  # runs of frames whose yaw flipped, waited out (kalman.Gate)
    restarts_held: int = 0  # frames a restart held, waiting for a second frame's chord


@dataclass(slots=True)
class _Applied:
    """A measurement the filter has fused, and its state afterwards (for re-runs)."""

    t: float
    kind: str  # CAMERA, IMU or WHEEL
    z: tuple
    state: FilterState


@dataclass(slots=True)
class PoseResult:
    event: Event
    estimate: Estimate | None = None  # None when the frame was rejected
    command: Input = (0.0, 0.0)  # the input used over the step
    command_stale: bool = False
    log: str | None = None  # a line for the node's log, where something happened
    log_level: str = "warn"  # "info", "warn" or "error" (divergence)
    stamp: float = math.nan  # time of the estimate: the measurement's, or now
    late: bool = False  # the frame was older than the newest measurement: inserted


@dataclass(slots=True)
class _Frame:
    """A camera frame that passed the checks, and what it asks of the filter."""

    t: float  # measurement time (stamp - camera latency)
    z: tuple[float, float, float]
    reinit: bool = False
    late: bool = False
    log: str | None = None


@dataclass
class CarEstimator:
    params: EstimatorParams
    config: PipelineConfig = field(default_factory=PipelineConfig)
    filter_factory: Callable[[EstimatorParams], Filter] = make_ekf

    def __post_init__(self) -> None:
        if jit.COMPILED:
            compiled.warm()  # or, where numba cannot compile them, the plain path from now
        self.ekf: Filter = self.filter_factory(self.params)
        self.integration = integration(self.params)
        self._substeps = self.integration.substeps
        self.counters = Counters()
        self._t_head: float | None = None  # time of the newest measurement applied
        self._t_cam: float | None = None  # measurement time of the newest camera frame
        self._t_accepted: float | None = None
        self._shed_partner = False  # _last_frame is a frame the node shed
        self._t_wheel = -math.inf
        self._history: list[_Applied] = []
        self._waiting = WaitingSamples()  # IMU/wheel samples ahead of the camera's frames
        self._dropped_unlogged = 0  # dropped waiting samples the next frame's log line reports
        self._t_drop_note = -math.inf  # the frame time of the last such line
        self._rerun_from = math.inf  # a late command acts from here: re-run before the next
        c = self.config
        self.commands = CommandBuffer(self.params.limits, c.actuation_delay_s,
                                      c.command_timeout_s)
        self._nis: collections.deque[float] = collections.deque(maxlen=self.config.nis_window)
        self._nis_sum, self._nis_count = 0.0, 0  # _nis's sum, and appends since it was summed
        self._reset_pending = False
        self._last_frame: _Frame | None = None  # the newest in-order frame: a restart's partner
        self._started = False  # a filter has run: a restart finds the car perhaps moving
        self._held = 0  # frames the pending restart has held
        self.last_estimate: Estimate | None = None
        self.last_stamp = math.nan
        self.last_nis = math.nan
        self.command_stale = False
        self.healthy = True
        self.horizon_bias = HorizonBias.configured(self.config.horizon_bias_tau_s)
        self.horizon_blend = HorizonBlend.configured(self.config.horizon_blend_tau_s)
        self._track_camera_noise()

    # -- inputs --------------------------------------------------------------------------------
    def on_command(self, t: float, duty: float, steering: float) -> bool:
        """Store a command; out-of-range values are clamped and counted, NaN is refused."""
        c = self.counters
        c.commands += 1
        accepted, clamped = self.commands.add(t, duty, steering)
        c.commands_rejected += not accepted
        c.commands_clamped += clamped
        if accepted and self._t_head is not None:
            acts = t + self.config.actuation_delay_s
            if acts < self._t_head:  # the filter has predicted past it with the one before
                c.commands_late += 1
                h = self._history
                if h and acts >= h[0].t:  # older: a clock apart, not a late message
                    self._rerun_from = min(self._rerun_from, acts)
        return accepted

    def command_at(self, t: float) -> tuple[Input, bool]:
        """The input acting at t, and whether it is stale (then neutral: D = 0, delta = 0)."""
        return self.commands.at(t)

    def input_segments(self, a: float, b: float) -> list[tuple[Input, float]]:
        """The input over (a, b] as (u, duration) pieces (commands.CommandBuffer.segments)."""
        return self.commands.segments(a, b)

    def on_shed_frame(self, t: float, z: Sequence[float] | None = None) -> None:
        """The node dropped a frame stamped t (pose z) because it arrived too late to be worth
        fusing (realtime.LagGate). Nothing is fused. A filter that fused nothing for longer
        than camera_timeout_s restarts at the next frame, whether the camera was silent or a
        starved node shed every frame: predicted blind that long, a real car's state is lost
        (docs/node.md). The newest shed frame is that restart's partner, so the restart takes
        its chord at once instead of holding the frame for the next."""
        if z is None:
            return
        zz = tuple(float(v) for v in z)
        if not _measured(t, zz):
            return
        tm = t - self.config.camera_latency_s
        if self._last_frame is None or tm > self._last_frame.t:
            self._last_frame, self._shed_partner = _Frame(tm, zz), True

    def request_reset(self) -> None:
        """Re-initialise from the next camera frame (the node's reset service)."""
        self._reset_pending = True

    def on_pose(self, t: float, z: np.ndarray, now: float | None = None) -> PoseResult:
        """A camera frame stamped t with z = [x, y, yaw]. It measured the car at
        t - camera_latency_s. `now` (the caller's clock) is where publish_time "now" predicts
        the output to."""
        self.counters.frames += 1
        frame = self._classify(t, z)
        if isinstance(frame, PoseResult):
            return frame
        if frame.reinit:
            self._reset_filter()
            if self.camera_noise is not None:
                self.camera_noise.clear()
        if self.camera_noise is not None:
            self.camera_noise.add(frame.t, frame.z)
        if self._waiting and self.ekf.initialized and not frame.reinit:
            self._release(frame.t, inclusive=False)  # the samples before it, in time order
        u, stale = self._input_for_frame(frame.t)
        est = self._fuse_frame(frame, u)
        if est is None:
            return self._hold(frame, u, stale, "warn")
        event = self._count(frame, est)
        diverged, log = self._diverged(est)
        level = "warn"
        if diverged:
            level = "error"
            self.counters.divergences += 1
            self.healthy = False
            est, event = self._restart(frame, u), Event.REINITIALISED
            if est is None:
                frame.log = log
                return self._hold(frame, u, stale, level)
        else:
            self.healthy = True
        if not frame.late:
            self._last_frame, self._shed_partner = frame, False
        if self._waiting:
            self._catch_up(frame.t, event)
        est, stamp = self._output(est, frame.t, now)
        if self.horizon_bias is not None or self.horizon_blend is not None:
            self._observe_horizon(event, frame, est, stamp)
        log = self._drop_note(log or frame.log, frame.t)
        return PoseResult(event, est, u, stale, log, level, stamp, frame.late)

    def _classify(self, t: float, z: np.ndarray) -> _Frame | PoseResult:
        """Refuse what cannot be fused (counted); decide whether the frame re-initialises
        (a time jump, a camera timeout, a requested reset) or is inserted late."""
        c = self.counters
        zx, zy, zpsi = map(float, z.tolist() if isinstance(z, np.ndarray) else z)
        if not _measured(t, (zx, zy, zpsi)):
            c.rejected_nonfinite += 1
            return PoseResult(Event.REJECTED_NONFINITE)
        frame = _Frame(t - self.config.camera_latency_s, (zx, zy, zpsi))
        tm, head = frame.t, self._t_head
        if head is None and self._held and self._last_frame is not None:
            head = self._last_frame.t  # a held frame: the next is checked against it
        if head is not None:
            if tm == self._t_cam or (tm < head and any(
                    e.kind == CAMERA and e.t == tm for e in self._history)):
                c.rejected_duplicate += 1
                return PoseResult(Event.REJECTED_DUPLICATE)
            if tm < head:
                if head - tm >= self.config.time_jump_back_s:
                    c.time_jumps += 1
                    frame.reinit = True
                    frame.log = (f"time jumped back by {head - tm:.3f} s (a restarted source?): "
                                 "filter reset")
                    self.commands.clear()
                elif not self._insertable(tm):
                    c.rejected_out_of_order += 1
                    return PoseResult(Event.REJECTED_OUT_OF_ORDER)
                else:
                    frame.late = True
            elif self.camera_age(tm) > self.config.camera_timeout_s + STAMP_EPS_S:
                c.camera_timeouts += 1
                frame.reinit = True
                shed = " (the node shed them, behind)" if self._shed_partner else ""
                frame.log = (f"no camera frame for {self.camera_age(tm):.3f} s{shed}: "
                             "re-initialised")
        if self._reset_pending:
            frame.reinit, frame.late, self._reset_pending = True, False, False
            c.resets += 1
            frame.log = frame.log or "reset requested: re-initialised from this frame"
        return frame

    def _input_for_frame(self, tm: float) -> tuple[Input, bool]:
        if tm - self._t_wheel > self.config.wheel_timeout_s:
            self.ekf.forget(WHEEL)
        u, stale = self.command_at(tm)
        if stale:
            self.counters.command_timeouts += 1
        self.command_stale = stale
        return u, stale

    def _fuse_frame(self, frame: _Frame, u: Input) -> Estimate:
        """Initialise from the frame, or fuse it at its time (late: inserted, and the estimate
        is the state at the frame's time, from the history)."""
        tm = frame.t
        if not self.ekf.initialized:
            est = self._initialise(frame, u)
        else:
            if frame.late:
                self.counters.late_inserted += 1
            update = self._apply(tm, CAMERA, frame.z)
            est = (self._estimate_at(tm, np.array(u), update) if frame.late
                   else self.ekf.estimate(np.array(u), update))
        self._t_cam = tm if self._t_cam is None or tm > self._t_cam else self._t_cam
        return est

    def _initialise(self, frame: _Frame, u: Input) -> Estimate | None:
        """Start the filter at the frame; None where a restart mid-run holds it instead."""
        rates = self._restart_rates(frame)
        if rates is None and self._started and self._held < MAX_HELD_FRAMES:
            return None
        frame.reinit = frame.reinit or self._held > 0  # the restart the held frames waited for
        self._started, self._held = True, 0
        self.ekf.initialize(np.array(frame.z), rates)
        self._t_head = frame.t
        self._record(frame.t, CAMERA, frame.z)
        return self.ekf.estimate(np.array(u), INITIALISED)

    def _hold(self, frame: _Frame, u: Input, stale: bool, level: str) -> PoseResult:
        """A restart mid-run with no recent frame (after a camera timeout, a jump back in time,
        or a divergence across a dropout): started at rest, a car at 3 m/s would be published
        as stopped. The frame is held as the next one's partner, and nothing is published;
        after MAX_HELD_FRAMES held frames without a usable chord the filter starts at rest."""
        self._held += 1
        self.counters.restarts_held += 1
        self._last_frame, self._shed_partner = frame, False
        self._t_accepted = frame.t  # the camera is alive: the next frame is no timeout
        log = self._drop_note(frame.log or "restart: waiting for a second frame", frame.t)
        return PoseResult(Event.HELD, None, u, stale, f"{log} (held for the next frame's chord)",
                          level, frame.t, False)

    def _restart_rates(self, frame: _Frame) -> Rates | None:
        """A restart's velocity prior: the chord from the frame before, where that came within
        TWO_POINT_MAX_FRAMES frames (a restart mid-run finds the car moving, and a prior at rest
        would publish a car at 3 m/s as stopped) and the chord is physically possible. None at
        the first frame (the filter starts at rest) and where no recent frame is at hand (after
        a camera timeout or a jump back in time a restart then holds the frame: `_hold`)."""
        prev, f = self._last_frame, self.params.filter
        if prev is None:
            return None
        dt = frame.t - prev.t
        if not 0.0 < dt <= TWO_POINT_MAX_FRAMES * f.ts_s:
            return None
        vx, vy, r = two_point_rates(np.array(prev.z), np.array(frame.z), dt, self.params.marker)
        return None if self._out_of_bounds(vx, vy, r) else (vx, vy, r)

    def _out_of_bounds(self, vx: float, vy: float, r: float) -> bool:
        """Beyond the physical sanity bounds (filter.max_speed_mps, max_yaw_rate_rad_s)."""
        f = self.params.filter
        return max(abs(vx), abs(vy)) > f.max_speed_mps or abs(r) > f.max_yaw_rate_rad_s

    def _count(self, frame: _Frame, est: Estimate) -> Event:
        c, tm = self.counters, frame.t
        event = Event.ESTIMATED
        if est.status is UpdateStatus.INITIALISED:
            event = Event.REINITIALISED if frame.reinit else Event.INITIALISED
            self._t_accepted = tm
        elif est.status in _FUSED:
            c.accepted += 1
            self._t_accepted = max(tm, self._t_accepted or tm)
        elif est.status is UpdateStatus.GATED or est.status is UpdateStatus.FAULT:
            c.gated += 1
            if est.status is UpdateStatus.FAULT:
                c.tracker_faults += 1
                frame.log = (f"camera yaw {est.innovation[2]:+.2f} rad off two frames running, "
                             "its position not: the tracker's fault, waited out up to "
                             f"{self.params.filter.gate_fault_max_consecutive} frames")
        elif est.status is UpdateStatus.REJECTED_NONFINITE:  # its innovation overflowed
            c.rejected_nonfinite += 1
        elif est.status is UpdateStatus.STEPPED:
            c.pose_steps += 1
            self._t_accepted = max(tm, self._t_accepted or tm)
            e = est.innovation
            frame.log = (f"camera pose stepped by {1e3 * math.hypot(e[0], e[1]):.1f} mm, "
                         f"{e[2]:.4f} rad and stayed: position moved to it, velocities kept")
        if math.isfinite(est.nis):
            self.last_nis = est.nis
            if est.status in _FUSED:  # gated outliers are not the filter's fault
                self._add_nis(est.nis)
        return event

    def _diverged(self, est: Estimate) -> tuple[bool, str | None]:
        """Divergence: a failed update, a non-finite output, a covariance no longer positive
        definite (checked every health_check_every frames), or a mean NIS too large."""
        if est.status is UpdateStatus.DIVERGED or not _finite(est):
            return True, "covariance not positive definite or state not finite: filter reset"
        f = self.params.filter
        if est.status is UpdateStatus.FORCED and est.nis >= STEP_FIRST_NIS * f.gate_chi2:
            return True, (f"camera refused {f.gate_max_consecutive} frames in a row and this one "
                          f"has NIS {est.nis:.0f}: the filter is off, not the camera: filter reset")
        vx, vy, r = float(est.x[1]), float(est.x[3]), float(est.x[5])
        if self._out_of_bounds(vx, vy, r):
            return True, (f"state out of physical bounds (vx {vx:.2f}, vy {vy:.2f} m/s, yaw rate "
                          f"{r:.2f} rad/s): filter reset")
        if self.counters.frames % self.config.health_check_every == 0 and not self.ekf.healthy():
            return True, "covariance not positive definite or state not finite: filter reset"
        if len(self._nis) == self._nis.maxlen:
            mean_nis = self._nis_sum / len(self._nis)
            if mean_nis > self.config.nis_reset_threshold:
                return True, f"mean NIS {mean_nis:.1f} over {len(self._nis)} frames: filter reset"
        return False, None

    def _add_nis(self, nis: float) -> None:
        """Append to the NIS window and keep its sum: the dropped value out, the new one in;
        once per window it is summed afresh, so rounding cannot build up."""
        w = self._nis
        full = len(w) == w.maxlen
        dropped = w[0] if full else 0.0
        w.append(nis)
        self._nis_count += 1
        if self._nis_count >= w.maxlen:
            self._nis_count, self._nis_sum = 0, sum(w)
        else:
            self._nis_sum += nis - dropped

    def _restart(self, frame: _Frame, u: Input) -> Estimate:
        """After a divergence: re-initialise from this frame."""
        self._reset_filter()
        est = self._initialise(frame, u)
        self._t_cam = frame.t
        return est

    def _output(self, est: Estimate, tm: float, now: float | None) -> tuple[Estimate, float]:
        stamp = tm
        if (self.config.publish_time == "now" and now is not None and now > stamp
                and math.isfinite(now) and now - stamp < self.config.camera_timeout_s):
            est, stamp = self.predict_to(now, est.status), now
        self.last_estimate, self.last_stamp = est, stamp
        return est, stamp

    def on_imu(self, t: float, gyro_z: float, accel_x: float, accel_y: float,
               ) -> UpdateStatus | None:
        """An IMU sample stamped t (gyro z [rad/s], specific force x, y [m/s^2], car frame)."""
        self.counters.imu_samples += 1
        return self._sensor(t, IMU, (gyro_z, accel_x, accel_y))

    def on_wheel(self, t: float, omega: float) -> UpdateStatus | None:
        """A rear wheel speed [rad/s] stamped t."""
        self.counters.wheel_samples += 1
        return self._sensor(t, WHEEL, (omega,))

    def _sensor(self, t: float, kind: str, z: tuple) -> UpdateStatus | None:
        """None: ignored (sensor off, or no camera frame yet); WAITING: held for the camera;
        else the update's status, with REJECTED_TOO_OLD for a sample older than the history."""
        if kind not in self.ekf.sensors or not self.ekf.initialized:
            self.counters.sensor_ignored += 1
            return None
        if not _measured(t, z):
            status = UpdateStatus.REJECTED_NONFINITE
        elif self._is_duplicate(t, kind):
            status = UpdateStatus.REJECTED_DUPLICATE
        elif self._t_cam is not None and t > self._t_cam + self.config.history_s:
            return self._wait(t, kind, z)
        else:
            return self._fuse_sensor(t, kind, z)
        self._tally(t, kind, status)
        return status

    def _is_duplicate(self, t: float, kind: str) -> bool:
        """The same sample twice (a duplicated message): fused already, or waiting."""
        for e in reversed(self._history):
            if e.t < t:
                break
            if e.t == t and e.kind == kind:
                return True
        return self._waiting.has(t, kind)

    def _fuse_sensor(self, t: float, kind: str, z: tuple) -> UpdateStatus:
        if t < self._t_head:
            if not self._insertable(t):
                self._tally(t, kind, UpdateStatus.REJECTED_TOO_OLD)
                return UpdateStatus.REJECTED_TOO_OLD
            self.counters.late_inserted += 1
        status = self._apply(t, kind, z).status
        if status is UpdateStatus.DIVERGED:
            self.request_reset()
        self._tally(t, kind, status)
        return status

    def _tally(self, t: float, kind: str, status: UpdateStatus) -> None:
        c = self.counters
        fused = status in _FUSED
        if kind == IMU:
            c.imu_fused += fused
            c.imu_rejected += not fused
        else:
            c.wheel_fused += fused
            c.wheel_rejected += not fused
            if fused:
                self._t_wheel = max(self._t_wheel, t)

    # -- sensors ahead of the camera (waiting.py) --------------------------------------------
    # Such samples wait, in time order, and go in as the frames catch up. They wait at most
    # camera_timeout_s: a camera silent for longer is restarted from on its return anyway.

    def _wait(self, t: float, kind: str, z: tuple) -> UpdateStatus:
        n = self._waiting.add(t, kind, z, self.config.camera_timeout_s)
        self.counters.sensor_waited += 1
        self._dropped(n)
        return UpdateStatus.WAITING

    def _dropped(self, n: int) -> None:
        self.counters.sensor_dropped += n
        self._dropped_unlogged += n

    def _drop_note(self, log: str | None, t: float) -> str | None:
        """The frame's log line, with the samples dropped since the last note; a note at most
        every DROP_NOTE_EVERY_S (an IMU clock far ahead drops samples at every frame)."""
        n = self._dropped_unlogged
        if not n or t - self._t_drop_note < DROP_NOTE_EVERY_S:
            return log
        self._dropped_unlogged, self._t_drop_note = 0, t
        note = (f"{n} IMU/wheel samples waited for the camera longer than camera_timeout_s "
                f"({self.config.camera_timeout_s:g} s): dropped")
        return note if log is None else f"{log}; {note}"

    def _release(self, upto: float, inclusive: bool = True) -> None:
        """Fuse the waiting samples stamped up to `upto` (before it, where not inclusive)."""
        for t, kind, z in self._waiting.take(upto, inclusive):
            self._fuse_sensor(t, kind, z)

    def _catch_up(self, tm: float, event: Event) -> None:
        """After the frame at tm: a restart drops what waited from before it (and anything
        from another clock), then the samples within history_s of the camera go in."""
        if event is Event.REINITIALISED or event is Event.INITIALISED:
            self._dropped(self._waiting.keep_within(tm, tm + self.config.camera_timeout_s))
        if self.ekf.initialized and self._t_cam is not None:
            self._release(self._t_cam + self.config.history_s)

    @property
    def camera_behind_s(self) -> float:
        """How far the newest waiting sample is ahead of the newest frame (0: none waits)."""
        newest = self._waiting.newest()
        return 0.0 if newest is None or self._t_cam is None else newest - self._t_cam

    # -- time order ----------------------------------------------------------------------------
    def _insertable(self, t: float) -> bool:
        """A late measurement at t can be inserted: within history_s of the newest, and after
        the oldest state kept."""
        h = self._history
        return (self.config.history_s > 0.0 and bool(h) and h[0].t <= t
                and self._t_head - t <= self.config.history_s)

    def _apply(self, t: float, kind: str, z: tuple) -> Update:
        """Fuse a measurement at t: in order, predict to t and update; late, go back to the
        state before t, fuse it there and re-run every later measurement."""
        if self._rerun_from < self._t_head:
            self._rerun_commands()
        if t >= self._t_head:
            out = self._advance(self._t_head, t, kind, z)
            self._t_head = t
            self._record(t, kind, z)
            return out
        t_anchor, redo = self._rewind(t)
        out = self._advance(t_anchor, t, kind, z)
        self._record(t, kind, z)
        self._redo(t, redo)
        return out

    def _rewind(self, t: float) -> tuple[float, list[_Applied]]:
        """Restore the newest kept state at or before t (the oldest, if none is); the entries
        after it come off the history, returned for _redo. Returns the state's time too."""
        h = self._history
        i = max(bisect.bisect_right([e.t for e in h], t) - 1, 0)
        anchor, redo = h[i], h[i + 1:]
        del h[i + 1:]
        self.ekf.set_state(anchor.state)
        return anchor.t, redo

    def _redo(self, t_prev: float, entries: list[_Applied]) -> None:
        for e in entries:
            self._advance(t_prev, e.t, e.kind, e.z)
            self._record(e.t, e.kind, e.z)
            t_prev = e.t

    def _rerun_commands(self) -> None:
        """Commands that came after the filter had predicted past their time (an MPC on a
        loaded PC): the history re-runs from the state before the earliest of them, once for
        any number of them (lazily, before the next measurement). Only commands within the
        history are re-run from: the work is then as long as the command was late, and a
        command clock that runs more than history_s behind costs none."""
        t0, self._rerun_from = self._rerun_from, math.inf
        h = self._history
        if len(h) < 2 or h[-1].t <= t0:  # nothing fused after it
            return
        self.counters.command_reruns += 1
        self._redo(*self._rewind(t0))

    def _advance(self, t0: float, t1: float, kind: str, z: tuple) -> Update:
        """Predict from t0 to t1 through the commands, then fuse z (eqs. 2.1-2.7)."""
        ekf = self.ekf
        segments = self.commands.segments(t0, t1) if t1 > t0 else []
        T = self.config.command_time_uncertainty_s
        changes = self.commands.changes(t0 - T, t1 + T) if T > 0.0 and segments else ()
        pending = segments  # the pieces left for the filter's own predict
        if changes:  # piece by piece, each with the noise of the input it may have been
            s = t0
            for uk, dt in segments:
                uu = np.asarray(uk, float)
                ekf.predict(uu, dt)
                alt = _other_input(changes, s, s + dt, T)
                if alt is not None:
                    ekf.add_input_noise(uu, np.asarray(alt, float), dt)
                s += dt
            pending = []
        if kind == CAMERA:
            if self.camera_noise is not None:  # R as the camera's noise up to t1 has it
                scale = self.camera_noise.scale_at(t1)
                if scale != self.camera_noise_scale:
                    ekf.scale_camera_noise(scale)
                    self.camera_noise_scale = scale
            return ekf.advance_pose(pending, np.asarray(z))
        u_now = segments[-1][0] if segments else self.command_at(t1)[0]
        return ekf.advance_sensor(pending, kind, z, u_now)

    def _record(self, t: float, kind: str, z: tuple) -> None:
        hist_s = self.config.history_s
        if hist_s <= 0.0:
            self.commands.prune(t)
            return
        h = self._history
        h.append(_Applied(t, kind, z, self.ekf.get_state()))
        limit = self._t_head - hist_s
        while len(h) >= 2 and h[1].t <= limit:  # keep one state at or before the limit
            h.pop(0)
        self.commands.prune(h[0].t)

    def _estimate_at(self, t: float, u: np.ndarray, update: Update) -> Estimate:
        """The estimate after the measurement at t (kept in the history), not the newest."""
        entry = next(e for e in reversed(self._history) if e.t == t)
        keep = self.ekf.get_state()
        self.ekf.set_state(entry.state)
        est = self.ekf.estimate(u, update)
        self.ekf.set_state(keep)
        return est

    def _track_camera_noise(self) -> None:
        """A tracker of the camera's noise where the params ask for one, and R as the file's
        (filters/adaptive_r.py)."""
        tracker = CameraNoiseTracker.configured(self.params.noise, self.params.filter.ts_s)
        self.camera_noise = (CameraNoiseTimeline(tracker, self.config.history_s)
                             if tracker is not None else None)
        self.camera_noise_scale = (1.0, 1.0, 1.0)  # the scale the filter's R has now

    def _reset_filter(self) -> None:
        self.ekf.reset()
        self._nis.clear()
        self._nis_sum, self._nis_count = 0.0, 0
        self._history.clear()
        self._t_head = self._t_cam = None
        self._t_wheel = -math.inf
        self._rerun_from = math.inf

    # -- outputs for the MPC -------------------------------------------------------------------
    def predict_to(self, t: float, status: UpdateStatus) -> Estimate:
        """The newest estimate predicted on to t with the commands known; the filter itself is
        left as it was (latency compensation)."""
        ekf = self.ekf
        keep = ekf.get_state()
        ekf.predict_segments(self.input_segments(self._t_head, t))
        est = ekf.estimate(np.array(self.command_at(t)[0]), Update(status))
        ekf.set_state(keep)
        return est

    def on_lost_frame(self, t: float) -> tuple[Estimate, float] | None:
        """A frame that never came (or was refused): the newest state predicted to its time (or
        to the newest measurement's, if that is later) becomes the output. None before the
        first estimate. Samples waiting for the camera up to t go in first: no frame will."""
        if self.last_estimate is None or not self.ekf.initialized:
            return None
        if self._waiting:
            self._release(t)
        stamp = max(t, self._t_head)
        est = self.predict_to(stamp, UpdateStatus.PREDICTED)
        self.last_estimate, self.last_stamp = est, stamp
        return est, stamp

    def horizon(self, steps: int) -> Horizon | None:
        """The last output predicted over `steps` steps of Ts with the latest command held
        (neutral if it is stale). With an actuation delay, the commands already sent act at
        their times first; with an actuator lag, the lag runs on through them. With
        horizon_bias_tau_s, the horizon's averaged one-step error is added to the
        disturbance it carries; with horizon_blend_tau_s, its poses are blended with constant
        turn rate's. None before the first estimate."""
        est = self.last_estimate
        if est is None or not self.ekf.initialized:
            return None
        d = self.ekf.disturbance()
        if self.horizon_bias is not None:
            d = self.horizon_bias.applied(d)
        h = self._predict_horizon(est.x, self.last_stamp, steps, self.params.filter.ts_s, d)
        return h if self.horizon_blend is None else self.horizon_blend.blend(h, est.x)

    def _predict_horizon(self, x0: np.ndarray, t0: float, steps: int, ts: float,
                         d: Disturbance) -> Horizon:
        u, stale = self.command_at(t0)
        plan = None
        if (self.config.actuation_delay_s > 0.0 or self.commands.lagged) and not stale:
            plan = self.commands.planned(t0, [t0 + (k + 0.5) * ts for k in range(steps)])
        return predict_horizon(self.ekf.model, x0, t0, u, steps, ts, self._substeps, d, plan)

    def _observe_horizon(self, event: Event, frame: _Frame, est: Estimate, stamp: float,
                         ) -> None:
        """HorizonBias's and HorizonBlend's input: each in-order estimate (a late frame's is
        not the newest); a restart starts their averages again."""
        bias, blend = self.horizon_bias, self.horizon_blend
        if event is not Event.ESTIMATED:
            for h in (bias, blend):
                if h is not None:
                    h.reset()
            return
        if frame.late:
            return
        if blend is not None:
            blend.observe(stamp, est.x, self.params.filter.ts_s)
        if bias is not None:
            bias.observe(stamp, est.x, self.ekf.disturbance(),
                         lambda x0, t0, dt, d: self._predict_horizon(x0, t0, 1, dt, d).x[1])

    # -- state ---------------------------------------------------------------------------------
    @property
    def newest_time(self) -> float | None:
        """Time of the newest measurement applied (None before the first)."""
        return self._t_head

    def camera_age(self, now: float) -> float:
        """Time since the newest frame the filter took (fused, stepped, or held for a restart)."""
        if self._t_accepted is None:
            return math.inf
        return now - self._t_accepted

    def update_params(self, params: EstimatorParams, config: PipelineConfig | None = None,
                      ) -> None:
        """New model, noise or pipeline parameters; the state and covariance carry over."""
        old = self.ekf.get_state()
        self.params = params
        if config is not None:
            self.config = config
            self._nis = collections.deque(self._nis, maxlen=config.nis_window)
            self._nis_sum, self._nis_count = sum(self._nis), 0
        c = self.config
        self.commands.configure(params.limits, c.actuation_delay_s, c.command_timeout_s)
        self.ekf = self.filter_factory(params)
        self.integration = integration(params)
        self._substeps = self.integration.substeps
        self._track_camera_noise()  # a new filter has the file's R: its noise is tracked afresh
        self._history.clear()  # states of the old filter: late data before now is refused
        # another model: its horizon's error is averaged afresh
        self.horizon_bias = HorizonBias.configured(c.horizon_bias_tau_s)
        self.horizon_blend = HorizonBlend.configured(c.horizon_blend_tau_s)
        if old.initialized and old.x.shape == self.ekf.get_state().x.shape:
            self.ekf.set_state(FilterState(old.x, old.P, True))
        else:  # a sensor switched on or off: the state changed shape
            self._reset_filter()


def _other_input(changes: list[tuple[float, Input, Input]], a: float, b: float, T: float,
                 ) -> Input | None:
    """The input that may have acted over (a, b] instead: where a change of command acts within
    T of it, the command on the change's other side (after it, for a piece before the change;
    before it, for a piece after)."""
    for tc, before, after in changes:
        if a < tc + T and b > tc - T:
            return after if b <= tc else before
    return None


def _finite(e: Estimate) -> bool:
    """Every number of x, P and the tyre forces finite (a sum is: NaN and Inf propagate through
    it), unless the filter checked it already."""
    if e.finite is not None:
        return e.finite
    return math.isfinite(finite_sum(e.x, e.P) + sum(e.tyres))
