"""What commands logged at 10 Hz cost the EKF, on the simulator: the same simulated runs
estimated with every command the driver sent (100 Hz, at its time) and with only the first
command of each 100 ms, held, as the DART logs record them (with and without the pipeline's
command_time_uncertainty_s). Yaw-rate and rear-slip RMSE against the simulator's truth, over
all frames after the first second and over the fifth with the largest yaw acceleration.

    python bench/command_sampling.py [--seeds 3] [--duration 20]

config/dnano.yaml, the camera only; the plant is the simulator's (Pacejka tyres).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

VARIANTS = (("every command", 0.0, 0.0), ("10 Hz, held", 0.1, 0.0),
            ("10 Hz, held, time uncertainty 0.05 s", 0.1, 0.05))


def sampled(cmd_t: np.ndarray, period: float) -> np.ndarray:
    """Indices of the first command in each period (all where period is 0)."""
    if period <= 0.0:
        return np.arange(len(cmd_t))
    return np.flatnonzero(np.diff(np.floor(cmd_t / period + 1e-9), prepend=-1.0) > 0)


def estimate(run, params, period: float, uncertainty: float) -> np.ndarray:
    """[K, 2] yaw rate and rear slip at each camera frame (NaN where none)."""
    car = CarEstimator(params, PipelineConfig(command_time_uncertainty_s=uncertainty))
    keep = sampled(run.cmd_t, period)
    lr, vx_min = params.vehicle.lr_m, params.filter.low_speed_vx_min_mps
    out = np.full((len(run.cam_t), 2), np.nan)
    j = 0
    for k, t in enumerate(run.cam_t):
        while j < len(keep) and run.cmd_t[keep[j]] < t:
            car.on_command(run.cmd_t[keep[j]], *run.cmd_u[keep[j]])
            j += 1
        if not run.cam_valid[k]:
            continue
        res = car.on_pose(t, run.cam_z[k])
        if res.estimate is not None:
            x = res.estimate.x
            out[k] = x[5], math.atan2(lr * x[5] - x[3], max(abs(x[1]), vx_min))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--scenarios", nargs="+", default=["nominal", "limit"])
    args = ap.parse_args()
    params = load_params(default_params_path())
    print(f"{args.seeds} seeds of {args.duration:g} s; means over seeds")
    print("| scenario | commands | yaw rate [rad/s] | in the top fifth of yaw accel [rad/s] | "
          "rear slip [deg] |")
    print("|---|---|---:|---:|---:|")
    for name in args.scenarios:
        scores = {v[0]: [] for v in VARIANTS}
        for seed in range(args.seeds):
            run = make_scenario(name, seed, duration_s=args.duration).run(seed)
            i = run.truth_index(run.cam_t)
            r, slip = run.x[i, 5], run.slip_angle_rear[i]
            r_dot = np.gradient(r, run.cam_t)
            moving = run.x[i, 1] > 0.3
            for label, period, uncertainty in VARIANTS:
                est = estimate(run, params, period, uncertainty)
                e_r, e_s = est[:, 0] - r, est[:, 1] - slip
                ok = (run.cam_t - run.cam_t[0] > 1.0) & np.isfinite(e_r)
                top = ok & (np.abs(r_dot) >= np.quantile(np.abs(r_dot[ok]), 0.8))
                scores[label].append((np.sqrt(np.mean(e_r[ok] ** 2)),
                                      np.sqrt(np.mean(e_r[top] ** 2)),
                                      math.degrees(np.sqrt(np.mean(e_s[ok & moving] ** 2)))))
        for label, rows in scores.items():
            m = np.mean(rows, axis=0)
            print(f"| {name} | {label} | {m[0]:.3f} | {m[1]:.3f} | {m[2]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
