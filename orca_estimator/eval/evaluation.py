"""Run an estimator over a simulated run, frame by frame as the node would, and score it against
the simulator's ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from orca_estimator.core.estimate import UpdateStatus
from orca_estimator.filters.kalman import Filter, step
from orca_estimator.offline import scoring
from orca_estimator.pipeline import CarEstimator
from orca_estimator.sim.simulator import SimRun

Estimator = Filter  # what the benchmarks run: any filter of filters.kalman


@dataclass
class EstimateLog:
    t: np.ndarray  # frame capture times [s]
    x: np.ndarray  # [K, 6]
    P: np.ndarray  # [K, 6, 6]
    tyres: np.ndarray  # [K, 5]: slip_angle_front, slip_angle_rear, Ffy, Fry, Frx
    status: list[UpdateStatus]
    nis: np.ndarray
    extras: dict = field(default_factory=dict)  # estimator-specific series (run_pipeline)


def run_estimator(est: Estimator, run: SimRun, actuation_delay_s: float = 0.0,
                  camera_mask: np.ndarray | None = None) -> EstimateLog:
    """Step `est` at every camera capture time. Lost frames become prediction-only steps.
    Over [t_{k-1}, t_k) the input is the latest command issued at or before t_{k-1}
    (minus the actuation delay the filter is told), as on the rig: the controller answers
    frame k-1 before frame k arrives."""
    n = len(run.cam_t)
    X = np.zeros((n, 6))
    P = np.zeros((n, 6, 6))
    T = np.zeros((n, 5))
    nis = np.full(n, np.nan)
    mode = np.full(n, np.nan)
    status: list[UpdateStatus] = []
    t_prev = None
    ci = 0
    u = np.zeros(2)
    for k in range(n):
        tk = float(run.cam_t[k])
        dt = 0.0 if t_prev is None else tk - t_prev
        t_ref = (t_prev if t_prev is not None else tk) - actuation_delay_s + 1e-9
        while ci < len(run.cmd_t) and run.cmd_t[ci] <= t_ref:
            ci += 1
        u = run.cmd_u[ci - 1] if ci > 0 else np.zeros(2)
        valid = run.cam_valid[k] if camera_mask is None else camera_mask[k]
        z = run.cam_z[k] if valid else None
        e = step(est, z, u, dt)
        tf = e.tyres
        X[k], P[k] = e.x, e.P
        T[k] = (tf.slip_angle_front, tf.slip_angle_rear, tf.Ffy, tf.Fry, tf.Frx)
        nis[k] = e.nis
        mode[k] = e.model_probability
        status.append(e.status)
        t_prev = tk
    return EstimateLog(run.cam_t.copy(), X, P, T, status, nis, {"model_probability": mode})


def run_pipeline(car: CarEstimator, run: SimRun, imu: bool = True, wheel: bool = True,
                 late_max_s: float = 0.0, seed: int = 0, horizon_steps: int = 0,
                 late_after_s: float = 0.05) -> EstimateLog:
    """Feed a run to a CarEstimator as the node gets it: commands, camera frames, IMU and wheel
    samples, each delivered at its arrival time. late_max_s > 0 delays every measurement by a
    uniform random 0..late_max_s, which shuffles their order (after late_after_s: the filter
starts from the same first frames in order). At every camera capture time an
    output is logged at its arrival, as the node publishes it (stamp: the newest state's time;
    a lost frame logs the state predicted to its time). Extras: the IMU bias estimate and, with
    horizon_steps, the horizon's predicted positions (steps 1..N); the slip ratio."""
    rng = np.random.default_rng(seed)
    events: list[tuple[float, int, int]] = []  # (arrival, order, index into items)
    items: list[tuple] = []

    def add(arrival: np.ndarray, kind: str, stamps: np.ndarray, values, order: int) -> None:
        delay = rng.uniform(0.0, late_max_s, len(stamps)) if late_max_s > 0 else 0.0
        delay = delay * (np.asarray(stamps) > late_after_s)
        for a, t, v in zip(np.asarray(arrival) + delay, stamps, values):
            events.append((float(a), order, len(items)))
            items.append((kind, float(t), v))

    valid = run.cam_valid
    add(run.cam_arrival[valid], "camera", run.cam_t[valid], run.cam_z[valid], 0)
    add(run.cam_arrival[~valid], "lost", run.cam_t[~valid], [None] * int((~valid).sum()), 0)
    if imu:
        add(run.imu_t, "imu", run.imu_t, run.imu, 0)
    if wheel and len(run.wheel_t):
        add(run.wheel_t, "wheel", run.wheel_t, run.wheel_omega, 0)
    for t, u in zip(run.cmd_t, run.cmd_u):  # from the controller's own clock: never late
        events.append((float(t), 1, len(items)))  # after the frame of the same instant
        items.append(("cmd", float(t), u))
    events.sort()
    T, X, P, TY, NIS, ST, BIAS, HOR, SR = [], [], [], [], [], [], [], [], []
    for arrival, _, i in events:
        kind, t, v = items[i]
        if kind == "cmd":
            car.on_command(t, float(v[0]), float(v[1]))
        elif kind == "imu":
            car.on_imu(t, float(v[0]), float(v[1]), float(v[2]))
        elif kind == "wheel":
            car.on_wheel(t, float(v))
        else:
            if kind == "camera":
                res = car.on_pose(t, v, now=arrival)
                e, stamp = res.estimate, res.stamp
            else:
                e, stamp = None, t
            if e is None:  # lost or rejected: the state predicted to the frame's time
                lost = car.on_lost_frame(t)
                if lost is None:
                    continue
                e, stamp = lost
            tf = e.tyres
            T.append(stamp)
            X.append(e.x)
            P.append(e.P)
            TY.append((tf.slip_angle_front, tf.slip_angle_rear, tf.Ffy, tf.Fry, tf.Frx))
            NIS.append(e.nis)
            ST.append(e.status)
            BIAS.append(e.imu_bias if e.imu_bias is not None else (np.nan,) * 3)
            SR.append((e.slip_ratio_rear, e.slip_ratio_rear_wheel))
            if horizon_steps:
                HOR.append(car.horizon(horizon_steps).x[1:, [0, 2]])
    extras = {"imu_bias": np.array(BIAS), "slip_ratio_rear": np.array(SR),
              "counters": car.counters}
    if horizon_steps:
        extras["horizon_xy"] = np.array(HOR)
    return EstimateLog(np.array(T), np.array(X), np.array(P), np.array(TY), ST, np.array(NIS),
                       extras)


