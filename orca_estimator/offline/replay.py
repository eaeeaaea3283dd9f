"""Estimate a recorded bag again, offline, as estimator_node would (the same CarEstimator, the
same decoders, the same params file), without DDS.

The output bag holds every input message and the estimator's `state` (nav_msgs/Odometry) and
`tyres` (sensor_msgs/JointState) beside the pose topic (baseline: `baseline/state`,
`baseline/tyres`). Where the bag has a truth (`truth/state`, `truth/tyres`, as the simulator
writes), the accuracy against it is scored.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msg_adapters import cdr, serialized
from msg_adapters.joints import REAR_WHEEL_JOINTS
from orca_estimator.bag import BagError, BagReader, BagWriter
from orca_estimator.bag.reader import BagMessage
from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.factory import make_ekf
from orca_estimator.offline import scoring
from orca_estimator.pipeline import CarEstimator, Counters, PipelineConfig

FILTERS = {"ekf": make_ekf, "baseline": AppendixAFilter}  # the thesis EKF (+ sensors, or IMM)
LABELS = {"ekf": "thesis EKF", "baseline": "Appendix A"}
WARMUP_S = 1.0  # the accuracy is scored after the first second of estimates


@dataclass
class EstimateTrack:
    """One estimator's outputs (or a bag's truth) as lists, for scoring and plots."""

    t: list[float] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    tyres: list[tuple[float, ...]] = field(default_factory=list)  # TYRE_NAMES order

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.array(self.t), np.array(self.x).reshape(-1, 6),
                np.array(self.tyres).reshape(-1, 5))


@dataclass
class ReplaySummary:
    frames: int = 0
    commands: int = 0
    other: int = 0
    corrupt: int = 0
    wall_s: float = 0.0
    bag_duration_s: float = 0.0
    counters: dict[str, Counters] = field(default_factory=dict)
    tracks: dict[str, EstimateTrack] = field(default_factory=dict)
    truth: EstimateTrack = field(default_factory=EstimateTrack)
    truth_tyres: list[tuple[float, tuple[float, ...]]] = field(default_factory=list)
    truncation: str | None = None

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def has_truth(self) -> bool:
        return bool(self.truth.t)


@dataclass(frozen=True)
class Topics:
    """The bag topics of one car: the inputs, and the truth beside the pose topic."""

    pose: str
    command: str
    imu: str | None  # None: not fused (the sensor is off in the parameters)
    wheel: str | None

    @property
    def prefix(self) -> str:
        return topic_prefix(self.pose)

    @property
    def truth_state(self) -> str:
        return f"{self.prefix}truth/state"

    @property
    def truth_tyres(self) -> str:
        return f"{self.prefix}truth/tyres"

    @property
    def inputs(self) -> set[str]:
        return {self.pose, self.command, self.imu, self.wheel} - {None}


def topic_prefix(pose_topic: str) -> str:
    """'/car1/camera/pose' -> '/car1/': outputs and truth sit beside the pose topic."""
    if pose_topic.endswith("camera/pose"):
        return pose_topic[: -len("camera/pose")]
    return pose_topic.rsplit("/", 1)[0] + "/" if "/" in pose_topic else ""


def check_topics(available: dict[str, str], pose_topic: str, command_topic: str) -> None:
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(available.items())) or "none"
    for topic, allowed in ((pose_topic, serialized.POSE_TYPES),
                           (command_topic, serialized.COMMAND_TYPES)):
        if topic not in available:
            raise BagError(f"topic {topic} is not in the bag; it has: {listing}")
        if available[topic] not in allowed:
            raise BagError(f"topic {topic} has type {available[topic]}; expected "
                           f"{' or '.join(allowed)}")


class _Output:
    """Writes one estimator's estimates into the output bag."""

    __slots__ = ("bag", "child", "frame", "state_topic", "tyres_topic")

    def __init__(self, bag: BagWriter | None, prefix: str, frame: str = "track",
                 child: str = "base_link") -> None:
        self.bag = bag
        self.state_topic, self.tyres_topic = f"{prefix}state", f"{prefix}tyres"
        self.frame, self.child = frame, child
        if bag is not None:
            bag.add_topic(self.state_topic, "nav_msgs/msg/Odometry")
            bag.add_topic(self.tyres_topic, "sensor_msgs/msg/JointState")

    def write(self, est, stamp_ns: int, log_ns: int) -> None:
        if self.bag is None:
            return
        self.bag.write(self.state_topic, serialized.odometry_cdr(est, stamp_ns, self.frame,
                                                                 self.child), log_ns, stamp_ns)
        self.bag.write(self.tyres_topic, serialized.tyres_cdr(est, stamp_ns, self.child), log_ns,
                       stamp_ns)


