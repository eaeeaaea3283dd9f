"""Motion-capture CSV logs -> an MCAP bag that replay and identification take (`orca_import_csv`).

A log has one row per motion-capture frame. Some columns are the camera's (receive time, marker
x, y, yaw); the others come from the car (its clock, IMU, encoder, the commands it applied) and
are held between the car's own, slower updates. A column map in YAML names the columns
(config/csv_dart.yaml is the DART rig's; config/csv_dart_2025.yaml its 2025 logs'). Given
several maps, each log is read with the one that fits it (`fitting_map`). The bag has the
topics of the lab's rig:

  camera/pose   geometry_msgs/PoseStamped  the marker's pose as recorded (the params file's
                                           marker section takes it to the CoG)
  command       sensor_msgs/JointState     [throttle, steering] -> D [-], delta [rad]; D = 0
                                           while the log's dead-man switch is off
  imu/data_raw  sensor_msgs/Imu            gyro z [rad/s]; specific force x, y [m/s^2]
  wheel_speeds  sensor_msgs/JointState     encoder speed / wheel radius [rad/s]

Time:
- Camera frames: the logged times are receive times that jitter around the frame period, so
  the stamps are rebuilt on the period's grid (a robust fit of index to receive time; a missing
  frame leaves its grid slot empty).
- Commands logged with the poses (a map with no car.time: the PC wrote both): one per frame,
  stamped with the frame's stamp.
- The car's samples: a new sample wherever the car clock changes. Its offset to the camera
  clock is estimated from the data: the gyro against the yaw rate that the poses give, over a
  window of offsets around the arrival offset. The report gives the offset and how well the
  two agree.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from msg_adapters import cdr
from msg_adapters.geometry import xyzw_from_yaw
from msg_adapters.joints import REAR_WHEEL_JOINTS, STEERING, THROTTLE
from orca_estimator.bag import BagWriter
from orca_estimator.core.params import default_params_path, yaml_problem

GRAVITY_MPS2 = 9.80665  # sensor_msgs/Imu carries gravity (REP-145): added back where removed
OFFSET_SEARCH_S = 0.5  # the car clock's offset is searched this far around the arrival offset
OFFSET_STEP_S = 0.002
MIN_MOVING_YAW_RATE = 0.2  # rad/s: rows that say something about the gyro's timing
CAR_CLOCK_SPREAD_S = 10.0  # a car sample whose clock-to-log lag is this far off the median's
EPOCH_NS = 1_700_000_000 * 1_000_000_000  # a log whose times start near 0 is moved here
SHIPPED_MAPS = ("csv_dart.yaml", "csv_dart_2025.yaml")  # the DART rig's two layouts (config/)


class CsvImportError(ValueError):
    """A log that does not fit its column map (missing columns, no rows, no frames)."""


@dataclass(frozen=True)
class SteeringMap:
    """Command -> front wheel angle [rad]. kind "linear": gain_rad * s. kind "dart_tanh":
    DART's fitted curve (docs/new_car.md)."""

    kind: str = "linear"
    gain_rad: float = 1.0
    coefficients: dict[str, float] = field(default_factory=dict)

    def angle(self, s: np.ndarray) -> np.ndarray:
        if self.kind == "linear":
            return self.gain_rad * s
        if self.kind == "dart_tanh":
            k = self.coefficients
            a, b, c, d, e = (float(k[n]) for n in "abcde")
            w = 0.5 * (np.tanh(30.0 * (s + c)) + 1.0)
            return w * b * np.tanh(a * (s + c)) + (1.0 - w) * d * np.tanh(e * (s + c))
        raise CsvImportError(f"steering_map.kind {self.kind!r}: use linear or dart_tanh")


