"""Run an estimator over a simulated run, frame by frame as the node would, and score it against
the simulator's ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.stats import chi2

from .estimate import Estimate, UpdateStatus
from .simulator import SimRun


class Estimator(Protocol):
    name: str

    def step(self, z: np.ndarray | None, u: np.ndarray, dt: float) -> Estimate: ...

    def reset(self) -> None: ...


@dataclass
class EstimateLog:
    t: np.ndarray  # frame capture times [s]
    x: np.ndarray  # [K, 6]
    P: np.ndarray  # [K, 6, 6]
    tyres: np.ndarray  # [K, 5]: slip_angle_front, slip_angle_rear, Ffy, Fry, Frx
    status: list[UpdateStatus]
    nis: np.ndarray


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
        e = est.step(z, u, dt)
        tf = e.tyres
        X[k], P[k] = e.x, e.P
        T[k] = (tf.slip_angle_front, tf.slip_angle_rear, tf.Ffy, tf.Fry, tf.Frx)
        nis[k] = e.nis
        status.append(e.status)
        t_prev = tk
    return EstimateLog(run.cam_t.copy(), X, P, T, status, nis)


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
    truth = run.x[run.truth_index(log.t)]
    err = log.x - truth
    err[:, 4] = (err[:, 4] + np.pi) % (2 * np.pi) - np.pi
    return err


def score(log: EstimateLog, run: SimRun, warmup_s: float = 1.0,
          slip_min_speed_mps: float = 0.3) -> dict[str, float]:
    """Accuracy and consistency after `warmup_s`. Slip-angle errors count where the true speed
    is at least slip_min_speed_mps: below it a slip angle is not defined to any useful degree."""
    idx = run.truth_index(log.t)
    keep = log.t >= warmup_s
    err = state_errors(log, run)[keep]
    tyres = log.tyres[keep]
    truth_idx = idx[keep]
    moving = np.abs(run.x[truth_idx, 1]) >= slip_min_speed_mps

    def rmse(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean(a**2))) if a.size else math.nan

    out = {
        "rmse_vx": rmse(err[:, 1]),
        "rmse_vy": rmse(err[:, 3]),
        "rmse_yaw_rate": rmse(err[:, 5]),
        "rmse_slip_front_deg": math.degrees(
            rmse((tyres[:, 0] - run.slip_angle_front[truth_idx])[moving])),
        "rmse_slip_rear_deg": math.degrees(
            rmse((tyres[:, 1] - run.slip_angle_rear[truth_idx])[moving])),
        "rmse_Ffy": rmse(tyres[:, 2] - run.Ffy[truth_idx]),
        "rmse_Fry": rmse(tyres[:, 3] - run.Fry[truth_idx]),
        "rmse_pos": rmse(np.hypot(err[:, 0], err[:, 2])),
    }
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
