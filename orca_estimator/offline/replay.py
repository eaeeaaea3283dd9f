"""`orca_replay`: estimate a recorded bag again, offline, frame by frame in recorded order,
exactly as estimator_node would (the same CarEstimator), without DDS.

    orca_replay BAG [--pose-topic /camera/pose] [--command-topic /command]
                [--params config/dnano.yaml] [--out out/replayed.mcap] [--csv out/est.csv]
                [--estimator ekf|baseline|both] [--plots out/plots]

BAG is a bare .mcap or a rosbag2 bag folder. The output bag holds every input message and the
estimator's `state` (nav_msgs/Odometry) and `tyres` (sensor_msgs/JointState) beside the pose
topic (baseline: `baseline/state`, `baseline/tyres`). Where the bag has the simulator's truth
(`truth/state`, `truth/tyres`), the accuracy against it is printed.
"""

from __future__ import annotations

import argparse
import csv
import heapq
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msg_adapters import ESTIMATE_TYRE_NAMES, TYRE_NAMES, cdr
from msg_adapters.geometry import ros_covariances, xyzw_from_yaw, yaw_from_xyzw
from orca_estimator.bag import BagError, BagReader, BagWriter
from orca_estimator.core.params import EstimatorParams, default_params_path, load_params
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.pipeline import CarEstimator, Counters, PipelineConfig

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")
COMMAND_TYPES = ("sensor_msgs/msg/JointState",)
FILTERS = {"ekf": FusionEKF, "baseline": AppendixAFilter}  # FusionEKF: ThesisEKF + sensors


@dataclass
class Track:
    """One estimator's outputs as arrays, for scoring and plots."""

    t: list[float] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    tyres: list[tuple[float, ...]] = field(default_factory=list)


@dataclass
class ReplaySummary:
    frames: int = 0
    commands: int = 0
    other: int = 0
    corrupt: int = 0
    wall_s: float = 0.0
    bag_duration_s: float = 0.0
    counters: dict[str, Counters] = field(default_factory=dict)
    tracks: dict[str, Track] = field(default_factory=dict)
    truth: Track = field(default_factory=Track)
    truncation: str | None = None

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else math.nan


def topic_prefix(pose_topic: str) -> str:
    """'/car1/camera/pose' -> '/car1/': outputs and truth sit beside the pose topic."""
    if pose_topic.endswith("camera/pose"):
        return pose_topic[: -len("camera/pose")]
    return pose_topic.rsplit("/", 1)[0] + "/" if "/" in pose_topic else ""


def check_topics(available: dict[str, str], pose_topic: str, command_topic: str) -> None:
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(available.items())) or "none"
    for topic, allowed in ((pose_topic, POSE_TYPES), (command_topic, COMMAND_TYPES)):
        if topic not in available:
            raise BagError(f"topic {topic} is not in the bag; it has: {listing}")
        if available[topic] not in allowed:
            raise BagError(f"topic {topic} has type {available[topic]}; expected "
                           f"{' or '.join(allowed)}")


class _Output:
    """Encodes one estimator's estimates into the output bag (CDR by hand: fast)."""

    __slots__ = ("_p_idx", "_t_idx", "bag", "child", "frame", "state_topic", "tyres_topic")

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
        x = est.x.tolist()
        pose_cov, twist_cov = ros_covariances(est.P)
        data = cdr.encode_odometry(
            stamp_ns, self.frame, self.child, (x[0], x[2], 0.0, *xyzw_from_yaw(est.yaw)),
            pose_cov, (x[1], x[3], 0.0, 0.0, 0.0, x[5]), twist_cov)
        self.bag.write(self.state_topic, data, log_ns, stamp_ns)
        t = est.tyres
        data = cdr.encode_joint_state(stamp_ns, self.child, ESTIMATE_TYRE_NAMES,
                                      (t.slip_angle_front, t.slip_angle_rear, t.Ffy, t.Fry,
                                       t.Frx, est.slip_ratio_rear, est.slip_ratio_rear_wheel))
        self.bag.write(self.tyres_topic, data, log_ns, stamp_ns)


