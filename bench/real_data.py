"""The estimators on real recordings: the DART JetRacer's motion-capture runs.

    python bench/real_data.py [--data ../shared/data/dart] [--params config/dart_jetracer.yaml]
                              [--tuning car_1_2024-09-16_10_02_28] [--md out/real_data.md]

Each CSV log is imported with the column map that fits it (config/csv_dart.yaml or
config/csv_dart_2025.yaml, csv_import.fitting_map), then every run except the tuning run (on
which the params file's noise was chosen) is scored against the smoothing-derivative reference
(orca_estimator/eval/real_data.py): RMSE of vx, vy, yaw rate and rear slip for the EKF as the
params file configures it (camera only), the EKF with the IMU (and the encoder), the Appendix A
filter and causal differencing, and the 100 ms horizon against constant turn rate. Prints
markdown tables, the last one the goals' ratios per run (docs/real_data.md, "Against the
goals"): the EKF's RMSE over causal differencing's, over the better Appendix A's, the horizon
over CTRV's, and whether each goal is met. Any folder of logs in these layouts can be scored
(--data, --tuning none to score every run).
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
from orca_estimator.offline.csv_import import CsvImportError, import_fitting, load_maps
from orca_estimator.offline.pose_smoothing import WINDOW_S
from orca_estimator.pipeline import PipelineConfig

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rd.add_log_arguments(ap, ROOT)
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
    maps = load_maps(args.columns)
    lines = [f"params {args.params.name}; tuning run {args.tuning} (not scored); "
             f"reference: Savitzky-Golay, {rd.REFERENCE_WINDOW} frames at 100 Hz "
             f"({1e3 * WINDOW_S:.0f} ms), cubic", "",
             "| run | estimator | vx [m/s] | vy [m/s] | yaw rate [rad/s] | rear slip [deg] | "
             "max speed err [m/s] | resets |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    horizon = ["", "| run | EKF 100 ms horizon [mm] | CTRV from the same estimate [mm] | "
               "ratio | the start's own share [mm] | its ratio to CTRV |",
               "|---|---:|---:|---:|---:|---:|"]
    goals = ["", "| run | slip / diff | vy / diff | yaw rate / diff | slip / App. A | "
             "vy / App. A | yaw rate / App. A | horizon / CTRV | resets | worst speed err [m/s] "
             "| goals met |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    with tempfile.TemporaryDirectory() as tmp:
        for log in logs:
            if log.stem == args.tuning:
                continue
            bag = Path(tmp) / f"{log.stem}.mcap"
            run_name = log.stem[6:] if log.stem.startswith("car_") else log.stem  # "car_1_"
            try:
                import_fitting(log, maps, bag)
            except CsvImportError as exc:  # a broken log is reported, the others scored
                print(f"skipped: {exc}", file=sys.stderr)
                continue
            rec = rd.load(bag, params.marker)
            ref = rd.reference(rec, params)
            imu = params.replace(**{"sensors.imu_enabled": True})
            enc = imu.replace(**{"sensors.wheel_enabled": True})
            ekf = rd.run_estimator(rec, params, config, horizon=True)
            rows = {
                "EKF (params file)": _run(ekf),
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
            scores = {}
            for name, (states, resets) in rows.items():
                r = scores[name] = rd.rmse(states, ref, rec.t)
                lines.append(f"| {run_name} | {name} | {r['vx']:.4f} | {r['vy']:.4f} | "
                             f"{r['yaw_rate']:.4f} | {math.degrees(r['slip_rear']):.3f} | "
                             f"{r['max_speed_err']:.3f} | {resets} |")
            h, c, f = (float(np.sqrt(np.mean(e**2))) if len(e) else math.nan
                       for e in (ekf.horizon_err, ekf.ctrv_err, ekf.horizon_start_err))
            horizon.append(f"| {run_name} | {1e3 * h:.2f} | {1e3 * c:.2f} | {h / c:.2f} | "
                           f"{1e3 * f:.2f} | {f / c:.2f} |")
            goals.append(_goals_row(run_name, scores, h / c, ekf))
            print("\n".join(lines[-len(rows):]), flush=True)
    out = "\n".join(lines + horizon + goals)
    print(out)
    if args.md:
        args.md.write_text(out + "\n")
    return 0


def _goals_row(run: str, scores: dict[str, dict[str, float]], horizon_ratio: float,
               ekf: rd.EstimatorRun) -> str:
    """The goals for one run (docs/real_data.md): rear slip, vy and yaw rate at most 0.5x
    differencing's; slip and vy at most 0.8x Appendix A's and the yaw rate at most its (the
    better of its rows); no reset and no speed more than 1 m/s off; the horizon at most 0.7x
    CTRV's. A goal the run has nothing to score on (no frame above MOVING_MPS for the slip, a
    log too short for any) is "-" and left out of the count, not counted as missed."""
    e, d = scores["EKF (params file)"], scores["causal differencing"]
    base = {q: min(v[q] for k, v in scores.items() if k.startswith("Appendix A"))
            for q in ("slip_rear", "vy", "yaw_rate")}
    ratios = [e[q] / d[q] for q in ("slip_rear", "vy", "yaw_rate")]
    ratios += [e[q] / base[q] for q in ("slip_rear", "vy", "yaw_rate")]
    ratios.append(horizon_ratio)
    limits = (0.5, 0.5, 0.5, 0.8, 0.8, 1.0, 0.7)
    resets = _restarts(ekf)[0]
    met = [r <= lim for r, lim in zip(ratios, limits) if math.isfinite(r)]
    if math.isfinite(e["max_speed_err"]):
        met.append(resets == 0 and e["max_speed_err"] <= 1.0)
    unscored = len(limits) + 1 - len(met)
    cells = " | ".join(f"{r:.2f}" if math.isfinite(r) else "-" for r in ratios)
    return (f"| {run} | {cells} | {resets} | {e['max_speed_err']:.3f} | "
            f"{sum(met)} of {len(met)}" + (f" ({unscored} not scored)" if unscored else "")
            + " |")


def _restarts(run: rd.EstimatorRun) -> tuple[int, int, int]:
    """(the restarts that neither a tracking break nor the camera's loss explains, those after
    a tracking break, those after the camera was lost for longer than camera_timeout_s: by
    design, as restarting is the answer to both; eval/real_data.py)."""
    n = len(run.reinit_times)  # each restart once (a timeout while one waits is no other)
    k = min(run.resets_at_breaks, n)
    lost = min(run.resets_at_dropouts, n - k)
    return n - k - lost, k, lost


def _run(run: rd.EstimatorRun) -> tuple[np.ndarray, int | str]:
    """The states, and the restarts, those after a tracking break or a dropout apart."""
    n, k, lost = _restarts(run)
    apart = [f"+{k} at tracking breaks"] * bool(k) + [f"+{lost} after dropouts"] * bool(lost)
    return run.states, f"{n} ({', '.join(apart)})" if apart else n


if __name__ == "__main__":
    raise SystemExit(main())
