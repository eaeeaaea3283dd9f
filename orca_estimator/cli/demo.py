"""`orca_demo`: simulate a run on the ORCA track, estimate it with the thesis EKF and the
Appendix A baseline, print the estimates as a table and write a plot.

    orca_demo [--scenario nominal] [--seed 0] [--params config/dnano.yaml] [--out out/demo.png]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.offline.plots import overview
from orca_estimator.sim.scenarios import SCENARIOS, make_scenario


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="nominal", choices=SCENARIOS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    ap.add_argument("--params", default=None, help="params YAML (default: config/dnano.yaml)")
    ap.add_argument("--every", type=float, default=0.5, help="table row every this many s")
    ap.add_argument("--out", default="out/demo.png", help="plot file")
    args = ap.parse_args(argv)

    params_path = Path(args.params) if args.params else default_params_path()
    params = load_params(params_path)
    scenario = make_scenario(args.scenario, args.seed, duration_s=args.duration)
    run = scenario.run(args.seed)
    print(f"simulated '{args.scenario}' (seed {args.seed}): {args.duration:.0f} s, "
          f"{int(run.cam_valid.sum())} camera frames; params {params_path}")
    logs = {
        "thesis EKF": run_estimator(ThesisEKF(params), run),
        "Appendix A": run_estimator(AppendixAFilter(params), run),
    }
    ekf = logs["thesis EKF"]
    idx = run.truth_index(ekf.t)

    header = (f"{'t':>5} {'vx':>6} {'vy':>7} {'r':>6} {'a_f':>6} {'a_r':>6} {'a_r*':>6} "
              f"{'Ffy':>7} {'Fry':>7} {'Frx':>7}")
    units = (f"{'s':>5} {'m/s':>6} {'m/s':>7} {'rad/s':>6} {'deg':>6} {'deg':>6} {'deg':>6} "
             f"{'N':>7} {'N':>7} {'N':>7}")
    print("\nThesis EKF estimates (a_r* = true rear slip angle, for comparison)")
    print(header)
    print(units)
    step = max(1, int(round(args.every / 0.01)))
    for k in range(0, len(ekf.t), step):
        x, ty = ekf.x[k], ekf.tyres[k]
        print(f"{ekf.t[k]:5.1f} {x[1]:6.3f} {x[3]:7.4f} {x[5]:6.2f} "
              f"{math.degrees(ty[0]):6.2f} {math.degrees(ty[1]):6.2f} "
              f"{math.degrees(run.slip_angle_rear[idx[k]]):6.2f} "
              f"{ty[2]:7.4f} {ty[3]:7.4f} {ty[4]:7.4f}")

    print("\nAccuracy against the simulator's truth (after 1 s)")
    print(f"{'estimator':12} {'vx m/s':>8} {'vy m/s':>8} {'r rad/s':>8} {'a_f deg':>8} "
          f"{'a_r deg':>8} {'Fry N':>8} {'NEES':>7}")
    for name, log in logs.items():
        m = score(log, run)
        print(f"{name:12} {m['rmse_vx']:8.4f} {m['rmse_vy']:8.4f} {m['rmse_yaw_rate']:8.3f} "
              f"{m['rmse_slip_front_deg']:8.2f} {m['rmse_slip_rear_deg']:8.2f} "
              f"{m['rmse_Fry']:8.4f} {m['nees_mean']:7.1f}")
    if not np.all(np.isfinite(ekf.x)):
        print("error: the EKF produced a non-finite estimate", file=sys.stderr)
        return 1
    out = overview(run, logs, scenario.driver.track, args.out)
    print(f"\nplot written to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
