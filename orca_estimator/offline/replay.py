"""Estimate a recorded bag again, offline, as estimator_node would (the same CarEstimator, the
same decoders, the same params file), without DDS.

The output bag holds every input message and the estimator's `state` (nav_msgs/Odometry) and
`tyres` (sensor_msgs/JointState) beside the pose topic (baseline: `baseline/state`,
`baseline/tyres`). Where the bag has a truth (`truth/state`, `truth/tyres`, as the simulator
writes), the accuracy against it is scored.

The inputs go to the estimators in batches, for a large bag in a worker process beside this
one (offline/estimation.py); the output bag is the same either way.
"""

from __future__ import annotations

import collections
import heapq
import itertools
import math
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msg_adapters import ESTIMATE_TYRE_NAMES, TYRE_NAMES, cdr, serialized
from msg_adapters.joints import REAR_WHEEL_JOINTS
from orca_estimator.bag import BagError, BagReader, BagWriter
from orca_estimator.bag.reader import BagMessage
from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.factory import make_ekf
from orca_estimator.offline import scoring
from orca_estimator.offline.estimation import (
    COMMAND,
    IMU,
    N_ROW,
    OUT_P,
    OUT_TYRES,
    OUT_X,
    POSE,
    WHEEL,
    BatchEstimator,
    CarOutputs,
    default_jobs,
    estimation,
)
from orca_estimator.offline.paths import writes_over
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
    # the rest of an estimator's tyres (ESTIMATE_TYRE_NAMES after TYRE_NAMES: slip ratios, Ffx)
    extras: list[tuple[float, ...]] = field(default_factory=list)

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


class _Outputs:
    """Writes the estimates into the output bag, each after the input copies the replay had read
    when it fed the frame (as a replay one message at a time would), and keeps the tracks."""

    def __init__(self, bag: BagWriter | None, prefix: str, names: Sequence[str],
                 summary: ReplaySummary, keep_tracks: bool, frame: str = "track",
                 child: str = "base_link") -> None:
        self.bag, self.summary, self.keep_tracks = bag, summary, keep_tracks
        self.frame, self.child = frame, child
        self.topics: dict[str, tuple[str, str]] = {}  # estimator -> its state, tyres topics
        for name in names:
            p = prefix if name == "ekf" else f"{prefix}{name}/"
            self.topics[name] = (f"{p}state", f"{p}tyres")
            if bag is not None:
                bag.add_topic(f"{p}state", "nav_msgs/msg/Odometry")
                bag.add_topic(f"{p}tyres", "sensor_msgs/msg/JointState")

    def write(self, batch: _Batch, outputs: dict[str, CarOutputs]) -> None:
        bag, writes = self.bag, []  # (row, car, state, tyres, log time, stamp)
        for c, (name, out) in enumerate(outputs.items()):
            rows = np.flatnonzero(out.estimated)
            values, stamps = out.values[rows], out.stamp_ns[rows].tolist()
            if self.keep_tracks:
                track = self.summary.tracks[name]
                track.t.extend(batch.rows[rows, 0].tolist())
                track.x.extend(values[:, OUT_X].copy())
                ty = values[:, OUT_TYRES]
                track.tyres.extend(map(tuple, ty[:, :len(TYRE_NAMES)].tolist()))
                track.extras.extend(map(tuple, ty[:, len(TYRE_NAMES):].tolist()))
            if bag is None:
                continue
            states = serialized.odometry_cdr_rows(values[:, OUT_X], values[:, OUT_P], stamps,
                                                  self.frame, self.child)
            tyres = serialized.tyres_cdr_rows(values[:, OUT_TYRES], stamps, self.child)
            writes.extend(zip(rows.tolist(), itertools.repeat(c), states, tyres,
                              (batch.log_ns[j] for j in rows.tolist()), stamps))
        if bag is None:
            return
        writes.sort(key=lambda w: (w[0], w[1]))  # by input, then car: one input's at a time
        topics = list(self.topics.values())
        copies, written = batch.copies, 0
        for j, c, state, tyres, log_ns, ns in writes:
            upto = batch.copies_before[j]
            self.copy_rest(copies[written:upto])
            written = max(written, upto)
            state_topic, tyres_topic = topics[c]
            bag.write(state_topic, state, log_ns, ns)
            bag.write(tyres_topic, tyres, log_ns, ns)
        self.copy_rest(copies[written:])

    def copy_rest(self, copies: Sequence[BagMessage]) -> None:
        """Copy input messages into the output bag, as they were read."""
        if self.bag is not None:
            for m in copies:
                self.bag.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)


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


