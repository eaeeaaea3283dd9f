"""Choose a params file's noise on one real run (the tuning run), never on the scored ones.

    python tools/tune_real_noise.py [--params config/dart_jetracer.yaml]
        [--run car_1_2024-09-16_10_02_28] [--seconds 150] [--keys SECTION.NAME ...]

A coordinate search, two sweeps, each key times 1/4 and 4: the objective is the mean of the
EKF's RMSE over causal differencing's for vx, vy, yaw rate and rear slip (every state
bench/real_data.py scores: a search that leaves one out trades it away), against the smoothing
reference of the first --seconds of the run (eval/real_data.py). A trial that resets is never
taken. Prints every trial and the chosen values; bench/real_data.py then scores the other runs.

--delays D [D ...] scores the pipeline's actuation_delay_s on that grid instead (the same
objective, and the 100 ms horizon over constant turn rate's beside it): orca_identify fits the
delay that best predicts the poses open loop, and a filter that corrects every frame may do best
at another (docs/real_data.md, "The servo's lag").
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from orca_estimator.core.params import load_params, to_flat
from orca_estimator.eval import real_data as rd
from orca_estimator.offline.csv_import import SHIPPED_MAPS, import_fitting, load_maps
from orca_estimator.pipeline import PipelineConfig

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("noise.q_vy_m2_s2", "noise.q_yaw_rate_rad2_s2", "noise.r_yaw_rad2", "noise.q_vx_m2_s2",
        "filter.imm_sigma_accel_x_mps2", "filter.imm_sigma_accel_y_mps2",
        "filter.imm_sigma_yaw_accel_rad_s2",
        "noise.disturbance_accel_x_std_mps2", "noise.disturbance_accel_y_std_mps2",
        "noise.disturbance_yaw_accel_std_rad_s2")  # the last three: only where the file sets them


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", type=Path, default=ROOT / "config/dart_jetracer.yaml")
    ap.add_argument("--columns", type=Path, nargs="+", metavar="MAP",
                    default=[ROOT / "config" / name for name in SHIPPED_MAPS])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared/data/dart")
    ap.add_argument("--run", default="car_1_2024-09-16_10_02_28")
    ap.add_argument("--seconds", type=float, default=150.0)
    ap.add_argument("--keys", nargs="+", default=list(KEYS), metavar="SECTION.NAME",
                    help="search only these (default: all of the list above)")
    ap.add_argument("--delays", type=float, nargs="+", metavar="S",
                    help="score these actuation delays [s] instead of searching the noise")
    args = ap.parse_args()
    params = load_params(args.params)
    config = PipelineConfig.from_params_file(args.params)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "tuning.mcap"
        import_fitting(args.data / f"{args.run}.csv", load_maps(args.columns), bag)
        rec = rd.load(bag, params.marker)
    keep = rec.t - rec.t[0] <= args.seconds
    end_ns = int((rec.t[0] + args.seconds + 1.0) * 1e9)
    rec = rd.Recording(rec.t[keep], rec.z[keep], rec.cog[keep],
                       [m for m in rec.messages if m.log_time_ns <= end_ns])
    ref = rd.reference(rec, params)
    diff = rd.rmse(rd.causal_difference(rec, params), ref, rec.t)

    def ratios_of(run: rd.EstimatorRun) -> list[float]:
        e = rd.rmse(run.states, ref, rec.t)
        return [e[k] / diff[k] for k in ("vx", "vy", "yaw_rate", "slip_rear")]

    def score(values: dict) -> tuple[float, int]:
        run = rd.run_estimator(rec, params.replace(**values), config)
        ratios = ratios_of(run)
        print(f"  {values}: ratios {np.round(ratios, 3)}, resets {run.resets}", flush=True)
        return float(np.mean(ratios)), run.resets + run.divergences

    if args.delays:
        print("| actuation_delay_s [s] | mean ratio to differencing | yaw rate over differencing "
              "| horizon over CTRV | resets |")
        print("|---:|---:|---:|---:|---:|")
        for delay in args.delays:
            cfg = dataclasses.replace(config, actuation_delay_s=delay)
            run = rd.run_estimator(rec, params, cfg, horizon=True)
            ratios = ratios_of(run)
            h = float(np.sqrt(np.mean(run.horizon_err**2) / np.mean(run.ctrv_err**2)))
            print(f"| {delay:g} | {np.mean(ratios):.4f} | {ratios[2]:.3f} | {h:.3f} | "
                  f"{run.resets} |", flush=True)
        return
    flat = to_flat(params)
    cur = {k: float(flat[k]) for k in args.keys if float(flat[k]) > 0.0}
    best, _ = score(cur)
    for _ in range(2):
        for k in list(cur):
            for factor in (0.25, 4.0):
                trial = {**cur, k: cur[k] * factor}
                s, resets = score(trial)
                if s < best - 1e-4 and resets == 0:
                    best, cur = s, trial
    print(f"chosen (objective {best:.4f}):")
    for k, v in cur.items():
        print(f"  {k}: {v:.3g}")


if __name__ == "__main__":
    main()