METRICS = (
    "rmse_vx", "rmse_vy", "rmse_yaw_rate", "rmse_slip_front_deg", "rmse_slip_rear_deg",
    "rmse_Ffy", "rmse_Fry", "rmse_pos", "nees_mean", "nees_in_95", "diverged",
)
UNITS = {
    "rmse_vx": "m/s", "rmse_vy": "m/s", "rmse_yaw_rate": "rad/s", "rmse_slip_front_deg": "deg",
    "rmse_slip_rear_deg": "deg", "rmse_Ffy": "N", "rmse_Fry": "N", "rmse_pos": "m",
    "nees_mean": "-", "nees_in_95": "share", "diverged": "bool",
}


def state_errors(log: EstimateLog, run: SimRun) -> np.ndarray:
    """Estimate minus truth at the frame times, yaw error wrapped. [K, 6]"""
    return scoring.state_errors(log.x, run.x[run.truth_index(log.t)])


def score(log: EstimateLog, run: SimRun, warmup_s: float = 1.0,
          slip_min_speed_mps: float = scoring.SLIP_MIN_SPEED_MPS) -> dict[str, float]:
    """Accuracy and consistency after `warmup_s` (offline.scoring.rmse_table, NEES)."""
    idx = run.truth_index(log.t)
    keep = log.t >= warmup_s
    err = state_errors(log, run)[keep]
    ti = idx[keep]
    ref = np.stack([run.slip_angle_front[ti], run.slip_angle_rear[ti], run.Ffy[ti], run.Fry[ti],
                    run.Frx[ti]], axis=1)
    out = scoring.rmse_table(err, log.tyres[keep], ref, run.x[ti, 1], slip_min_speed_mps)
    nees = _nees(err, log.P[keep])
    lo, hi = chi2.ppf(0.025, 6), chi2.ppf(0.975, 6)
    finite = np.isfinite(nees)
    out["nees_mean"] = float(np.mean(nees[finite])) if finite.any() else math.nan
    out["nees_in_95"] = float(np.mean((nees >= lo) & (nees <= hi)))
    out["diverged"] = float(diverged(err, log.P[keep], log.t[keep]))
    return out


def _nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    try:
        sol = np.linalg.solve(P, err[..., None])[..., 0]
        return np.einsum("ki,ki->k", err, sol)
    except np.linalg.LinAlgError:
        out = np.full(len(err), np.nan)
        for k in range(len(err)):
            try:
                out[k] = err[k] @ np.linalg.solve(P[k], err[k])
            except np.linalg.LinAlgError:
                pass
        return out


def diverged(err: np.ndarray, P: np.ndarray, t: np.ndarray, n_sigma: float = 10.0,
             hold_s: float = 1.0) -> bool:
    """Any NaN, or some state's error above n_sigma standard deviations for more than hold_s."""
    if not (np.all(np.isfinite(err)) and np.all(np.isfinite(P))):
        return True
    sig = np.sqrt(np.maximum(np.einsum("kii->ki", P), 1e-300))
    bad = np.any(np.abs(err) > n_sigma * sig, axis=1)
    start = None
    for k in range(len(t)):
        if bad[k]:
            start = t[k] if start is None else start
            if t[k] - start > hold_s:
                return True
        else:
            start = None
    return False