@dataclass
class _Batch:
    """Inputs decoded for the estimators, and the messages read meanwhile (to copy out)."""

    kinds: np.ndarray  # int8 [n]: POSE, COMMAND, IMU, WHEEL
    rows: np.ndarray  # [n, N_ROW]
    log_ns: list[int]  # each input's log time
    copies_before: list[int]  # messages of `copies` read before each input was fed
    copies: list[BagMessage]


class _Decoder:
    """Decodes the inputs, as the node's subscriptions would, into batches for the estimators;
    counts them, and keeps the truth topics."""

    def __init__(self, topics: Topics, summary: ReplaySummary, keep_tracks: bool,
                 wheel_joint_names: Sequence[str]) -> None:
        self.summary, self.wheel_joint_names = summary, tuple(wheel_joint_names)
        self._decode = {topics.pose: self._pose, topics.command: self._command}
        if topics.imu:
            self._decode[topics.imu] = self._imu
        if topics.wheel:
            self._decode[topics.wheel] = self._wheel
        if keep_tracks:
            self._decode[topics.truth_state] = self._truth_state
            self._decode[topics.truth_tyres] = self._truth_tyres
        self.clear()

    def clear(self) -> None:
        self.kinds: list[int] = []
        self.rows: list[tuple[float, ...]] = []
        self.log_ns: list[int] = []
        self.copies_before: list[int] = []

    def feed(self, msg: BagMessage, copied: int) -> None:
        decode = self._decode.get(msg.topic)
        if decode is None:
            self.summary.other += 1
            return
        try:
            kind, row = decode(msg)
        except cdr.CdrError:
            self.summary.corrupt += 1
            return
        if kind is not None:
            self.kinds.append(kind)
            self.rows.append(row)
            self.log_ns.append(msg.log_time_ns)
            self.copies_before.append(copied)

    def batch(self, copies: list[BagMessage]) -> _Batch:
        b = _Batch(np.array(self.kinds, np.int8), np.array(self.rows, float).reshape(-1, N_ROW),
                   self.log_ns, self.copies_before, copies)
        self.clear()
        return b

    def _pose(self, msg: BagMessage):
        t, z = serialized.pose(msg.data, msg.log_time_ns * 1e-9)
        self.summary.frames += 1
        zx, zy, zpsi = z.tolist()
        return POSE, (t, zx, zy, zpsi, msg.log_time_ns * 1e-9)

    def _command(self, msg: BagMessage):
        t, duty, steering = serialized.command(msg.data, msg.log_time_ns * 1e-9)
        self.summary.commands += 1
        return COMMAND, (t, duty, steering, 0.0, 0.0)

    def _imu(self, msg: BagMessage):
        return IMU, (*serialized.imu(msg.data, msg.log_time_ns * 1e-9), 0.0)

    def _wheel(self, msg: BagMessage):
        t, omega = serialized.wheel(msg.data, self.wheel_joint_names, msg.log_time_ns * 1e-9)
        return WHEEL, (t, omega, 0.0, 0.0, 0.0)

    def _truth_state(self, msg: BagMessage):
        t, x = serialized.state(msg.data)
        self.summary.truth.t.append(t)
        self.summary.truth.x.append(x)
        return None, None

    def _truth_tyres(self, msg: BagMessage):
        self.summary.truth_tyres.append(serialized.tyres(msg.data))
        return None, None


BATCH = 128  # inputs a batch


