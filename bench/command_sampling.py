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
import dataclasses
import math

import numpy as np

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval.evaluation import run_pipeline
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

VARIANTS = (("every command", 0.0, 0.0), ("10 Hz, held", 0.1, 0.0),
            ("10 Hz, held, time uncertainty 0.05 s", 0.1, 0.05))


def sampled(cmd_t: np.ndarray, period: float) -> np.ndarray:
    """Indices of the first command in each period (all where period is 0)."""
    if period <= 0.0:
        return np.arange(len(cmd_t))
    return np.flatnonzero(np.diff(np.floor(cmd_t / period + 1e-9), prepend=-1.0) > 0)


def estimate(run, params, period: float, uncertainty: float):
    """The pipeline's log over the run, as the node gets it, with only the sampled commands."""
    keep = sampled(run.cmd_t, period)
    car = CarEstimator(params, PipelineConfig(command_time_uncertainty_s=uncertainty))
    return run_pipeline(car, dataclasses.replace(run, cmd_t=run.cmd_t[keep],
                                                 cmd_u=run.cmd_u[keep]), imu=False, wheel=False)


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
            for label, period, uncertainty in VARIANTS:
                log = estimate(run, params, period, uncertainty)
                i = run.truth_index(log.t)
                r = run.x[i, 5]
                r_dot = np.gradient(r, log.t)
                e_r = log.x[:, 5] - r
                e_s = log.tyres[:, 1] - run.slip_angle_rear[i]
                ok = log.t - run.cam_t[0] > 1.0
                moving = ok & (run.x[i, 1] > 0.3)
                top = ok & (np.abs(r_dot) >= np.quantile(np.abs(r_dot[ok]), 0.8))
                scores[label].append((np.sqrt(np.mean(e_r[ok] ** 2)),
                                      np.sqrt(np.mean(e_r[top] ** 2)),
                                      math.degrees(np.sqrt(np.mean(e_s[moving] ** 2)))))
        for label, rows in scores.items():
            m = np.mean(rows, axis=0)
            print(f"| {name} | {label} | {m[0]:.3f} | {m[1]:.3f} | {m[2]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