def in_stamp_order(messages: Iterable[BagMessage], topics: set[str], window_ns: int,
                   ) -> Iterator[BagMessage]:
    """The messages of `topics` by header stamp (log time where the stamp is zero or
    unreadable), each held until the log time is window_ns past it; others as they come."""
    heap: list = []
    seq = 0
    for msg in messages:
        if window_ns <= 0 or msg.topic not in topics:
            yield msg
            continue
        try:
            key = cdr.stamp_ns(msg.data) or msg.log_time_ns
        except cdr.CdrError:
            key = msg.log_time_ns
        heapq.heappush(heap, (key, seq, msg))
        seq += 1
        limit = msg.log_time_ns - window_ns
        while heap and heap[0][0] <= limit:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


class _Session:
    """Feeds one bag's messages to the estimators, as the node's subscriptions would."""

    def __init__(self, topics: Topics, cars: dict[str, CarEstimator],
                 outputs: dict[str, _Output], keep_tracks: bool,
                 wheel_joint_names: Sequence[str]) -> None:
        self.topics, self.cars, self.outputs = topics, cars, outputs
        self.keep_tracks = keep_tracks
        self.wheel_joint_names = tuple(wheel_joint_names)
        self.summary = ReplaySummary(tracks={name: EstimateTrack() for name in cars})
        self._dispatch = {topics.pose: self._pose, topics.command: self._command}
        if topics.imu:
            self._dispatch[topics.imu] = self._imu
        if topics.wheel:
            self._dispatch[topics.wheel] = self._wheel
        if keep_tracks:
            self._dispatch[topics.truth_state] = self._truth_state
            self._dispatch[topics.truth_tyres] = self._truth_tyres

    def feed(self, msg: BagMessage) -> None:
        handler = self._dispatch.get(msg.topic)
        if handler is None:
            self.summary.other += 1
            return
        try:
            handler(msg)
        except cdr.CdrError:
            self.summary.corrupt += 1

    def _pose(self, msg: BagMessage) -> None:
        t, z = serialized.pose(msg.data)
        self.summary.frames += 1
        stamp_ns = int(round(t * 1e9))
        for name, car in self.cars.items():
            res = car.on_pose(t, z, now=msg.log_time_ns * 1e-9)
            if res.estimate is None:
                continue
            out_ns = stamp_ns if res.stamp == t else int(round(res.stamp * 1e9))
            self.outputs[name].write(res.estimate, out_ns, msg.log_time_ns)
            if self.keep_tracks:
                track, tf = self.summary.tracks[name], res.estimate.tyres
                track.t.append(t)
                track.x.append(res.estimate.x)
                track.tyres.append((tf.slip_angle_front, tf.slip_angle_rear, tf.Ffy, tf.Fry,
                                    tf.Frx))

    def _command(self, msg: BagMessage) -> None:
        t, duty, steering = serialized.command(msg.data, msg.log_time_ns * 1e-9)
        self.summary.commands += 1
        for car in self.cars.values():
            car.on_command(t, duty, steering)

    def _imu(self, msg: BagMessage) -> None:
        sample = serialized.imu(msg.data)
        for car in self.cars.values():
            car.on_imu(*sample)

    def _wheel(self, msg: BagMessage) -> None:
        t, omega = serialized.wheel(msg.data, self.wheel_joint_names)
        for car in self.cars.values():
            car.on_wheel(t, omega)

    def _truth_state(self, msg: BagMessage) -> None:
        t, x = serialized.state(msg.data)
        self.summary.truth.t.append(t)
        self.summary.truth.x.append(x)

    def _truth_tyres(self, msg: BagMessage) -> None:
        self.summary.truth_tyres.append(serialized.tyres(msg.data))


