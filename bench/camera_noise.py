"""R tracked from the camera's noise (noise.camera_noise_tau_s, filters/adaptive_r.py): the
estimates with R fixed and tracked, on a camera as noisy as R and noisier.

    python bench/camera_noise.py [--factors 1 2 4] [--seconds 12] [--seeds 3 4]

Simulator (a Pacejka plant), the nominal and limit scenarios, config/dnano.yaml, camera only,
through the pipeline as the node runs it. The camera's noise is the simulator's (R) plus white
noise of (factor^2 - 1) R, so its std is factor x sqrt(R). RMSE against the simulator's truth,
the mean over the seeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval.evaluation import run_pipeline, score
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

METRICS = ("rmse_vx", "rmse_vy", "rmse_yaw_rate", "rmse_slip_rear_deg")


def noisier(run, params, factor: float, seed: int):
    """The run with the camera's noise std `factor` x sqrt(R) (the simulator's is sqrt(R))."""
    if factor <= 1.0:
        return run
    n = params.noise
    std = np.sqrt([n.r_px_m2, n.r_py_m2, n.r_yaw_rad2]) * math.sqrt(factor**2 - 1.0)
    extra = np.random.default_rng(1000 + seed).normal(0.0, 1.0, run.cam_z.shape) * std
    return dataclasses.replace(run, cam_z=run.cam_z + extra)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--factors", type=float, nargs="+", default=[1.0, 2.0, 4.0])
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4])
    args = ap.parse_args()
    params = load_params(default_params_path())
    print("| scenario | camera noise / sqrt(R) | filter | R | vx [m/s] | vy [m/s] | "
          "yaw rate [rad/s] | rear slip [deg] | R scale at the end (x, y, yaw) |")
    print("|---|---:|---|---|---:|---:|---:|---:|---|")
    for scenario in ("nominal", "limit"):
        runs = [make_scenario(scenario, s, duration_s=args.seconds).run(s) for s in args.seeds]
        for factor in args.factors:
            noisy = [noisier(r, params, factor, s) for r, s in zip(runs, args.seeds)]
            for name, imm in (("EKF", False), ("IMM", True)):
                for label, tau in (("fixed", 0.0), ("tracked", 1.0)):
                    p = params.replace(**{"filter.imm_enabled": imm,
                                          "noise.camera_noise_tau_s": tau})
                    scores, scale = [], ()
                    for run in noisy:
                        car = CarEstimator(p, PipelineConfig())
                        log = run_pipeline(car, run, imu=False, wheel=False)
                        scores.append(score(log, run))
                        scale = car.camera_noise_scale
                    m = {q: float(np.mean([s[q] for s in scores])) for q in METRICS}
                    print(f"| {scenario} | {factor:g} | {name} | {label} | {m['rmse_vx']:.4f} | "
                          f"{m['rmse_vy']:.4f} | {m['rmse_yaw_rate']:.3f} | "
                          f"{m['rmse_slip_rear_deg']:.3f} | "
                          f"{', '.join(f'{v:.1f}' for v in scale)} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
