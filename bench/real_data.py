"""The estimators on real recordings: the DART JetRacer's motion-capture runs.

    python bench/real_data.py [--data ../shared/data/dart] [--params config/dart_jetracer.yaml]
                              [--tuning car_1_2024-09-16_10_02_28] [--md out/real_data.md]

Each CSV log is imported (config/csv_dart.yaml), then every run except the tuning run (on
which the params file's noise was chosen) is scored against the smoothing-derivative reference
(orca_estimator/eval/real_data.py): RMSE of vx, vy, yaw rate and rear slip for the EKF as the
params file configures it (camera only), the EKF with the IMU (and the encoder), the Appendix A
filter and causal differencing, and the 100 ms horizon against constant turn rate. Prints
markdown tables.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from orca_estimator.core.params import load_params
from orca_estimator.eval import real_data as rd
from orca_estimator.offline.csv_import import ColumnMap, import_csv
from orca_estimator.pipeline import PipelineConfig

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared/data/dart")
    ap.add_argument("--params", type=Path, default=ROOT / "config/dart_jetracer.yaml")
    ap.add_argument("--columns", type=Path, default=ROOT / "config/csv_dart.yaml")
    ap.add_argument("--tuning", default="car_1_2024-09-16_10_02_28")
    ap.add_argument("--md", type=Path, default=None, help="also write the tables here")
    ap.add_argument("--baseline-r-yaw", type=float, default=None, metavar="RAD2",
                    help="also score Appendix A with this camera yaw R and no wobble (the R "
                         "that suits a filter taking the ringing as white noise)")
    args = ap.parse_args()
    logs = sorted(args.data.glob("*.csv"))
    if not logs:
        print(f"no CSV logs in {args.data}", file=sys.stderr)
        return 2
    params = load_params(args.params)
    config = PipelineConfig.from_params_file(args.params)
    cmap = ColumnMap.load(args.columns)
    lines = [f"params {args.params.name}; tuning run {args.tuning} (not scored); "
             f"reference: Savitzky-Golay, {rd.REFERENCE_WINDOW} frames, cubic", "",
             "| run | estimator | vx [m/s] | vy [m/s] | yaw rate [rad/s] | rear slip [deg] | "
             "max speed err [m/s] | resets |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    horizon = ["", "| run | EKF 100 ms horizon [mm] | CTRV from the same estimate [mm] | "
               "ratio |", "|---|---:|---:|---:|"]
    with tempfile.TemporaryDirectory() as tmp:
        for log in logs:
            if log.stem == args.tuning:
                continue
            bag = Path(tmp) / f"{log.stem}.mcap"
            import_csv(log, cmap, bag)
            rec = rd.load(bag, params.marker)
            ref = rd.reference(rec, params)
            imu = params.replace(**{"sensors.imu_enabled": True})
            enc = imu.replace(**{"sensors.wheel_enabled": True})
            ekf = rd.run_estimator(rec, params, config, horizon=True)
            rows = {
                "EKF (params file)": (ekf.states, ekf.resets + ekf.divergences),
                "EKF + IMU": _run(rd.run_estimator(rec, imu, config)),
                "EKF + IMU + encoder": _run(rd.run_estimator(rec, enc, config)),
                "Appendix A": _run(rd.run_estimator(rec, params, config, baseline=True)),
            }
            if args.baseline_r_yaw is not None:
                white = params.replace(**{"noise.r_yaw_rad2": args.baseline_r_yaw,
                                          "marker.wobble_std_m": 0.0,
                                          "marker.wobble_std_rad": 0.0})
                rows[f"Appendix A, yaw R {args.baseline_r_yaw:g}"] = _run(
                    rd.run_estimator(rec, white, config, baseline=True))
            rows |= {
                "causal differencing": (rd.causal_difference(rec, params), 0),
            }
            for name, (states, resets) in rows.items():
                r = rd.rmse(states, ref, rec.t)
                lines.append(f"| {log.stem[6:]} | {name} | {r['vx']:.4f} | {r['vy']:.4f} | "
                             f"{r['yaw_rate']:.4f} | {math.degrees(r['slip_rear']):.3f} | "
                             f"{r['max_speed_err']:.3f} | {resets} |")
            h = float(np.sqrt(np.mean(ekf.horizon_err**2)))
            c = float(np.sqrt(np.mean(ekf.ctrv_err**2)))
            horizon.append(f"| {log.stem[6:]} | {1e3 * h:.2f} | {1e3 * c:.2f} | {h / c:.2f} |")
            print("\n".join(lines[-len(rows):]), flush=True)
    out = "\n".join(lines + horizon)
    print(out)
    if args.md:
        args.md.write_text(out + "\n")
    return 0


def _run(run: rd.EstimatorRun) -> tuple[np.ndarray, int]:
    return run.states, run.resets + run.divergences


if __name__ == "__main__":
    raise SystemExit(main())
