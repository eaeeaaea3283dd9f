"""Where the EKF's yaw-rate error lies on the real runs: the frames binned by the car's yaw
acceleration (the reference's), the EKF's RMSE and causal differencing's in each bin, the
bins' share of the EKF's squared error, and a least-squares fit of the error to the yaw
acceleration (a lag of the estimate would show as tau = -error / yaw acceleration).

    python bench/yaw_rate_transients.py [--data DIR] [--params FILE] [--tuning RUN]

Bins: the calmest half of the frames, then the quantiles 0.5 to 0.8, 0.8 to 0.95, the top 5 %.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
from pathlib import Path

import numpy as np

from orca_estimator.core.params import load_params
from orca_estimator.eval import real_data as rd
from orca_estimator.offline.csv_import import import_fitting, load_maps
from orca_estimator.pipeline import PipelineConfig

ROOT = Path(__file__).resolve().parents[1]

QUANTILES = (0.0, 0.5, 0.8, 0.95, 1.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rd.add_log_arguments(ap, ROOT)
    args = ap.parse_args()
    params = load_params(args.params)
    config = PipelineConfig.from_params_file(args.params)
    maps = load_maps(args.columns)
    print("| run | |yaw accel| [rad/s^2] | frames | EKF [rad/s] | differencing [rad/s] | "
          "ratio | share of the EKF's squared error |")
    print("|---|---|---:|---:|---:|---:|---:|")
    fits = []
    for log in sorted(args.data.glob("*.csv")):
        if log.stem == args.tuning:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            bag = Path(tmp) / "run.mcap"
            import_fitting(log, maps, bag)
            rec = rd.load(bag, params.marker)
        name = log.stem[6:] if log.stem.startswith("car_") else log.stem
        ref = rd.reference(rec, params)
        ekf = rd.run_estimator(rec, params, config).states
        diff = rd.causal_difference(rec, params)
        t = rec.t
        ok = ((t - t[0] >= rd.WARMUP_S) & np.all(np.isfinite(ekf), axis=1)
              & np.all(np.isfinite(ref), axis=1) & np.all(np.isfinite(diff), axis=1))
        r_dot = np.gradient(ref[:, 2], t)
        e, d = ekf[:, 2] - ref[:, 2], diff[:, 2] - ref[:, 2]
        total = float(np.sum(e[ok] ** 2))
        edges = np.quantile(np.abs(r_dot[ok]), QUANTILES)
        for lo, hi in itertools.pairwise(edges):
            sel = ok & (np.abs(r_dot) >= lo) & (np.abs(r_dot) <= hi)
            re, rdf = (float(np.sqrt(np.mean(v[sel] ** 2))) for v in (e, d))
            print(f"| {name} | {lo:.2f} to {hi:.2f} | {int(sel.sum())} | {re:.4f} | {rdf:.4f} | "
                  f"{re / rdf:.2f} | {np.sum(e[sel] ** 2) / total:.2f} |")
        A = np.c_[-r_dot[ok], np.ones(int(ok.sum()))]
        coef, *_ = np.linalg.lstsq(A, e[ok], rcond=None)
        rest = e[ok] - A @ coef
        fits.append(f"| {name} | {1e3 * coef[0]:.1f} | {np.sqrt(np.mean(e[ok] ** 2)):.4f} | "
                    f"{np.sqrt(np.mean(rest ** 2)):.4f} |")
    print("\n| run | lag fit tau [ms] | EKF yaw-rate RMSE [rad/s] | with the fit removed |")
    print("|---|---:|---:|---:|")
    print("\n".join(fits))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