def replay(bag_path: str | Path, params: EstimatorParams, pose_topic: str = "/camera/pose",
           command_topic: str = "/command", out: str | Path | None = None,
           estimators: tuple[str, ...] = ("ekf",), keep_tracks: bool | None = None,
           progress: bool = False, config: PipelineConfig | None = None,
           reorder_s: float = 1.0,
           wheel_joint_names: Sequence[str] = REAR_WHEEL_JOINTS) -> ReplaySummary:
    """Estimate a bag offline. reorder_s > 0: the inputs (poses, commands, IMU, wheel speeds)
    are fed in header-stamp order within that window of the log time, not in the order the
    recorder received them: a recorder that fell behind on one topic (seen on the rig: camera
    frames logged 0.7 s late) would otherwise make the replay drop what the live node fused."""
    reader = BagReader(bag_path)
    available = reader.topics()
    check_topics(available, pose_topic, command_topic)
    prefix = topic_prefix(pose_topic)
    topics = Topics(pose_topic, command_topic,
                    f"{prefix}imu/data_raw" if params.sensors.imu_enabled else None,
                    f"{prefix}wheel_speeds" if params.sensors.wheel_enabled else None)
    if keep_tracks is None:
        keep_tracks = topics.truth_state in available
    config = config or PipelineConfig()
    cars = {name: CarEstimator(params, config, FILTERS[name]) for name in estimators}
    writer = BagWriter(out) if out is not None else None
    if writer is not None:
        qos = reader.qos_profiles()
        for topic, msgtype in available.items():
            writer.add_topic(topic, msgtype, qos_yaml=qos.get(topic))
    outputs = {name: _Output(writer, prefix if name == "ekf" else f"{prefix}{name}/")
               for name in estimators}
    session = _Session(topics, cars, outputs, keep_tracks, wheel_joint_names)
    t_wall = time.perf_counter()
    span = _Span()
    messages = _copied(reader.messages(), writer, span)
    if progress:
        messages = tqdm(messages, total=reader.message_count(), unit="msg", mininterval=0.25)
    try:
        for msg in in_stamp_order(messages, topics.inputs, int(reorder_s * 1e9)):
            session.feed(msg)
    finally:
        if writer is not None:
            writer.close()
    s = session.summary
    s.wall_s = time.perf_counter() - t_wall
    s.bag_duration_s = span.duration_s
    s.counters = {name: car.counters for name, car in cars.items()}
    s.truncation = reader.report.warning()
    return s


@dataclass
class _Span:
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) * 1e-9


def _copied(messages: Iterable[BagMessage], writer: BagWriter | None,
            span: _Span) -> Iterator[BagMessage]:
    """The messages as read, each copied into the output bag and counted into the span."""
    for msg in messages:
        if span.first_ns is None:
            span.first_ns = msg.log_time_ns
        span.last_ns = msg.log_time_ns
        if writer is not None:
            writer.write(msg.topic, msg.data, msg.log_time_ns, msg.publish_time_ns)
        yield msg


def recorded_track(bag: str | Path, state_topic: str, tyres_topic: str) -> EstimateTrack:
    """An estimator's outputs as they were recorded (the live node's `state` and `tyres`)."""
    track, tyres = EstimateTrack(), {}
    for m in BagReader(bag).messages({state_topic, tyres_topic}):
        try:
            if m.topic == state_topic:
                t, x = serialized.state(m.data)
                track.t.append(t)
                track.x.append(x)
            else:
                t, vals = serialized.tyres(m.data)
                tyres[round(t, 6)] = vals
        except cdr.CdrError:
            continue
    track.tyres = [tyres.get(round(t, 6), (math.nan,) * 5) for t in track.t]
    return track


def truth_arrays(summary: ReplaySummary) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bag's truth: stamps, states and tyres (NaN where no tyres message has the stamp)."""
    t, x, _ = summary.truth.arrays()
    tyres = np.full((len(t), 5), np.nan)
    if summary.truth_tyres:
        t_ty = np.array([r[0] for r in summary.truth_tyres])
        vals = np.array([r[1] for r in summary.truth_tyres])
        j, ok = scoring.match_stamps(t, t_ty)
        tyres[ok] = vals[j[ok]]
    return t, x, tyres


def accuracy(summary: ReplaySummary) -> dict[str, dict[str, float]]:
    """RMSE of each estimator against the bag's truth, matched by stamp, after WARMUP_S."""
    if not summary.has_truth:
        return {}
    t_ref, x_ref, tyres_ref = truth_arrays(summary)
    out = {}
    for name, track in summary.tracks.items():
        if not track.t:
            continue
        t, x, tyres = track.arrays()
        j, matched = scoring.match_stamps(t, t_ref)
        keep = matched & (t >= t[0] + WARMUP_S)
        err = scoring.state_errors(x[keep], x_ref[j[keep]])
        r = scoring.rmse_table(err, tyres[keep], tyres_ref[j[keep]], x_ref[j[keep], 1])
        out[name] = {"vx": r["rmse_vx"], "vy": r["rmse_vy"], "yaw_rate": r["rmse_yaw_rate"],
                     "pos": r["rmse_pos"], "slip_front_deg": r["rmse_slip_front_deg"],
                     "slip_rear_deg": r["rmse_slip_rear_deg"], "Fry": r["rmse_Fry"]}
    return out
