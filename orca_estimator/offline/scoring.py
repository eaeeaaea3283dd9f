"""Errors of an estimate against a reference (a simulator's truth, a bag's truth topics, or a
smoothed motion-capture track), as RMSE per quantity. One implementation for the benchmarks and
the replay."""

from __future__ import annotations

import math

import numpy as np

SLIP_MIN_SPEED_MPS = 0.3  # below it a slip angle is not defined to any useful degree
RMSE_KEYS = ("rmse_vx", "rmse_vy", "rmse_yaw_rate", "rmse_slip_front_deg",
             "rmse_slip_rear_deg", "rmse_Ffy", "rmse_Fry", "rmse_pos")


def rmse(a: np.ndarray) -> float:
    """Root mean square; NaN for no samples."""
    return float(np.sqrt(np.mean(a**2))) if a.size else math.nan


def state_errors(x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """x - x_ref for states [Px, vx, Py, vy, psi, psi_dot] ([K, 6]), yaw error wrapped."""
    err = x - x_ref
    err[:, 4] = (err[:, 4] + np.pi) % (2 * np.pi) - np.pi
    return err


def rmse_table(err: np.ndarray, tyres: np.ndarray, tyres_ref: np.ndarray, speed_ref: np.ndarray,
               slip_min_speed_mps: float = SLIP_MIN_SPEED_MPS) -> dict[str, float]:
    """RMSE of each quantity. err: state errors [K, 6]; tyres, tyres_ref: [K, 5] slip angles
    [rad] front and rear, Ffy, Fry, Frx [N] (NaN where the reference has none); speed_ref: the
    reference vx [K]: slip angles count where |vx| >= slip_min_speed_mps."""
    moving = np.abs(speed_ref) >= slip_min_speed_mps
    d = tyres - tyres_ref
    ok = np.isfinite(tyres_ref)  # a NaN estimate must show in the score: only the reference's
    return {
        "rmse_vx": rmse(err[:, 1]),
        "rmse_vy": rmse(err[:, 3]),
        "rmse_yaw_rate": rmse(err[:, 5]),
        "rmse_slip_front_deg": math.degrees(rmse(d[moving & ok[:, 0], 0])),
        "rmse_slip_rear_deg": math.degrees(rmse(d[moving & ok[:, 1], 1])),
        "rmse_Ffy": rmse(d[ok[:, 2], 2]),
        "rmse_Fry": rmse(d[ok[:, 3], 3]),
        "rmse_pos": rmse(np.hypot(err[:, 0], err[:, 2])),
    }


def match_stamps(t: np.ndarray, t_ref: np.ndarray, tol_s: float = 1e-6) -> tuple[np.ndarray,
                                                                                  np.ndarray]:
    """Indices into t_ref of the reference sample with the same stamp as each t, and which
    t have one (within tol_s). t_ref sorted."""
    if not len(t_ref):
        return np.zeros(len(t), int), np.zeros(len(t), bool)
    j = np.clip(np.searchsorted(t_ref, t - tol_s), 0, len(t_ref) - 1)
    return j, np.abs(t_ref[j] - t) < tol_s
