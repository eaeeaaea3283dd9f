"""The horizon's averaged one-step error (PipelineConfig.horizon_bias_tau_s): the 100 ms
horizon's position error with and without it.

    python bench/horizon_bias.py [--taus 0 0.3 1.0] [--seconds 12] [--dart]
    python bench/horizon_bias.py --dart --blend-taus 0 1 2 5   # horizon_blend_tau_s instead

Simulator: the limit and nominal scenarios (seed 3, a Pacejka plant), estimated with
config/dnano.yaml and with a mis-identified model (inertia 1.5x, rear cornering stiffness 0.7x,
a yaw disturbance state), camera only; RMS of the horizon end's distance from the true position
[mm]. --dart also sweeps tau on the DART tuning run (config/dart_jetracer.yaml,
car_1_2024-09-16_10_02_28, the shared recordings): the horizon's RMS error over constant turn
rate's, as bench/real_data.py scores it.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval import real_data as rd
from orca_estimator.eval.evaluation import run_pipeline
from orca_estimator.offline.csv_import import ColumnMap, import_csv
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

ROOT = Path(__file__).resolve().parents[1]
STEPS = 10


def sim_error(params, run, tau_s: float, field: str = "horizon_bias_tau_s") -> float:
    """RMS distance of the horizon's end from the true position [m]."""
    car = CarEstimator(params, dataclasses.replace(PipelineConfig(), **{field: tau_s}))
    log = run_pipeline(car, run, imu=False, wheel=False, horizon_steps=STEPS)
    ts = params.filter.ts_s
    keep = (log.t > 1.0) & (log.t + STEPS * ts < run.t[-1])
    truth = run.x[run.truth_index(log.t[keep] + STEPS * ts)][:, [0, 2]]
    err = np.hypot(*(log.extras["horizon_xy"][keep, -1] - truth).T)
    return float(np.sqrt(np.mean(err**2)))


def dart_ratio(rec, params, config: PipelineConfig, tau_s: float,
               field: str = "horizon_bias_tau_s") -> float:
    run = rd.run_estimator(rec, params, dataclasses.replace(config, **{field: tau_s}),
                           horizon=True)
    return float(np.sqrt(np.mean(run.horizon_err**2)) / np.sqrt(np.mean(run.ctrv_err**2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--taus", type=float, nargs="+", default=[0.0, 0.3, 1.0])
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--dart", action="store_true", help="also sweep the DART tuning run")
    ap.add_argument("--blend-taus", type=float, nargs="+",
                    help="sweep horizon_blend_tau_s (the blend with constant turn rate) instead")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared/data/dart")
    args = ap.parse_args()
    field = "horizon_bias_tau_s"
    if args.blend_taus:
        field, args.taus = "horizon_blend_tau_s", args.blend_taus
    params = load_params(default_params_path())
    wrong = params.replace(**{
        "vehicle.inertia_z_kg_m2": 1.5 * params.vehicle.inertia_z_kg_m2,
        "tyres.cornering_stiffness_rear_n_per_rad":
            0.7 * params.tyres.cornering_stiffness_rear_n_per_rad,
        "noise.disturbance_yaw_accel_std_rad_s2": 5.0})
    taus = " | ".join(f"{field} {t:g} s" for t in args.taus)
    print(f"| scenario | model | {taus} |")
    print("|---|---|" + "---:|" * len(args.taus))
    for scenario in ("limit", "nominal"):
        run = make_scenario(scenario, 3, duration_s=args.seconds).run(3)
        for label, p in (("dnano.yaml", params), ("mis-identified", wrong)):
            cells = " | ".join(f"{1e3 * sim_error(p, run, t, field):.2f}" for t in args.taus)
            print(f"| {scenario} | {label} | {cells} |")
    if args.dart:
        dart = ROOT / "config/dart_jetracer.yaml"
        dparams, config = load_params(dart), PipelineConfig.from_params_file(dart)
        with tempfile.TemporaryDirectory() as tmp:
            bag = Path(tmp) / "tuning.mcap"
            import_csv(args.data / "car_1_2024-09-16_10_02_28.csv",
                       ColumnMap.load(ROOT / "config/csv_dart.yaml"), bag)
            rec = rd.load(bag, dparams.marker)
        cells = " | ".join(f"{dart_ratio(rec, dparams, config, t, field):.3f}"
                           for t in args.taus)
        print(f"\n| DART tuning run, horizon / CTRV | {taus} |")
        print("|---|" + "---:|" * len(args.taus))
        print(f"| 10_02_28 | {cells} |")


if __name__ == "__main__":
    main()