def in_stamp_order(messages, topics: set[str], window_ns: int, on_read=None):
    """The messages of `topics` by header stamp (log time where the stamp is zero or
    unreadable), each held until the log time is window_ns past it; others as they come."""
    heap: list = []
    seq = 0
    for msg in messages:
        if on_read is not None:
            on_read(msg)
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


def replay(bag_path: str | Path, params: EstimatorParams, pose_topic: str = "/camera/pose",
           command_topic: str = "/command", out: str | Path | None = None,
           estimators: tuple[str, ...] = ("ekf",), keep_tracks: bool | None = None,
           progress: bool = False, config: PipelineConfig | None = None,
           reorder_s: float = 1.0) -> ReplaySummary:
    """Estimate a bag offline. reorder_s > 0: the inputs (poses, commands, IMU, wheel speeds)
    are fed in header-stamp order within that window of the log time, not in the order the
    recorder received them: a recorder that fell behind on one topic (seen on the rig: camera
    frames logged 0.7 s late) would otherwise make the replay drop what the live node fused."""
    reader = BagReader(bag_path)
    available = reader.topics()
    check_topics(available, pose_topic, command_topic)
    prefix = topic_prefix(pose_topic)
    truth_state, truth_tyres = f"{prefix}truth/state", f"{prefix}truth/tyres"
    # the on-car sensors, where the parameters enable them and the bag has them (issue 7)
    imu_topic = f"{prefix}imu/data_raw" if params.sensors.imu_enabled else None
    wheel_topic = f"{prefix}wheel_speeds" if params.sensors.wheel_enabled else None
    if keep_tracks is None:
        keep_tracks = truth_state in available
    writer = BagWriter(out) if out is not None else None
    if writer is not None:
        for topic, msgtype in available.items():
            writer.add_topic(topic, msgtype)
    config = config or PipelineConfig()
    cars = {name: CarEstimator(params, config, FILTERS[name]) for name in estimators}
    outputs = {name: _Output(writer, prefix if name == "ekf" else f"{prefix}{name}/")
               for name in estimators}
    summary = ReplaySummary(tracks={name: Track() for name in estimators})
    total = reader.message_count() if progress else None
    t_wall = time.perf_counter()
    t_shown = t_wall
    first_ns = last_ns = None
    n = 0
    def on_read(msg) -> None:
        nonlocal n, first_ns, last_ns
        n += 1
        if first_ns is None:
            first_ns = msg.log_time_ns
        last_ns = msg.log_time_ns
        if writer is not None:
            writer.write(msg.topic, msg.data, msg.log_time_ns, msg.publish_time_ns)

    inputs = {pose_topic, command_topic, imu_topic, wheel_topic} - {None}
    try:
        for msg in in_stamp_order(reader.messages(), inputs, int(reorder_s * 1e9), on_read):
            topic = msg.topic
            if topic == pose_topic:
                try:
                    stamp, p = cdr.decode_pose_stamped(msg.data)
                except cdr.CdrError:
                    summary.corrupt += 1
                    continue
                summary.frames += 1
                t = stamp * 1e-9
                z = np.array((p[0], p[1], yaw_from_xyzw(p[3], p[4], p[5], p[6])))
                for name, car in cars.items():
                    res = car.on_pose(t, z, now=msg.log_time_ns * 1e-9)
                    if res.estimate is not None:
                        out_ns = stamp if res.stamp == t else int(round(res.stamp * 1e9))
                        outputs[name].write(res.estimate, out_ns, msg.log_time_ns)
                        if keep_tracks:
                            tr = summary.tracks[name]
                            tf = res.estimate.tyres
                            tr.t.append(t)
                            tr.x.append(res.estimate.x)
                            tr.tyres.append((tf.slip_angle_front, tf.slip_angle_rear, tf.Ffy,
                                             tf.Fry, tf.Frx))
            elif topic == command_topic:
                try:
                    stamp, names, position = cdr.decode_joint_state(msg.data)
                except cdr.CdrError:
                    summary.corrupt += 1
                    continue
                summary.commands += 1
                vals = dict(zip(names, position))
                duty, steer = vals.get("throttle", math.nan), vals.get("steering", math.nan)
                t = stamp * 1e-9 if stamp else msg.log_time_ns * 1e-9
                for car in cars.values():
                    car.on_command(t, duty, steer)
            elif topic == imu_topic:
                try:
                    stamp, gyro, accel = cdr.decode_imu(msg.data)
                except cdr.CdrError:
                    summary.corrupt += 1
                    continue
                for car in cars.values():
                    car.on_imu(stamp * 1e-9, gyro[2], accel[0], accel[1])
            elif topic == wheel_topic:
                try:
                    stamp, _, velocity = cdr.decode_joint_state_velocity(msg.data)
                except cdr.CdrError:
                    summary.corrupt += 1
                    continue
                vals = [v for v in velocity if math.isfinite(v)]
                omega = sum(vals) / len(vals) if vals else math.nan
                for car in cars.values():
                    car.on_wheel(stamp * 1e-9, omega)
            elif keep_tracks and topic in (truth_state, truth_tyres):
                _truth(summary.truth, topic == truth_state, msg.data)
            else:
                summary.other += 1
            if progress and n % 2000 == 0:
                now = time.perf_counter()
                if now - t_shown > 0.25:
                    t_shown = now
                    _progress(n, total, summary.frames, now - t_wall)
    finally:
        if writer is not None:
            writer.close()
    summary.wall_s = time.perf_counter() - t_wall
    if progress:
        _progress(n, total or n, summary.frames, summary.wall_s)
        print(file=sys.stderr)
    summary.bag_duration_s = ((last_ns - first_ns) * 1e-9) if first_ns is not None else 0.0
    summary.counters = {name: car.counters for name, car in cars.items()}
    summary.truncation = reader.report.warning()
    return summary


