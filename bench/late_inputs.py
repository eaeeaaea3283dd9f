"""Inputs that reach the estimator late relative to each other, as on a loaded PC: accuracy
against the simulator's truth (a Pacejka plant), and what the pipeline counted.

    python bench/late_inputs.py [--scenario drift] [--seeds 1 2 3] [--seconds 8]

Rows, each against the same run delivered in time order:
- the camera's frames delivered LAG s after the IMU's samples of the same time (a slow camera
  PC; DDS holding the camera's topic back), with the 200 Hz IMU fused;
- the frames of 3.0 to 6.4 s held back and delivered together at 6.4 s (DDS resending a lost
  reliable sample at its writer's next heartbeat), with the IMU;
- the commands delivered LATE s after their stamps (an MPC late on a loaded PC), camera only.

config/dnano.yaml; RMSE after the first second of the published estimates (each at its own
stamp) [mm, mm/s, rad/s, deg]; counters summed over the seeds. Runs on any tree whose pipeline
has the same inputs (counters it lacks print as "-"), so the same script measures a tree
before a change.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval.evaluation import run_pipeline
from orca_estimator.offline import scoring
from orca_estimator.pipeline import CarEstimator
from orca_estimator.sim.scenarios import make_scenario

COUNTERS = ("accepted", "rejected_out_of_order", "time_jumps", "divergences", "sensor_waited",
            "sensor_dropped", "commands_late", "command_reruns")


def _rmse(T: np.ndarray, X: np.ndarray, slip_rear: np.ndarray, run) -> list[float]:
    """Position, vx, yaw rate and rear slip RMSE after the first second."""
    keep = T > 1.0
    idx = run.truth_index(T[keep])
    e = scoring.state_errors(X[keep], run.x[idx])
    slip = np.degrees(slip_rear[keep] - run.slip_angle_rear[idx])
    return [1e3 * float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 2] ** 2))),
            1e3 * float(np.sqrt(np.mean(e[:, 1] ** 2))), float(np.sqrt(np.mean(e[:, 5] ** 2))),
            float(np.sqrt(np.mean(slip ** 2)))]


def _with_imu(params, run) -> tuple[list[float], CarEstimator]:
    car = CarEstimator(params)
    log = run_pipeline(car, run, wheel=False)
    return _rmse(log.t, log.x, log.tyres[:, 1], run), car


def _late_commands(params, run, late_s: float) -> tuple[list[float], CarEstimator]:
    events = sorted([(a, 0, k) for k, a in enumerate(run.cam_arrival) if run.cam_valid[k]]
                    + [(t + late_s, 1, k) for k, t in enumerate(run.cmd_t)])
    car = CarEstimator(params)
    T, X, S = [], [], []
    for _, kind, k in events:
        if kind:
            car.on_command(run.cmd_t[k], *run.cmd_u[k])
            continue
        res = car.on_pose(run.cam_t[k], run.cam_z[k])
        if res.estimate is not None:
            T.append(res.stamp)
            X.append(res.estimate.x)
            S.append(res.estimate.tyres.slip_angle_rear)
    return _rmse(np.array(T), np.array(X), np.array(S), run), car


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="drift")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--seconds", type=float, default=8.0)
    args = ap.parse_args()
    params = load_params(default_params_path())
    imu = params.replace(**{"sensors.imu_enabled": True})
    rows: dict[str, list] = {}

    def add(name: str, rmse: list[float], car: CarEstimator) -> None:
        acc, cnt = rows.setdefault(name, [[], {}])
        acc.append(rmse)
        for c in COUNTERS:
            if hasattr(car.counters, c):
                cnt[c] = cnt.get(c, 0) + getattr(car.counters, c)

    for seed in args.seeds:
        run = make_scenario(args.scenario, seed, duration_s=args.seconds).run(seed)
        for lag in (0.0, 0.05, 0.15, 0.4):
            behind = dataclasses.replace(run, cam_arrival=run.cam_arrival + lag)
            add(f"IMU; camera {lag:g} s behind", *_with_imu(imu, behind))
        arrival = run.cam_arrival.copy()
        held = (run.cam_t > 3.0) & (run.cam_t < min(6.4, args.seconds))
        arrival[held] = arrival[held].max()
        add("IMU; frames of 3.0-6.4 s held back", *_with_imu(
            imu, dataclasses.replace(run, cam_arrival=arrival)))
        for late in (0.0, 0.015, 0.03, 0.08):
            add(f"camera; commands {1e3 * late:g} ms late", *_late_commands(params, run, late))
    print(f"scenario {args.scenario}, seeds {args.seeds}, {args.seconds:g} s each; RMSE after "
          "1 s, the mean over the seeds; counters summed\n")
    print("| inputs | position [mm] | vx [mm/s] | yaw rate [rad/s] | rear slip [deg] | "
          + " | ".join(COUNTERS) + " |")
    print("|---|" + "---:|" * (4 + len(COUNTERS)))
    for name, (acc, cnt) in rows.items():
        m = np.mean(acc, axis=0)
        print(f"| {name} | {m[0]:.1f} | {m[1]:.1f} | {m[2]:.3f} | {m[3]:.2f} | "
              + " | ".join(str(cnt.get(c, "-")) for c in COUNTERS) + " |")


if __name__ == "__main__":
    main()