def replay(bag_path: str | Path, params: EstimatorParams, pose_topic: str = "/camera/pose",
           command_topic: str = "/command", out: str | Path | None = None,
           estimators: tuple[str, ...] = ("ekf",), keep_tracks: bool | None = None,
           progress: bool = False, config: PipelineConfig | None = None,
           reorder_s: float = 1.0,
           wheel_joint_names: Sequence[str] = REAR_WHEEL_JOINTS,
           jobs: int | None = None) -> ReplaySummary:
    """Estimate a bag offline. reorder_s > 0: the inputs (poses, commands, IMU, wheel speeds)
    are fed in header-stamp order within that window of the log time, not in the order the
    recorder received them: a recorder that fell behind on one topic (seen on the rig: camera
    frames logged 0.7 s late) would otherwise make the replay drop what the live node fused.
    jobs 2: the estimators run in a worker process beside the reading, decoding and writing;
    1: all in this process; None: 2 where the bag is large enough and two cores are free to
    this process (offline.estimation). The estimates are the same either way."""
    reader = BagReader(bag_path)
    if out is not None and writes_over(out, [bag_path, *reader.files]):
        raise BagError(f"{out}: the output would overwrite the bag being replayed; "
                       "choose another --out")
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
    count = reader.message_count()
    jobs = default_jobs(count) if jobs is None else jobs
    summary = ReplaySummary(tracks={name: EstimateTrack() for name in cars})
    decoder = _Decoder(topics, summary, keep_tracks, wheel_joint_names)
    writer = BagWriter(out) if out is not None else None
    if writer is not None:
        qos = reader.qos_profiles()
        for topic, msgtype in available.items():
            writer.add_topic(topic, msgtype, qos_yaml=qos.get(topic))
    outputs = _Outputs(writer, prefix, estimators, summary, keep_tracks)
    t_wall = time.perf_counter()
    engine = estimation(BatchEstimator(cars), jobs)  # a worker forks before tqdm's thread
    span, read = _Span(), _Read(writer is not None)
    messages = read.messages(reader.messages(), span)
    if progress:
        messages = tqdm(messages, total=count, unit="msg", mininterval=0.25)
    in_flight: collections.deque[_Batch] = collections.deque()

    def submit() -> None:
        batch = decoder.batch(read.take())
        in_flight.append(batch)  # first: should the estimators fail, its inputs are copied
        engine.submit(batch.kinds, batch.rows)

    def write_oldest() -> None:
        out = engine.take()
        outputs.write(in_flight.popleft(), out)

    try:
        for msg in in_stamp_order(messages, topics.inputs, int(reorder_s * 1e9)):
            decoder.feed(msg, read.count)
            if len(decoder.kinds) >= BATCH:
                submit()
                while engine.full:
                    write_oldest()
        submit()
        while in_flight:
            write_oldest()
        summary.counters = engine.finish()
    finally:
        engine.close()
        if writer is not None:
            for batch in in_flight:  # a failure: the inputs are still copied out
                outputs.copy_rest(batch.copies)
            outputs.copy_rest(read.take())
            writer.close()
    summary.wall_s = time.perf_counter() - t_wall
    summary.bag_duration_s = span.duration_s
    summary.truncation = reader.report.warning()
    return summary


@dataclass
class _Span:
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) * 1e-9


class _Read:
    """The messages as read, counted into the span, and kept (with an output bag) to be copied
    out after the estimates of the inputs fed before them."""

    def __init__(self, keep: bool) -> None:
        self.keep = keep
        self.count = 0  # messages in `kept`
        self.kept: list[BagMessage] = []

    def messages(self, messages: Iterable[BagMessage], span: _Span) -> Iterator[BagMessage]:
        for msg in messages:
            if span.first_ns is None:
                span.first_ns = msg.log_time_ns
            span.last_ns = msg.log_time_ns
            if self.keep:
                self.kept.append(msg)
                self.count += 1
            yield msg

    def take(self) -> list[BagMessage]:
        """The messages kept since the last take."""
        kept, self.kept, self.count = self.kept, [], 0
        return kept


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
                t, vals = serialized.tyres(m.data, ESTIMATE_TYRE_NAMES)
                tyres[round(t, 6)] = vals
        except cdr.CdrError:
            continue
    n = len(TYRE_NAMES)
    got = [tyres.get(round(t, 6), (math.nan,) * len(ESTIMATE_TYRE_NAMES)) for t in track.t]
    track.tyres, track.extras = [v[:n] for v in got], [v[n:] for v in got]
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