def _truth(track: Track, is_state: bool, data: bytes) -> None:
    try:
        if is_state:
            stamp, p, tw = cdr.decode_odometry(data)
            track.t.append(stamp * 1e-9)
            yaw = yaw_from_xyzw(p[3], p[4], p[5], p[6])
            track.x.append(np.array((p[0], tw[0], p[1], tw[1], yaw, tw[5])))
        else:
            stamp, names, position = cdr.decode_joint_state(data)
            vals = dict(zip(names, position))
            track.tyres.append((stamp * 1e-9, *(vals.get(k, math.nan) for k in TYRE_NAMES)))
    except cdr.CdrError:
        pass


def recorded_track(bag: str | Path, state_topic: str, tyres_topic: str) -> Track:
    """An estimator's outputs as they were recorded (the live node's `state` and `tyres`)."""
    tr, tyres = Track(), Track()
    for m in BagReader(bag).messages({state_topic, tyres_topic}):
        _truth(tr if m.topic == state_topic else tyres, m.topic == state_topic, m.data)
    stamps = {round(r[0], 6): r[1:] for r in tyres.tyres}
    tr.tyres = [stamps.get(round(t, 6), (math.nan,) * 5) for t in tr.t]
    return tr


def _progress(n: int, total: int | None, frames: int, wall: float) -> None:
    rate = frames / wall if wall > 0 else 0.0
    if total:
        done = min(1.0, n / total)
        bar = "#" * int(30 * done) + "." * (30 - int(30 * done))
        print(f"\r[{bar}] {100 * done:5.1f} %  {frames} frames  {rate:8.0f} frames/s",
              end="", file=sys.stderr)
    else:
        print(f"\r{n} messages  {frames} frames  {rate:8.0f} frames/s", end="", file=sys.stderr)


