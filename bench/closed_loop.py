"""The thesis' lap-time test (chapter 7.2) in closed loop: the same controller fed by the
Appendix A estimator, the thesis EKF and the truth, with the speed profile's lateral
acceleration raised step by step. Prints and writes docs/closed_loop.md.

    python bench/closed_loop.py [--from 4] [--to 12] [--step 1] [--seeds 1]
    python bench/closed_loop.py --controller mpc [--progress 100 200 300] [--seeds 1]

The controller (orca_estimator.eval.closed_loop.controller_config) is the track driver with yaw-rate
feedback and a rear-slip throttle limiter: it uses the estimator's yaw rate and slip angle, as
an MPC would. Flying laps (the second lap) on the simulated ORCA car; clean = the car's whole
width stayed inside the track edges.

--controller mpc drives with the MPCC (orca_estimator/control/mpcc.py, config/mpcc.yaml) and
sweeps its progress weight (mpc.q_progress) instead of the profile; it writes
docs/closed_loop_mpc.md, with the MPC's solve times (p50, p99, max over the run).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import subprocess
from pathlib import Path

import numpy as np

from orca_estimator.control.mpcc import Mpcc, MpccConfig, MpccDriver
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import default_params_path, load_params, load_section
from orca_estimator.eval.closed_loop import CONTROLLER, fastest_clean, run_lap
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.pipeline import CarEstimator
from orca_estimator.track import Track


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="a0", type=float, default=4.0)
    ap.add_argument("--to", dest="a1", type=float, default=12.0)
    ap.add_argument("--step", type=float, default=1.0)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--controller", choices=("stanley", "mpc"), default="stanley")
    ap.add_argument("--progress", type=float, nargs="*", default=[100.0, 200.0, 300.0],
                    help="with --controller mpc: the progress weights swept")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    mpc = args.controller == "mpc"
    args.out = args.out or ("docs/closed_loop_mpc.md" if mpc else "docs/closed_loop.md")
    p = load_params(default_params_path())
    imu = p.replace(**{"sensors.imu_enabled": True})
    estimators = {"Appendix A": lambda: AppendixAFilter(p), "thesis EKF": lambda: ThesisEKF(p),
                  "EKF + IMU": lambda: CarEstimator(imu), "ground truth": None}
    steps = (np.array(args.progress) if mpc else np.arange(args.a0, args.a1 + 1e-9, args.step))
    cfg = MpccConfig.from_flat(load_section(Path(__file__).resolve().parents[1] / "config"
                                            / "mpcc.yaml", "mpc_node"))

    def driver(q_progress: float):
        c = dataclasses.replace(cfg, q_progress=q_progress)
        return lambda: MpccDriver(Mpcc(SingleTrackModel(p), Track.orca(), c))

    results = []
    for name, make in estimators.items():
        for a in steps:
            for seed in range(args.seeds):
                results.append(run_lap(make, float(a), seed, name=name,
                                       make_driver=driver(float(a)) if mpc else None))
    best = fastest_clean(results)
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip() or "unknown"
    setting = "mpc.q_progress" if mpc else "a_lat profile [m/s^2]"
    if mpc:
        how = (f"`python bench/closed_loop.py --controller mpc --progress "
               f"{' '.join(f'{v:g}' for v in args.progress)} --seeds {args.seeds}` on commit "
               f"`{rev}`. Controller: the MPCC, config/mpcc.yaml but for mpc.q_progress; "
               "flying lap; camera noise as in the thesis.")
    else:
        how = (f"`python bench/closed_loop.py --from {args.a0:g} --to {args.a1:g} --step "
               f"{args.step:g} --seeds {args.seeds}` on commit `{rev}`. Controller: track "
               f"driver with {CONTROLLER}; flying lap; camera noise as in the thesis.")
    lines = ["# Closed-loop lap-time test (thesis chapter 7.2)" + (", MPCC" if mpc else ""),
             "", how, "",
             f"| estimator | {setting} | seed | lap time [s] | clean "
             "| worst excursion [mm] | max rear slip [deg] | solve p50 / p99 / max [ms] |",
             "|---|---:|---:|---:|---|---:|---:|---|"]
    for r, seed in zip(results, [s for _ in estimators for _ in steps
                                 for s in range(args.seeds)]):
        lap = "-" if math.isnan(r.lap_time_s) else f"{r.lap_time_s:.2f}"
        lines.append(f"| {r.estimator} | {r.a_lat:g} | {seed} | {lap} | "
                     f"{'yes' if r.clean else 'no'} | {1e3 * max(0.0, r.max_offset_m):.0f} | "
                     f"{r.max_rear_slip_deg:.1f} | "
                     + (" / ".join(f"{v:.1f}" for v in r.solve_ms) if r.solve_ms else "-")
                     + " |")
    lines += ["", "## Fastest clean lap", "", f"| estimator | lap time [s] | at {setting} |",
              "|---|---:|---:|"]
    for name, r in best.items():
        lines.append(f"| {name} | {r.lap_time_s:.2f} | {r.a_lat:g} |" if r else
                     f"| {name} | none clean | |")
    b, e, g = (best.get(k) for k in ("Appendix A", "thesis EKF", "ground truth"))
    if b and e and g:
        gain = 100 * (1 - e.lap_time_s / b.lap_time_s)
        gap = 100 * (e.lap_time_s / g.lap_time_s - 1)
        goals = ("8 %", "within 3 %") if mpc else ("10 %", "within 5 %")
        lines += ["", f"EKF vs baseline: {gain:.1f} % faster (goal: {goals[0]}); EKF vs ground "
                  f"truth: {gap:+.1f} % (goal: {goals[1]}). Thesis, on the rig: 8.738 s -> "
                  "7.605 s (13 %)."]
        i = best.get("EKF + IMU")
        if i:
            lines += ["", f"EKF + IMU (200 Hz, biased; the node's pipeline) vs baseline: "
                      f"{100 * (1 - i.lap_time_s / b.lap_time_s):.1f} % faster; vs ground "
                      f"truth: {100 * (i.lap_time_s / g.lap_time_s - 1):+.1f} %."]
    text = "\n".join(lines) + "\n"
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