@dataclass(frozen=True)
class ColumnMap:
    camera_time: str
    x: str
    y: str
    yaw: str
    frame_rate_hz: float
    car_time: str | None = None
    gyro_z: str | None = None
    accel_x: str | None = None
    accel_y: str | None = None
    wheel_speed_mps: str | None = None
    duty: str | None = None
    steering: str | None = None
    duty_scale: float = 1.0
    enable: str | None = None  # the dead-man switch: below enable_threshold the motor is cut
    enable_threshold: float = 0.5
    steering_map: SteeringMap = field(default_factory=SteeringMap)
    wheel_radius_m: float = 0.03
    accel_includes_gravity: bool = False
    frame_id: str = "track"

    @classmethod
    def load(cls, path: str | Path) -> ColumnMap:
        try:
            doc = yaml.safe_load(Path(path).read_text()) or {}
        except yaml.YAMLError as exc:
            raise CsvImportError(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
        try:
            cam, car = doc["camera"], doc.get("car", {}) or {}
            sm = doc.get("steering_map", {}) or {}
            return cls(
                camera_time=cam["time"], x=cam["x"], y=cam["y"], yaw=cam["yaw"],
                frame_rate_hz=float(cam["rate_hz"]), frame_id=cam.get("frame_id", "track"),
                car_time=car.get("time"), gyro_z=car.get("gyro_z"),
                accel_x=car.get("accel_x"), accel_y=car.get("accel_y"),
                wheel_speed_mps=car.get("wheel_speed_mps"), duty=car.get("duty"),
                steering=car.get("steering"), duty_scale=float(car.get("duty_scale", 1.0)),
                enable=car.get("enable"),
                enable_threshold=float(car.get("enable_threshold", 0.5)),
                wheel_radius_m=float(car.get("wheel_radius_m", 0.03)),
                accel_includes_gravity=bool(car.get("accel_includes_gravity", False)),
                steering_map=SteeringMap(sm.get("kind", "linear"), float(sm.get("gain_rad", 1.0)),
                                         {k: float(v) for k, v in sm.items()
                                          if k not in ("kind", "gain_rad")}),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CsvImportError(f"{path}: column map needs camera.time/x/y/yaw/rate_hz and "
                               f"numbers where numbers go ({exc})") from None

    def columns(self) -> list[str]:
        """Every column the map reads, the camera's first."""
        car = (self.car_time, self.gyro_z, self.accel_x, self.accel_y, self.wheel_speed_mps,
               self.duty, self.steering, self.enable)
        return [self.camera_time, self.x, self.y, self.yaw, *(c for c in car if c)]

    def optional(self) -> tuple[str, ...]:
        """The columns a log may lack (the dead-man switch: without it the motor is never cut)."""
        return (self.enable,) if self.enable else ()

    def missing(self, header: Sequence[str]) -> list[str]:
        """The columns the map needs that a log with this header lacks."""
        return [c for c in self.columns() if c not in header and c not in self.optional()]


@dataclass
class ImportReport:
    frames: int
    frames_missing: int
    stamp_jitter_s: float  # RMS of receive time minus the rebuilt stamp
    car_samples: int
    car_offset_s: float  # camera time = car time + this
    arrival_offset_s: float  # the same offset taken from when the samples reached the log
    gyro_agreement_rms: float  # rad/s: gyro vs the poses' yaw rate at the offset found
    notes: list[str]

    def lines(self) -> list[str]:
        out = [f"camera: {self.frames} frames on a {self.frames + self.frames_missing}-slot grid "
               f"({self.frames_missing} missing); receive-time jitter "
               f"{1e3 * self.stamp_jitter_s:.2f} ms RMS"]
        if self.car_samples:
            out.append(f"car: {self.car_samples} samples; clock offset {self.car_offset_s:.4f} s "
                       f"(arrival {self.arrival_offset_s:.4f} s), gyro vs pose yaw rate "
                       f"{self.gyro_agreement_rms:.3f} rad/s RMS")
        return out + self.notes


def shipped_maps() -> list[Path]:
    """The column maps this package ships, where the params files are (source or installed)."""
    return [default_params_path(name) for name in SHIPPED_MAPS]


def load_maps(paths: Sequence[str | Path]) -> list[tuple[Path, ColumnMap]]:
    """Each column map file with its path (CsvImportError where one does not load)."""
    return [(Path(p), ColumnMap.load(p)) for p in paths]


def csv_header(path: str | Path) -> list[str]:
    """A log's column names (its first line)."""
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        return [h.strip() for h in next(csv.reader(f), [])]


def fitting_map(path: str | Path, maps: Sequence[tuple[Path, ColumnMap]],
                ) -> tuple[Path, ColumnMap]:
    """Of the maps whose columns the log has, the one that reads the most of them (the first
    of equals): a rig's logs of several layouts, each read with its own map. A map that fits a
    log whose columns another reads more of is a poorer reading of it: DART's 2025 map, with
    no car side, fits the 2024 logs too. CsvImportError names what each map misses."""
    header = csv_header(path)
    fits = [(p, m) for p, m in maps if not m.missing(header)]
    if not fits:
        what = "; ".join(f"{p.name} needs {m.missing(header)}" for p, m in maps)
        raise CsvImportError(f"{path}: no column map fits it ({what}); it has {header}")
    return max(fits, key=lambda pm: len([c for c in pm[1].columns() if c in header]))


def import_fitting(csv_path: str | Path, maps: Sequence[tuple[Path, ColumnMap]],
                   out: str | Path, ns: str = "") -> tuple[Path, ImportReport]:
    """import_csv with the map that fits the log (fitting_map); returns that map's path too."""
    path, cmap = fitting_map(csv_path, maps)
    return path, import_csv(csv_path, cmap, out, ns)


def read_columns(path: str | Path, wanted: list[str], optional: tuple[str, ...] = (),
                 ) -> tuple[dict[str, np.ndarray], int]:
    """The wanted columns as arrays (an optional one the log lacks is left out), and how many
    rows did not parse (truncated, corrupt or not text): those are left out."""
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        missing = [w for w in wanted if w not in header and w not in optional]
        if missing:
            raise CsvImportError(f"{path}: no column(s) {missing}; it has {header}")
        wanted = [w for w in wanted if w in header]
        idx = [header.index(w) for w in wanted]
        rows, bad = [], 0
        for row in reader:
            try:
                rows.append([float(row[i]) for i in idx])
            except (ValueError, IndexError):
                bad += 1
    if not rows:
        raise CsvImportError(f"{path}: no complete rows")
    arr = np.array(rows)
    return {w: arr[:, i] for i, w in enumerate(wanted)}, bad


def grid_stamps(t_recv: np.ndarray, period: float, xy: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame stamps on the period's grid: (each kept frame's slot, its stamp, which rows were
    kept). The stamps are a median line through receive time against slot, so jitter and a
    late frame do not move it. A frame is given the nearest slot; where that breaks the rows'
    order (a late frame, then the next one on time; frames that were queued and arrived
    together), the frames around them are placed again (`_resolve_collisions`): never stamped
    after they arrived, as little before as may be, and, given the positions xy [K, 2], as far
    apart in slots as the car's path between them says. Only a frame with no slot left is
    dropped."""
    v = (t_recv - t_recv[0]) / period
    slot = np.round(v).astype(np.int64)
    keep = np.ones(len(slot), bool)
    if np.any(np.diff(slot) <= 0):
        slot, keep = _resolve_collisions(v, slot, xy)
    slot, t_recv = slot[keep], t_recv[keep]
    offset = float(np.median(t_recv - slot * period))
    return slot, offset + slot * period, keep


COLLISION_WINDOW = 4  # frames either side of a collision that are placed again with it
DROP_COST = 1.0  # without positions, a frame is dropped where placing it costs more
EARLY_SLOTS = 0.6  # a frame is never stamped more than this after it was received
MAX_LATE_SLOTS = 100  # nor more than this before (a frame queued for over 1 s at 100 Hz)
LATE_WEIGHT = 1e-4  # each slot squared a frame is stamped before its receipt: a tie-breaker
MOTION_WEIGHT = 1.0  # cost of each slot squared between the path's spacing and the slots'
MOTION_CAP = 4.0  # a tracker glitch's path costs at most this
MIN_STEP_M = 0.001  # the car moves less a frame: its path does not tell the slots apart
MOTION_FRAMES = 20  # frames either side of a window whose spacing gives the step per slot


def _resolve_collisions(v: np.ndarray, slot: np.ndarray, xy: np.ndarray | None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(slots, kept rows) with the slots strictly increasing, for receive times v in periods
    and their nearest slots: each window around a collision re-solved, its ends held."""
    slot, keep = slot.copy(), np.ones(len(slot), bool)
    bad = np.flatnonzero(np.diff(slot) <= 0)
    w = COLLISION_WINDOW
    windows: list[list[int]] = []
    for i in bad:
        a, b = max(0, i - w), min(len(v) - 1, i + 1 + w)
        if windows and a <= windows[-1][1] + 1:
            windows[-1][1] = b
        else:
            windows.append([a, b])
    for a, b in windows:
        lo = int(slot[a - 1]) if a > 0 else int(np.floor(v[a])) - (b - a) - 1
        hi = int(slot[b + 1]) if b + 1 < len(v) else int(np.ceil(v[b])) + 1
        placed = _place(v, a, b, lo, hi, xy)
        if placed is None:  # more frames than slots, or no positions: the receive times alone
            placed = _assign(v[a:b + 1], lo, hi)
        for k, s in enumerate(placed, start=a):
            if s is None:
                keep[k] = False
            else:
                slot[k] = s
    return slot, keep


def _step_per_slot(xy: np.ndarray, v: np.ndarray, a: int, b: int) -> float:
    """The car's travel per frame about the window [a, b]: the median step between
    consecutive frames that arrived one period apart, within MOTION_FRAMES of it."""
    lo, hi = max(0, a - MOTION_FRAMES), min(len(v), b + 1 + MOTION_FRAMES)
    d = np.hypot(*np.diff(xy[lo:hi], axis=0).T)
    one = (np.abs(np.diff(v[lo:hi]) - 1.0) < 0.3) & np.isfinite(d)
    one[a - lo:b - lo + 1] = False  # not the window's own frames
    return float(np.median(d[one])) if one.sum() >= 5 else 0.0


def _place(v: np.ndarray, a: int, b: int, lo: int, hi: int, xy: np.ndarray | None
           ) -> list[int | None] | None:
    """Slots in (lo, hi), strictly increasing, for frames a..b, none later than EARLY_SLOTS
    after its receipt nor earlier than MAX_LATE_SLOTS before it, minimising LATE_WEIGHT x the
    squared lateness plus MOTION_WEIGHT x the squared difference between each step's slots
    and its travel over the step per slot (capped at MOTION_CAP); dynamic programming over
    the previous frame's slot. None where the path says nothing (no positions, a car at rest)
    or the slots are too few."""
    n = b - a + 1
    if xy is None or hi - lo - 1 < n or not np.isfinite(xy[max(0, a - 1):b + 2]).all():
        return None
    step = _step_per_slot(xy, v, a, b)
    if step < MIN_STEP_M:
        return None
    ks = range(a, b + 2 if b + 1 < len(v) else b + 1)  # the frame after the window closes it
    travel = {k: float(np.hypot(*(xy[k] - xy[k - 1]))) / step for k in ks if k > 0}

    def motion(k: int, gap: int) -> float:
        if k not in travel:  # the first frame of the log: no step before it
            return 0.0
        return min(MOTION_WEIGHT * (travel[k] - gap) ** 2, MOTION_CAP)

    states: dict[int, tuple[float, list[int]]] = {lo: (0.0, [])}
    for k in range(a, b + 1):
        top = min(hi - 1, int(np.floor(v[k] + EARLY_SLOTS)))
        bottom = max(lo + 1, int(np.ceil(v[k])) - MAX_LATE_SLOTS)
        new: dict[int, tuple[float, list[int]]] = {}
        for s in range(bottom, top + 1):
            late = LATE_WEIGHT * max(0.0, float(v[k]) - s) ** 2
            best = None
            for last, (cost, path) in states.items():
                if last < s:
                    c = cost + late + motion(k, s - last)
                    if best is None or c < best[0]:
                        best = (c, path)
            if best is not None:
                new[s] = (best[0], [*best[1], s])
        if not new:
            return None
        states = new
    if b + 1 < len(v):
        final = {s: (c + motion(b + 1, hi - s), p) for s, (c, p) in states.items()}
    else:
        final = states
    return list(min(final.values(), key=lambda st: st[0])[1])


def _assign(v: np.ndarray, lo: int, hi: int) -> list[int | None]:
    """Strictly increasing slots in (lo, hi), each within one of its nearest, or None
    (dropped, at DROP_COST), minimising the sum of squared residuals: dynamic programming over
    the last slot used."""
    states: dict[int, tuple[float, list[int | None]]] = {lo: (0.0, [])}
    for vk in v:
        near = int(round(float(vk)))
        new: dict[int, tuple[float, list[int | None]]] = {}
        for last, (cost, path) in states.items():
            options = [(last, cost + DROP_COST, None)]
            options += [(s, cost + (float(vk) - s) ** 2, s)
                        for s in (near - 1, near, near + 1) if last < s < hi]
            for s, c, chosen in options:
                if s not in new or c < new[s][0]:
                    new[s] = (c, [*path, chosen])
        states = new
    return min(states.values(), key=lambda state: state[0])[1]


RATE_TOLERANCE = 0.1  # a log whose frames come this much faster or slower than the map says


def _frame_period(t_recv: np.ndarray, rate_hz: float) -> tuple[float, str | None]:
    """The frames' period: the map's, unless the log's median interval is more than
    RATE_TOLERANCE from it (a log resampled to 20 Hz under a 100 Hz map would leave four slots
    in five empty); then the log's own, and a note that says so."""
    d = np.diff(t_recv)
    d = d[d > 0]
    if len(d) < 10:
        return 1.0 / rate_hz, None
    median = float(np.median(d))
    if abs(median * rate_hz - 1.0) <= RATE_TOLERANCE:
        return 1.0 / rate_hz, None
    return median, (f"camera: frames every {1e3 * median:.1f} ms ({1.0 / median:.1f} Hz), not "
                    f"at the map's camera.rate_hz {rate_hz:g}: stamped at the log's own rate")


MAX_BACK_PERIODS = 1.0  # receive times may go back by this much (frames queued together)


def _finite_camera_times(path, cols: dict[str, np.ndarray], key: str, period: float
                         ) -> tuple[dict[str, np.ndarray], int]:
    """The rows with a finite camera time, and how many were left out. Receive times that go
    back by less than MAX_BACK_PERIODS (frames that reached the log together, in the order the
    tracker sent them) keep the rows' order: `grid_stamps` gives them consecutive slots. A
    larger step back is a clock that jumped: refused, with where."""
    ok = np.isfinite(cols[key])
    if ok.sum() < 2:
        raise CsvImportError(f"{path}: fewer than two rows with a finite camera time")
    cols = {c: v[ok] for c, v in cols.items()} if not ok.all() else cols
    back = np.diff(cols[key])
    worst = int(np.argmin(back))
    if back[worst] < -MAX_BACK_PERIODS * period:
        raise CsvImportError(
            f"{path}: the camera time goes back by {-back[worst]:.3f} s after row {worst + 1} "
            f"of those with a time (more than {MAX_BACK_PERIODS:g} frame): a clock jump; "
            "split the log there")
    return cols, int((~ok).sum())


def _car_samples(cols: dict[str, np.ndarray], cmap: ColumnMap) -> np.ndarray:
    """Rows where the car clock changes (a new car-side sample), past the stream's start."""
    tc = cols[cmap.car_time]
    new = np.concatenate([[tc[0] > 0], (np.diff(tc) != 0) & (tc[1:] > 0)])
    return np.flatnonzero(new)


def _pose_yaw_rate(t: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Central-difference yaw rate of the unwrapped yaw on the camera grid; NaN at frames
    without a finite yaw (unwrapped across them: one NaN must not end the unwrapping)."""
    ok = np.isfinite(yaw)
    if ok.sum() < 2:
        return np.full(len(t), np.nan)
    rate = np.gradient(np.interp(t, t[ok], np.unwrap(yaw[ok])), t)
    rate[~ok] = np.nan
    return rate


def estimate_car_offset(t_car: np.ndarray, gyro: np.ndarray, t_cam: np.ndarray,
                        yaw: np.ndarray, guess: float) -> tuple[float, float]:
    """The offset o (camera time = car time + o) at which the gyro best matches the poses' yaw
    rate, searched around `guess`; and the RMS mismatch there (after the gyro's mean bias)."""
    rate = _pose_yaw_rate(t_cam, yaw)
    best = (math.inf, guess)
    for o in np.arange(guess - OFFSET_SEARCH_S, guess + OFFSET_SEARCH_S + 1e-9, OFFSET_STEP_S):
        ref = np.interp(t_car + o, t_cam, rate, left=np.nan, right=np.nan)
        ok = np.isfinite(ref) & (np.abs(ref) > MIN_MOVING_YAW_RATE)
        if ok.sum() < 20:
            continue
        d = gyro[ok] - ref[ok]
        cost = float(np.sqrt(np.mean((d - np.median(d)) ** 2)))
        if cost < best[0]:
            best = (cost, float(o))
    if not math.isfinite(best[0]):
        return guess, math.nan
    return best[1], best[0]


def import_csv(csv_path: str | Path, cmap: ColumnMap, out: str | Path,
               ns: str = "") -> ImportReport:
    """Write the bag; returns what was found about the clocks."""
    cols, unparsed = read_columns(csv_path, cmap.columns(), optional=cmap.optional())
    period = 1.0 / cmap.frame_rate_hz
    cols, dropped = _finite_camera_times(csv_path, cols, cmap.camera_time, period)
    t_recv = cols[cmap.camera_time]
    period, rate_note = _frame_period(t_recv, cmap.frame_rate_hz)
    xy_all = np.stack([cols[cmap.x], cols[cmap.y]], axis=1)
    slot, t_cam, keep = grid_stamps(t_recv, period, xy_all)
    rows = np.flatnonzero(keep)
    notes: list[str] = []
    shift = 0.0
    if t_cam[0] < 1e6:  # a log with relative times: give the bag a plausible epoch
        shift = EPOCH_NS * 1e-9
    x, y, yaw = cols[cmap.x][rows], cols[cmap.y][rows], cols[cmap.yaw][rows]
    jitter = float(np.sqrt(np.mean((t_recv[rows] - t_cam) ** 2)))
    report = ImportReport(len(rows), int(slot[-1] + 1 - len(rows)), jitter, 0, math.nan,
                          math.nan, math.nan, notes)
    if unparsed:
        notes.append(f"{unparsed} row(s) that do not parse as numbers (truncated or corrupt): "
                     "left out")
    if dropped:
        notes.append(f"camera: {dropped} row(s) without a finite camera time: left out")
    blind = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw))
    if blind.any():  # the tracker's "no fix": kept as NaN poses, which the estimator counts
        x, y, yaw = (np.where(blind, np.nan, v) for v in (x, y, yaw))
        notes.append(f"camera: {int(blind.sum())} frame(s) with a pose that is not finite: "
                     "written as NaN poses (the estimator refuses and counts them)")
    if rate_note:
        notes.append(rate_note)
    ns = ns.rstrip("/")
    events: list[tuple[int, int, str, bytes, int]] = []
    for k in range(len(rows)):
        stamp = int(round((t_cam[k] + shift) * 1e9))
        # a frame reaches the log at its receive time; the stamp is the grid's
        recv = max(stamp, int(round((t_recv[rows[k]] + shift) * 1e9)))
        pose = (x[k], y[k], 0.0, *xyzw_from_yaw(float(yaw[k])))
        events.append((recv, 0, f"{ns}/camera/pose",
                       cdr.encode_pose_stamped(stamp, cmap.frame_id, pose), stamp))
    topics = {f"{ns}/camera/pose": "geometry_msgs/msg/PoseStamped"}
    if cmap.car_time:
        _car_events(cols, cmap, t_recv, t_cam, yaw, shift, ns, events, topics, report)
    elif cmap.duty and cmap.steering:  # the commands logged with the poses, on the PC's clock
        stamps = np.round((t_cam + shift) * 1e9).astype(np.int64)
        recv = np.maximum(stamps, np.round((t_recv[rows] + shift) * 1e9).astype(np.int64))
        _command_events({c: v[rows] for c, v in cols.items()}, cmap, stamps, recv, ns, events,
                        topics, report)
        if cmap.gyro_z or cmap.accel_x or cmap.wheel_speed_mps:
            report.notes.append("car: no car.time column: the IMU and encoder columns need "
                                "the car's clock; only the commands were imported")
    events.sort(key=lambda e: (e[0], e[1]))
    with BagWriter(out) as bag:
        for topic, msgtype in topics.items():
            bag.add_topic(topic, msgtype)
        for log_ns, _, topic, data, stamp in events:
            bag.write(topic, data, log_ns, stamp)
    return report


def _command_events(cols: dict[str, np.ndarray], cmap: ColumnMap, stamps: np.ndarray,
                    recv: np.ndarray, ns: str, events, topics, report: ImportReport) -> None:
    """The command topic from the samples' duty, steering and switch columns, stamped
    `stamps` and logged at `recv` [ns]."""
    topics[f"{ns}/command"] = "sensor_msgs/msg/JointState"
    duty = cols[cmap.duty] * cmap.duty_scale
    if cmap.enable and cmap.enable not in cols:
        report.notes.append(f"car: no {cmap.enable!r} column (the dead-man switch): the "
                            "throttle is taken as logged")
    elif cmap.enable:
        # the throttle column logs what was asked; with the switch released the car's motor
        # gets nothing (DART's own processing zeroes the throttle there too)
        off = cols[cmap.enable] < cmap.enable_threshold
        asked = int(np.count_nonzero(off & (duty != 0.0)))
        duty = np.where(off, 0.0, duty)
        if asked:
            report.notes.append(f"car: the dead-man switch ({cmap.enable}) was off for "
                                f"{asked} of {len(duty)} samples that asked for throttle: "
                                "D = 0 there")
    delta = cmap.steering_map.angle(cols[cmap.steering])
    for s, r, d, a in zip(stamps, recv, duty, delta):
        events.append((int(r), 1, f"{ns}/command", cdr.encode_joint_state(
            int(s), "", (THROTTLE, STEERING), (float(d), float(a))), int(s)))


def _car_events(cols, cmap: ColumnMap, t_recv, t_cam, yaw, shift, ns, events, topics,
                report: ImportReport) -> None:
    idx = _car_samples(cols, cmap)
    if len(idx) == 0:
        report.notes.append("car: the car clock never starts; no IMU, encoder or commands")
        return
    lag = t_recv[idx] - cols[cmap.car_time][idx]  # from the car's clock to the log's
    ok = np.isfinite(lag)
    if ok.any():  # a corrupt clock value lies far off the others' lag; a stall, seconds
        ok[ok] = np.abs(lag[ok] - np.median(lag[ok])) <= CAR_CLOCK_SPREAD_S
    if not ok.all():
        report.notes.append(f"car: {int((~ok).sum())} sample(s) whose clock is not finite or "
                            f"lies more than {CAR_CLOCK_SPREAD_S:g} s off the others' "
                            "(corrupt rows): left out")
        idx = idx[ok]
        if len(idx) == 0:
            return
        lag = lag[ok]
    t_car = cols[cmap.car_time][idx]
    arrival = float(np.median(lag))
    offset, agreement = arrival, math.nan
    if cmap.gyro_z:
        offset, agreement = estimate_car_offset(t_car, cols[cmap.gyro_z][idx], t_cam, yaw,
                                                arrival)
        if not math.isfinite(agreement):
            report.notes.append("car: too little turning to time the gyro; offset from arrival")
    report.car_samples, report.car_offset_s = len(idx), offset
    report.arrival_offset_s, report.gyro_agreement_rms = arrival, agreement
    stamps = np.round((t_car + offset + shift) * 1e9).astype(np.int64)
    recv = np.maximum(stamps, np.round((t_recv[idx] + shift) * 1e9).astype(np.int64))
    if cmap.duty and cmap.steering:
        _command_events({c: v[idx] for c, v in cols.items()}, cmap, stamps, recv, ns, events,
                        topics, report)
    if cmap.gyro_z and cmap.accel_x and cmap.accel_y:
        topics[f"{ns}/imu/data_raw"] = "sensor_msgs/msg/Imu"
        g = 0.0 if cmap.accel_includes_gravity else GRAVITY_MPS2
        for s, r, gz, ax, ay in zip(stamps, recv, cols[cmap.gyro_z][idx],
                                    cols[cmap.accel_x][idx], cols[cmap.accel_y][idx]):
            events.append((int(r), 2, f"{ns}/imu/data_raw", cdr.encode_imu(
                int(s), "imu_link", (0.0, 0.0, float(gz)), (float(ax), float(ay), g)), int(s)))
    if cmap.wheel_speed_mps:
        topics[f"{ns}/wheel_speeds"] = "sensor_msgs/msg/JointState"
        for s, r, v in zip(stamps, recv, cols[cmap.wheel_speed_mps][idx]):
            w = float(v) / cmap.wheel_radius_m
            events.append((int(r), 3, f"{ns}/wheel_speeds", cdr.encode_joint_state(
                int(s), "", REAR_WHEEL_JOINTS, (), (w, w)), int(s)))