def accuracy(summary: ReplaySummary) -> dict[str, dict[str, float]]:
    """RMSE against the bag's truth topics, matched by stamp."""
    truth = summary.truth
    if not truth.t:
        return {}
    t_truth = np.array(truth.t)
    xt = np.array(truth.x)
    tt = None
    if truth.tyres:  # matched to the state truth by stamp (either may have lost messages)
        ty = np.array(truth.tyres)
        j = np.clip(np.searchsorted(ty[:, 0], t_truth - 1e-6), 0, len(ty) - 1)
        tt = np.where((np.abs(ty[j, 0] - t_truth) < 1e-6)[:, None], ty[j, 1:], np.nan)
    out = {}
    for name, tr in summary.tracks.items():
        if not tr.t:
            continue
        t = np.array(tr.t)
        j = np.clip(np.searchsorted(t_truth, t - 1e-6), 0, len(t_truth) - 1)
        keep = (np.abs(t_truth[j] - t) < 1e-6) & (t >= t[0] + 1.0)
        x = np.array(tr.x)[keep]
        ref = xt[j[keep]]
        err = x - ref
        err[:, 4] = (err[:, 4] + np.pi) % (2 * np.pi) - np.pi
        row = {"vx": _rmse(err[:, 1]), "vy": _rmse(err[:, 3]), "yaw_rate": _rmse(err[:, 5]),
               "pos": _rmse(np.hypot(err[:, 0], err[:, 2]))}
        if tt is not None:
            est_t = np.array(tr.tyres)[keep]
            moving = np.abs(ref[:, 1]) >= 0.3
            ref_t = tt[j[keep]]
            ok = moving & np.isfinite(ref_t[:, 1])
            row["slip_front_deg"] = math.degrees(_rmse((est_t[:, 0] - ref_t[:, 0])[ok]))
            row["slip_rear_deg"] = math.degrees(_rmse((est_t[:, 1] - ref_t[:, 1])[ok]))
            row["Fry"] = _rmse((est_t[:, 3] - ref_t[:, 3])[np.isfinite(ref_t[:, 3])])
        out[name] = row
    return out


