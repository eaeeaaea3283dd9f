"""Scoring on real recordings, which have no ground truth (bench/real_data.py).

Reference: a smoothing (non-causal) derivative of the CoG poses over the uniform frame grid: a
Savitzky-Golay fit, cubic, over REFERENCE_WINDOW frames. The camera's marker poses are moved to
the CoG with the params file's marker section. No estimator sees the future, so the reference is
better than any of them where the poses are clean.

Estimators scored, all from the same bag:
- the EKF as the node runs it (pipeline), camera only and with the IMU and encoder;
- the Appendix A filter;
- causal differencing: backward differences of consecutive CoG poses, rotated into the car
  frame, the simplest estimate a user has.
The horizon: the EKF's 100 ms prediction against constant-turn-rate-and-velocity (CTRV)
extrapolation of the same estimate, both scored on the reference CoG position.

Where the tracker breaks (offline.pose_smoothing: it lost the car or took another object), the
estimators rightly restart: the WARMUP_S after each break is not scored, like the run's first,
and a restart within it is counted apart from the resets (`EstimatorRun.resets_at_breaks`).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msg_adapters import cdr, serialized
from orca_estimator.bag import BagReader
from orca_estimator.core.params import EstimatorParams, MarkerParams
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.camera import cog_pose
from orca_estimator.filters.factory import make_ekf
from orca_estimator.filters.horizon import ctrv_pose
from orca_estimator.offline.csv_import import SHIPPED_MAPS
from orca_estimator.offline.pose_smoothing import WINDOW_FRAMES, smooth
from orca_estimator.offline.replay import in_stamp_order
from orca_estimator.pipeline import CarEstimator, Event, PipelineConfig

REFERENCE_WINDOW = WINDOW_FRAMES  # at 100 Hz; pose_smoothing.window_frames at other rates
MOVING_MPS = 0.5  # slip angles are scored where the reference speed is above this
WARMUP_S = 1.0
HORIZON_STEPS = 10
HORIZON_EVERY = 5  # frames between horizon starts
STATES = ("vx", "vy", "yaw_rate", "slip_rear")
TUNING_RUN = "car_1_2024-09-16_10_02_28"  # the shared run config/dart_jetracer.yaml was tuned on


def add_log_arguments(ap: argparse.ArgumentParser, root: Path) -> None:
    """--data, --params, --columns and --tuning, as the real-data scripts take them (root: the
    repository, beside whose folder ../shared/data/dart holds the shared runs)."""
    ap.add_argument("--data", type=Path, default=root.parent / "shared/data/dart")
    ap.add_argument("--params", type=Path, default=root / "config/dart_jetracer.yaml")
    ap.add_argument("--columns", type=Path, nargs="+", metavar="MAP",
                    default=[root / "config" / name for name in SHIPPED_MAPS],
                    help="column maps; each log is read with the one that fits it "
                         "(csv_import.fitting_map; default: the DART rig's two layouts)")
    ap.add_argument("--tuning", default=TUNING_RUN, help="the run the params file was tuned on")


@dataclass
class Recording:
    t: np.ndarray  # frame stamps [s]
    z: np.ndarray  # [K, 3] marker poses as recorded
    cog: np.ndarray  # [K, 3] CoG x, y and the car's yaw (unwrapped)
    messages: list = field(default_factory=list)  # (topic, stamp ns, data) for the estimators


def load(bag: str | Path, marker: MarkerParams, ns: str = "") -> Recording:
    reader = BagReader(bag)
    pose_topic = f"{ns}/camera/pose"
    msgs = list(in_stamp_order(reader.messages(), {pose_topic, f"{ns}/command",
                                                   f"{ns}/imu/data_raw", f"{ns}/wheel_speeds"},
                               int(1e9)))
    t, z = [], []
    for m in msgs:
        if m.topic == pose_topic:
            try:
                stamp, pose = serialized.pose(m.data)
            except cdr.CdrError:
                continue
            if np.all(np.isfinite(pose)):
                t.append(stamp)
                z.append(pose)
    z_arr = np.array(z)
    cog = np.array([cog_pose(zz, marker) for zz in z_arr])
    cog[:, 2] = np.unwrap(cog[:, 2])
    return Recording(np.array(t), z_arr, cog, msgs)


def car_frame(gvel: np.ndarray, yaw: np.ndarray, r: np.ndarray, lr: float,
              vx_min: float) -> np.ndarray:
    """[vx, vy, yaw rate, rear slip] from global velocities and yaw (the model's slip, eq. 3.3)."""
    c, s = np.cos(yaw), np.sin(yaw)
    vx = c * gvel[:, 0] + s * gvel[:, 1]
    vy = -s * gvel[:, 0] + c * gvel[:, 1]
    slip = np.arctan2(lr * r - vy, np.maximum(np.abs(vx), vx_min))
    return np.stack([vx, vy, r, slip], axis=1)


def reference(rec: Recording, params: EstimatorParams) -> np.ndarray:
    """[K, 4] vx, vy, yaw rate, rear slip by the smoothing derivative (module docstring); NaN
    where it is not scored (within WARMUP_S after a tracking break, within half a window of a
    step of the level, or no segment)."""
    s = smooth(rec.t, rec.cog)
    if s is None:  # too short a run to smooth: nothing to score against
        return np.full((len(rec.t), 4), np.nan)
    vx, vy, r = s.car_frame()
    lr, vx_min = params.vehicle.lr_m, params.filter.low_speed_vx_min_mps
    ref = np.stack([vx, vy, r, np.arctan2(lr * r - vy, np.maximum(np.abs(vx), vx_min))], axis=1)
    ref[_after_breaks(rec, s)] = np.nan
    half = s.window // 2  # beside a step of the level the smoothing has one side only
    for slot in s.steps:
        ref[np.abs(s.grid - slot) <= half] = np.nan
    return ref


def tracking_breaks(rec: Recording, s=None) -> np.ndarray:
    """The times [s] at which the tracker broke (offline.pose_smoothing; s: its smoothing of
    rec, where the caller has it)."""
    s = s if s is not None else smooth(rec.t, rec.cog)
    if s is None:
        return np.array([])
    return rec.t[0] + s.breaks * s.dt


def _after_breaks(rec: Recording, s) -> np.ndarray:
    after = np.zeros(len(rec.t), bool)
    for tb in tracking_breaks(rec, s):
        after |= (rec.t >= tb) & (rec.t < tb + WARMUP_S)
    return after


def causal_difference(rec: Recording, params: EstimatorParams) -> np.ndarray:
    """[K, 4] from backward differences of consecutive CoG poses (the first row repeats). The
    chord's velocity is rotated into the car frame at the chord's mean yaw: at the newest yaw
    it would carry a bias of vx psi_dot Ts / 2 in vy."""
    d = np.diff(rec.cog, axis=0)
    dt = np.diff(rec.t)[:, None]
    v = np.vstack([d[:1] / dt[:1], d / dt])
    yaw = rec.cog[:, 2].copy()
    yaw[1:] = 0.5 * (rec.cog[1:, 2] + rec.cog[:-1, 2])
    return car_frame(v[:, :2], yaw, v[:, 2],
                     params.vehicle.lr_m, params.filter.low_speed_vx_min_mps)


@dataclass
class EstimatorRun:
    states: np.ndarray  # [K, 4] as reference()
    resets: int
    divergences: int
    gated: int
    horizon_err: np.ndarray | None = None  # [M] position error at the horizon's end [m]
    ctrv_err: np.ndarray | None = None
    horizon_start_err: np.ndarray | None = None  # [M] the start's own share (_horizon_errors)
    reinit_times: list[float] = field(default_factory=list)  # each restart's frame [s]
    resets_at_breaks: int = 0  # restarts within WARMUP_S after a tracking break (of the above)
    resets_at_dropouts: int = 0  # restarts at the frames after a gap over camera_timeout_s


def run_estimator(rec: Recording, params: EstimatorParams, config: PipelineConfig,
                  baseline: bool = False, ns: str = "", horizon: bool = False,
                  wheel_joints: tuple[str, ...] = ()) -> EstimatorRun:
    """The pipeline over the recording, as the node runs it. States at every frame (NaN where a
    frame gave none)."""
    car = CarEstimator(params, config, AppendixAFilter if baseline else make_ekf)
    index = {t: k for k, t in enumerate(rec.t)}
    out = np.full((len(rec.t), 4), np.nan)
    starts: list[tuple[int, np.ndarray, tuple]] = []
    lr, vx_min = params.vehicle.lr_m, params.filter.low_speed_vx_min_mps
    frames = 0
    reinit_times: list[float] = []
    for m in rec.messages:
        topic = m.topic[len(ns):]
        try:
            if topic == "/camera/pose":
                stamp, pose = serialized.pose(m.data)
                res = car.on_pose(stamp, pose)
                if res.event is Event.REINITIALISED:
                    reinit_times.append(stamp)
                k = index.get(stamp)
                if res.estimate is None or k is None:
                    continue
                x = res.estimate.x
                slip = math.atan2(lr * x[5] - x[3], max(abs(x[1]), vx_min))
                out[k] = (x[1], x[3], x[5], slip)
                frames += 1
                if horizon and frames % HORIZON_EVERY == 0:
                    h = car.horizon(HORIZON_STEPS)
                    if h is not None:
                        starts.append((k, h.x[-1].copy(), tuple(x)))
            elif topic == "/command":
                car.on_command(*serialized.command(m.data, m.log_time_ns * 1e-9))
            elif topic == "/imu/data_raw" and params.sensors.imu_enabled:
                car.on_imu(*serialized.imu(m.data))
            elif topic == "/wheel_speeds" and params.sensors.wheel_enabled:
                car.on_wheel(*serialized.wheel(m.data, wheel_joints))
        except cdr.CdrError:
            continue
    c = car.counters
    breaks = tracking_breaks(rec)
    at_breaks = sum(any(0.0 <= t - tb < WARMUP_S for tb in breaks) for t in reinit_times)
    run = EstimatorRun(out, c.resets + c.time_jumps + c.camera_timeouts, c.divergences, c.gated,
                       reinit_times=reinit_times, resets_at_breaks=at_breaks,
                       resets_at_dropouts=_at_dropouts(rec, reinit_times,
                                                       config.camera_timeout_s))
    if horizon:
        run.horizon_err, run.ctrv_err, run.horizon_start_err = _horizon_errors(
            rec, starts, params)
    return run


def _at_dropouts(rec: Recording, times: list[float], timeout: float) -> int:
    """How many restarts (at `times`) came at the first or second frame after a gap in the
    frames longer than `timeout`: the camera had lost the car, and restarting is the answer
    (the first frame back is held: pipeline.CarEstimator._hold)."""
    if len(rec.t) < 3:
        return 0
    k = np.searchsorted(rec.t, times)
    gap = np.r_[0.0, np.diff(rec.t)] > timeout
    return int(sum(gap[i] or (i >= 1 and gap[i - 1]) for i in k if i < len(rec.t)))


def _horizon_errors(rec: Recording, starts, params: EstimatorParams):
    """Position error of the EKF's horizon end and of CTRV from the same state, against the
    reference CoG position the horizon's length later (HORIZON_STEPS of Ts; none where that is
    not a whole number of the frames' periods). And the start's own share, which no forecast
    from that state avoids: the error of the car's true motion (the reference's) driven from
    the estimated position and velocity, |start position error + T x start velocity error|."""
    T = HORIZON_STEPS * params.filter.ts_s
    smoothed = smooth(rec.t, rec.cog)
    ahead = round(T / smoothed.dt) if smoothed is not None else 0
    if smoothed is None or ahead < 1 or abs(ahead * smoothed.dt - T) > 0.1 * smoothed.dt:
        return np.array([]), np.array([]), np.array([])
    grid, ref, rate = smoothed.grid, smoothed.pose, smoothed.rate
    he, ce, fe = [], [], []
    seg, after = smoothed.segment, _after_breaks(rec, smoothed)
    for k, x_end, x0 in starts:
        g0 = grid[k]
        g = g0 + ahead
        if (g >= len(ref) or rec.t[k] - rec.t[0] < WARMUP_S or seg[g] != seg[g0]
                or after[k] or not np.isfinite(ref[g, 0]) or not np.isfinite(rate[g0, 0])):
            continue
        he.append(math.hypot(x_end[0] - ref[g, 0], x_end[2] - ref[g, 1]))
        ex, ey, _ = ctrv_pose(x0, T)
        ce.append(math.hypot(ex - ref[g, 0], ey - ref[g, 1]))
        c, s = math.cos(x0[4]), math.sin(x0[4])
        vx, vy = x0[1] * c - x0[3] * s, x0[1] * s + x0[3] * c  # the estimate's, world frame
        fe.append(math.hypot(x0[0] - ref[g0, 0] + T * (vx - rate[g0, 0]),
                             x0[2] - ref[g0, 1] + T * (vy - rate[g0, 1])))
    return np.array(he), np.array(ce), np.array(fe)


def rmse(est: np.ndarray, ref: np.ndarray, t: np.ndarray) -> dict[str, float]:
    """RMSE of each of STATES after the warm-up; slip only where the car moves."""
    ok = ((t - t[0] >= WARMUP_S) & np.all(np.isfinite(est), axis=1)
          & np.all(np.isfinite(ref), axis=1))
    moving = ok & (ref[:, 0] > MOVING_MPS)
    out = {}
    for i, name in enumerate(STATES):
        sel = moving if name == "slip_rear" else ok
        e = est[sel, i] - ref[sel, i]
        out[name] = float(np.sqrt(np.mean(e**2))) if sel.any() else math.nan
    out["max_speed_err"] = float(np.nanmax(np.abs(est[ok, :2] - ref[ok, :2]))) if ok.any() \
        else math.nan
    return out
