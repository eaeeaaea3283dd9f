"""The thesis' lap-time test (chapter 7.2) in closed loop: the same controller fed by the
Appendix A estimator, the thesis EKF and the truth, with the speed profile's lateral
acceleration raised step by step. Prints and writes docs/closed_loop.md.

    python bench/closed_loop.py [--from 4] [--to 12] [--step 1] [--seeds 1]
    python bench/closed_loop.py --controller mpc [--progress 100 150 200 250] [--seeds 6]
        [--laps 5] [--jobs 2]

The controller (orca_estimator.eval.closed_loop.controller_config) is the track driver with yaw-rate
feedback and a rear-slip throttle limiter: it uses the estimator's yaw rate and slip angle, as
an MPC would. Flying laps (the second lap) on the simulated ORCA car; clean = the car's whole
width stayed inside the track edges.

--controller mpc drives with the MPCC (orca_estimator/control/mpcc.py, config/mpcc.yaml) and
sweeps its progress weight (mpc.q_progress) instead of the profile. The MPC's closed loop is
chaotic (a tenth of a millimetre of camera noise changes the line a lap later), so each seed
starts elsewhere on the track with its own noise and drives `--laps` laps; every flying lap is
scored. An estimator's figure is the median clean lap at its fastest *reliable* setting: at
least 90 % of the flying laps clean and no run stopped. It writes docs/closed_loop_mpc.md, with
the MPC's solve times (p50: median of the runs'; p99 and max: the largest of the runs').
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import subprocess
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from orca_estimator.control.mpcc import Mpcc, MpccConfig, MpccDriver
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import default_params_path, load_params, load_section
from orca_estimator.eval.closed_loop import CONTROLLER, LapResult, fastest_clean, run_lap
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.pipeline import CarEstimator
from orca_estimator.track import Track

RELIABLE_SHARE = 0.9  # of the flying laps clean, and no run stopped
CONFIG = Path(__file__).resolve().parents[1] / "config" / "mpcc.yaml"


def _params():
    p = load_params(default_params_path())
    return p, p.replace(**{"sensors.imu_enabled": True})


def _estimators(p, imu):
    return {"Appendix A": lambda: AppendixAFilter(p), "thesis EKF": lambda: ThesisEKF(p),
            "EKF + IMU": lambda: CarEstimator(imu), "ground truth": None}


def _mpc_run(job: tuple[str, float, int, int]) -> LapResult:
    """One seed of one estimator at one progress weight (a worker process)."""
    name, q_progress, seed, laps = job
    p, imu = _params()
    track = Track.orca()
    c = dataclasses.replace(_mpc_config(), q_progress=q_progress)
    start = (seed * 0.381966) % 1.0 * track.length  # golden-ratio spacing of the starts
    return run_lap(_estimators(p, imu)[name], q_progress, seed, track, laps=laps,
                   timeout_s=15.0 * laps, name=name, start_s=start,
                   make_driver=lambda: MpccDriver(Mpcc(SingleTrackModel(p), track, c)))


def _mpc_config() -> MpccConfig:
    return MpccConfig.from_flat(load_section(CONFIG, "mpc_node"))


def _mpc_main(args, rev: str) -> str:
    names = list(_estimators(*_params()))
    cfg = _mpc_config()
    jobs = [(n, float(q), s, args.laps) for n in names for q in args.progress
            for s in range(args.seeds)]
    with ProcessPoolExecutor(args.jobs) as ex:
        runs = list(ex.map(_mpc_run, jobs))
    # solve times from parallel runs share the cores: time one run alone at the default weight
    alone = _mpc_run(("ground truth", cfg.q_progress, 0, 3)).solve_ms
    flying = args.laps - 1
    lines = ["# Closed-loop lap-time test (thesis chapter 7.2), MPCC", "",
             f"`python bench/closed_loop.py --controller mpc --progress "
             f"{' '.join(f'{v:g}' for v in args.progress)} --seeds {args.seeds} --laps "
             f"{args.laps}` on commit `{rev}`. The MPCC with config/mpcc.yaml but for "
             f"mpc.q_progress; camera noise as in the thesis; per estimator and weight "
             f"{args.seeds} runs from spread starts, {flying} flying laps each. Clean: the "
             "car's whole width inside the track for the whole lap. Reliable: at least "
             f"{RELIABLE_SHARE:.0%} of the laps clean and no run stopped.", "",
             "| estimator | mpc.q_progress | clean laps | runs stopped | median clean lap [s] "
             "| fastest clean lap [s] | worst excursion [mm] | solve p50 / p99 / max [ms] "
             f"({args.jobs} runs at a time) |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    summary = {}
    for n in names:
        best_reliable, fastest = None, None
        for q in args.progress:
            rs = [r for r in runs if r.estimator == n and r.a_lat == q]
            laps = [lap for r in rs for lap in r.laps]
            clean = sorted(lap.time_s for lap in laps if lap.clean)
            stopped = sum(r.spun for r in rs)
            total = flying * len(rs)
            med = float(np.median(clean)) if clean else math.nan
            worst = max((lap.max_offset_m for lap in laps), default=0.0)
            sm = [r.solve_ms for r in rs if r.solve_ms]
            solve = (f"{np.median([m[0] for m in sm]):.1f} / {max(m[1] for m in sm):.1f} / "
                     f"{max(m[2] for m in sm):.1f}") if sm else "-"
            lines.append(f"| {n} | {q:g} | {len(clean)}/{total} | {stopped} | "
                         + (f"{med:.2f}" if clean else "-") + " | "
                         + (f"{clean[0]:.2f}" if clean else "-")
                         + f" | {1e3 * worst:.0f} | {solve} |")
            if clean and (fastest is None or clean[0] < fastest[0]):
                fastest = (clean[0], q)
            if (stopped == 0 and len(clean) >= RELIABLE_SHARE * total
                    and (best_reliable is None or med < best_reliable[0])):
                best_reliable = (med, q, len(clean), total)
        summary[n] = (best_reliable, fastest)
    lines += ["", "## Per estimator", "",
              "| estimator | median clean lap at its fastest reliable weight [s] | at "
              "mpc.q_progress | fastest clean lap of all [s] | at mpc.q_progress |",
              "|---|---:|---:|---:|---:|"]
    for n, (rel, fast) in summary.items():
        lines.append(f"| {n} | " + (f"{rel[0]:.2f} | {rel[1]:g}" if rel else "none | ")
                     + " | " + (f"{fast[0]:.2f} | {fast[1]:g}" if fast else "none | ") + " |")
    (b, _), (e, ef), (g, gf) = (summary[k] for k in ("Appendix A", "thesis EKF",
                                                      "ground truth"))
    if b and e and g:
        lines += ["", f"Median at the reliable weight: the EKF is "
                  f"{100 * (1 - e[0] / b[0]):.1f} % faster than Appendix A (goal: 8 %), and "
                  f"{100 * (e[0] / g[0] - 1):+.1f} % against the truth (goal: within 3 %)."]
    if ef and gf:
        lines += ["", f"Fastest clean laps: truth {gf[0]:.2f} s (goal: 9.35 s or less), EKF "
                  f"{ef[0]:.2f} s ({100 * (ef[0] / gf[0] - 1):+.1f} % against the truth)."]
    if alone:
        lines += ["", f"Solve times of one run alone on the machine (the truth, mpc.q_progress "
                  f"{cfg.q_progress:g}, 2 flying laps): p50 {alone[0]:.1f} ms, p99 "
                  f"{alone[1]:.1f} ms, max {alone[2]:.1f} ms; the control period is "
                  f"{1e3 * cfg.ts_s:g} ms."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="a0", type=float, default=4.0)
    ap.add_argument("--to", dest="a1", type=float, default=12.0)
    ap.add_argument("--step", type=float, default=1.0)
    ap.add_argument("--seeds", type=int, default=None,
                    help="runs per setting (default: 1, with --controller mpc 6)")
    ap.add_argument("--laps", type=int, default=5, help="with --controller mpc: laps per run")
    ap.add_argument("--jobs", type=int, default=2, help="with --controller mpc: processes")
    ap.add_argument("--controller", choices=("stanley", "mpc"), default="stanley")
    ap.add_argument("--progress", type=float, nargs="*", default=[100.0, 150.0, 200.0, 250.0],
                    help="with --controller mpc: the progress weights swept")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    mpc = args.controller == "mpc"
    args.out = args.out or ("docs/closed_loop_mpc.md" if mpc else "docs/closed_loop.md")
    args.seeds = args.seeds or (6 if mpc else 1)
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip() or "unknown"
    if mpc:
        text = _mpc_main(args, rev)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
        print(text)
        return
    estimators = _estimators(*_params())
    steps = np.arange(args.a0, args.a1 + 1e-9, args.step)
    results = []
    for name, make in estimators.items():
        for a in steps:
            for seed in range(args.seeds):
                results.append(run_lap(make, float(a), seed, name=name))
    best = fastest_clean(results)
    setting = "a_lat profile [m/s^2]"
    how = (f"`python bench/closed_loop.py --from {args.a0:g} --to {args.a1:g} --step "
           f"{args.step:g} --seeds {args.seeds}` on commit `{rev}`. Controller: track "
           f"driver with {CONTROLLER}; flying lap; camera noise as in the thesis.")
    lines = ["# Closed-loop lap-time test (thesis chapter 7.2)", "", how, "",
             f"| estimator | {setting} | seed | lap time [s] | clean "
             "| worst excursion [mm] | max rear slip [deg] |",
             "|---|---:|---:|---:|---|---:|---:|"]
    for r, seed in zip(results, [s for _ in estimators for _ in steps
                                 for s in range(args.seeds)]):
        lap = "-" if math.isnan(r.lap_time_s) else f"{r.lap_time_s:.2f}"
        lines.append(f"| {r.estimator} | {r.a_lat:g} | {seed} | {lap} | "
                     f"{'yes' if r.clean else 'no'} | {1e3 * max(0.0, r.max_offset_m):.0f} | "
                     f"{r.max_rear_slip_deg:.1f} |")
    lines += ["", "## Fastest clean lap", "", f"| estimator | lap time [s] | at {setting} |",
              "|---|---:|---:|"]
    for name, r in best.items():
        lines.append(f"| {name} | {r.lap_time_s:.2f} | {r.a_lat:g} |" if r else
                     f"| {name} | none clean | |")
    b, e, g = (best.get(k) for k in ("Appendix A", "thesis EKF", "ground truth"))
    if b and e and g:
        gain = 100 * (1 - e.lap_time_s / b.lap_time_s)
        gap = 100 * (e.lap_time_s / g.lap_time_s - 1)
        lines += ["", f"EKF vs baseline: {gain:.1f} % faster (goal: 10 %); EKF vs ground "
                  f"truth: {gap:+.1f} % (goal: within 5 %). Thesis, on the rig: 8.738 s -> "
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