def _rmse(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else math.nan


def write_csv(summary: ReplaySummary, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["estimator", "t_s", "Px_m", "vx_mps", "Py_m", "vy_mps", "psi_rad",
                    "psi_dot_rad_s", *TYRE_NAMES])
        for name, tr in summary.tracks.items():
            for t, x, ty in zip(tr.t, tr.x, tr.tyres):
                w.writerow([name, f"{t:.9f}", *(f"{v:.9g}" for v in x),
                            *(f"{v:.9g}" for v in ty)])


def plots(summary: ReplaySummary, out_dir: str | Path) -> list[Path]:
    """Chapter 5 figures from the replayed tracks (and the bag's truth where present)."""
    from orca_estimator.eval.evaluation import EstimateLog
    from orca_estimator.offline import plots as figs
    from orca_estimator.sim.simulator import SimRun

    logs = {}
    for name, tr in summary.tracks.items():
        if tr.t:
            logs[{"ekf": "thesis EKF", "baseline": "Appendix A"}.get(name, name)] = EstimateLog(
                np.array(tr.t), np.array(tr.x), np.zeros((len(tr.t), 6, 6)),
                np.array(tr.tyres), [], np.zeros(len(tr.t)))
    truth = summary.truth
    if truth.t and len(truth.tyres) == len(truth.t):
        tt = np.array(truth.tyres)[:, 1:]
        ref = SimRun(t=np.array(truth.t), x=np.array(truth.x), u_applied=np.zeros((0, 2)),
                     slip_angle_front=tt[:, 0], slip_angle_rear=tt[:, 1], Ffy=tt[:, 2],
                     Fry=tt[:, 3], Frx=tt[:, 4], accel=np.zeros((0, 2)), cmd_t=np.zeros(0),
                     cmd_u=np.zeros((0, 2)), cam_t=np.zeros(0), cam_arrival=np.zeros(0),
                     cam_z=np.zeros((0, 3)), cam_valid=np.zeros(0, bool),
                     cam_outlier=np.zeros(0, bool))
    else:  # no truth: the first estimator's own track stands in as the reference line
        first = next(iter(logs.values()))
        ref = SimRun(t=first.t, x=first.x, u_applied=np.zeros((0, 2)),
                     slip_angle_front=first.tyres[:, 0], slip_angle_rear=first.tyres[:, 1],
                     Ffy=first.tyres[:, 2], Fry=first.tyres[:, 3], Frx=first.tyres[:, 4],
                     accel=np.zeros((0, 2)), cmd_t=np.zeros(0), cmd_u=np.zeros((0, 2)),
                     cam_t=np.zeros(0), cam_arrival=np.zeros(0), cam_z=np.zeros((0, 3)),
                     cam_valid=np.zeros(0, bool), cam_outlier=np.zeros(0, bool))
    ref.dt = float(np.median(np.diff(ref.t))) if len(ref.t) > 1 else 0.01
    from orca_estimator.track import Track as OrcaTrack

    out = Path(out_dir)
    return [
        figs.save(figs.fig_path(ref, logs, OrcaTrack.orca()), out / "fig5_1_path.png"),
        figs.save(figs.fig_speeds(ref, logs), out / "fig5_2_speeds.png"),
        figs.save(figs.fig_slip(ref, logs), out / "fig5_3_slip.png"),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="a .mcap file or a rosbag2 bag folder")
    ap.add_argument("--pose-topic", default="/camera/pose")
    ap.add_argument("--command-topic", default="/command")
    ap.add_argument("--params", default=None, help="params YAML (default config/dnano.yaml)")
    ap.add_argument("--out", default=None, help="output .mcap (or bag folder) with estimates")
    ap.add_argument("--csv", default=None, help="also write the estimates as CSV")
    ap.add_argument("--estimator", choices=("ekf", "baseline", "both"), default="ekf")
    ap.add_argument("--plots", default=None, help="folder for the chapter 5 figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--actuation-delay", type=float, default=0.0,
                    help="as the node's actuation_delay_s [s]")
    ap.add_argument("--reorder", type=float, default=1.0,
                    help="feed inputs in stamp order within this window [s]; 0: as recorded")
    args = ap.parse_args(argv)
    try:
        params = load_params(args.params or default_params_path())
        names = ("ekf", "baseline") if args.estimator == "both" else (args.estimator,)
        s = replay(args.bag, params, args.pose_topic, args.command_topic, args.out, names,
                   keep_tracks=True if (args.csv or args.plots) else None,
                   progress=not args.quiet,
                   config=PipelineConfig(actuation_delay_s=args.actuation_delay),
                   reorder_s=args.reorder)
    except BagError as exc:
        print(f"orca_replay: {exc}", file=sys.stderr)
        return 2
    if s.truncation:
        print(f"warning: {s.truncation}", file=sys.stderr)
    print(f"replayed {args.bag}: {s.frames} camera frames, {s.commands} commands, "
          f"{s.bag_duration_s:.1f} s of bag in {s.wall_s:.2f} s "
          f"({s.frames_per_s:.0f} frames/s); corrupt messages skipped: {s.corrupt}")
    for name, c in s.counters.items():
        print(f"  {name}: accepted {c.accepted}, gated {c.gated}, rejected non-finite "
              f"{c.rejected_nonfinite}, out of order {c.rejected_out_of_order}, duplicate "
              f"{c.rejected_duplicate}, camera timeouts {c.camera_timeouts}, resets "
              f"{c.resets + c.time_jumps + c.divergences}, commands clamped "
              f"{c.commands_clamped}, stale-command frames {c.command_timeouts}")
    acc = accuracy(s)
    if acc:
        print("accuracy against the bag's truth (after the first second):")
        print(f"  {'estimator':10} {'vx m/s':>8} {'vy m/s':>8} {'r rad/s':>8} {'a_f deg':>8} "
              f"{'a_r deg':>8} {'Fry N':>8} {'pos mm':>8}")
        for name, r in acc.items():
            print(f"  {name:10} {r['vx']:8.4f} {r['vy']:8.4f} {r['yaw_rate']:8.3f} "
                  f"{r.get('slip_front_deg', math.nan):8.2f} "
                  f"{r.get('slip_rear_deg', math.nan):8.2f} {r.get('Fry', math.nan):8.4f} "
                  f"{1e3 * r['pos']:8.2f}")
    if args.out:
        print(f"wrote {args.out}")
    if args.csv:
        write_csv(s, args.csv)
        print(f"wrote {args.csv}")
    if args.plots:
        for p in plots(s, args.plots):
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
