"""Accuracy benchmark: every estimator on every scenario over N seeds, against the simulator's
ground truth. Prints the table and writes it, with the commit it was measured on, to
docs/accuracy.md and docs/accuracy.json; writes the thesis' chapter 5 figures to docs/img/.

    python bench/accuracy.py [--seeds 5] [--duration 20] [--out docs]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import numpy as np

from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval import fusion_benchmark as fb
from orca_estimator.eval.accuracy import (
    aggregate,
    default_estimators,
    goals,
    markdown_table,
    open_loop,
    open_loop_errors,
    run_benchmark,
)
from orca_estimator.offline import plots
from orca_estimator.sim.scenarios import SCENARIOS
from orca_estimator.track import Track


def commit() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return rev + ("+uncommitted changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def figures(kept, out_dir: Path, track: Track) -> list[Path]:
    written = []
    shown = ("thesis EKF (Q tuned)", "Appendix A")
    run, logs = kept[("nominal", 0)]
    sel = {k: logs[k] for k in shown}
    written.append(plots.save(plots.fig_path(run, sel, track), out_dir / "fig5_1_path.png"))
    written.append(plots.save(plots.fig_speeds(run, sel), out_dir / "fig5_2_speeds.png"))
    written.append(plots.save(plots.fig_slip(run, sel), out_dir / "fig5_3_slip.png"))
    drun, dlogs = kept[("drift", 0)]
    dsel = {k: dlogs[k] for k in shown}
    written.append(plots.save(plots.fig_slip(drun, dsel), out_dir / "drift_slip.png"))
    k = int(np.argmax(np.abs(drun.Fry) * (drun.t > 2.0)))
    t_peak = float(drun.t[k])
    written.append(plots.save(plots.fig_corner(drun, dsel, t_peak - 0.8, t_peak + 0.8),
                              out_dir / "fig5_6_corner.png"))
    params = load_params(default_params_path())
    paths = {}
    for label, degr in (("model, degradation on (fig. 5.4)", True),
                        ("model, degradation off (fig. 5.5)", False)):
        p = params.replace(**{"tyres.rear_force_degradation": degr})
        paths[label] = open_loop(SingleTrackModel(p), drun, 1.0, 4.0, p.filter.ts_s)
    written.append(plots.save(plots.fig_open_loop(drun, paths, track),
                              out_dir / "fig5_4_5_open_loop.png"))
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--out", default="docs", help="folder for accuracy.md/.json and img/")
    args = ap.parse_args()
    out = Path(args.out)
    t0 = time.time()
    estimators = default_estimators()
    results, kept = run_benchmark(estimators, args.scenarios, range(args.seeds), args.duration,
                                  keep=lambda sc, seed: seed == 0)
    agg = aggregate(results)
    table = markdown_table(agg)

    # Chapter 5.2 offline simulation: open-loop position error, degradation on and off.
    params = load_params(default_params_path())
    open_rows = []
    for scenario in ("nominal", "limit", "drift"):
        if scenario not in args.scenarios:
            continue
        for degr in (True, False):
            p = params.replace(**{"tyres.rear_force_degradation": degr})
            errs = [open_loop_errors(p, kept_run)
                    for (sc, _), (kept_run, _) in kept.items() if sc == scenario]
            e1 = float(np.mean([e[1.0] for e in errs]))
            e3 = float(np.mean([e[3.0] for e in errs]))
            open_rows.append((scenario, "on" if degr else "off", e1, e3))
    goal_rows = goals(agg)
    t_fusion = time.time()
    fresults, fkept = fb.run_fusion_benchmark(params, args.scenarios, range(args.seeds),
                                              args.duration)
    fagg = fb.aggregate(fresults)
    fgoal_rows = fb.goals(fagg)
    fusion_s = time.time() - t_fusion
    elapsed = time.time() - t0
    rev = commit()

    lines = [
        "# Accuracy benchmark",
        "",
        f"Measured on commit `{rev}` with `python bench/accuracy.py --seeds {args.seeds} "
        f"--duration {args.duration:g}`: {len(args.scenarios)} scenarios x {args.seeds} seeds x "
        f"{len(estimators)} estimators, {args.duration:g} s each, scored after the first second; "
        f"took {elapsed:.0f} s on this 2-core machine. Values are means over seeds; 'div' "
        "counts diverged seeds (any NaN, or an error above 10 sigma for more than 1 s). Slip "
        "errors count where the true speed is at least 0.3 m/s. NEES is over the 6 states "
        "(ideal mean 6); 'in 95%' is the share of steps inside the two-sided 95 % chi-square "
        "bounds (ideal 0.95).",
        "",
        table,
        "",
        "## Goals",
        "",
        "| goal | measured | met |",
        "|---|---|---|",
        *[f"| {g} | {m} | {'yes' if ok else 'no'} |" for g, m, ok in goal_rows],
        "",
        "## Offline simulation (thesis chapter 5.2)",
        "",
        "The filter's model, started from the true state and driven open loop by the recorded "
        "commands, against the true path: mean position error after 1 s and 3 s over windows "
        "starting every second of the seed-0 run.",
        "",
        "| scenario | rear degradation | error after 1 s [m] | error after 3 s [m] |",
        "|---|---|---:|---:|",
        *[f"| {s} | {d} | {e1:.3f} | {e3:.3f} |" for s, d, e1, e3 in open_rows],
        "",
        "## IMU, wheel speed, late data and the horizon",
        "",
        "The estimator as the node runs it (`CarEstimator`, config/dnano.yaml, camera timeout "
        "2 s so it coasts through every dropout as the rows above do), fed commands, camera "
        "frames, IMU samples (200 Hz, with a bias the filter does not know, drifting) and rear "
        "wheel speeds (32-count encoder, 100 Hz) in arrival order. 'late': every measurement "
        f"arrives a uniform 0 to {1000 * fb.LATE_MAX_S:.0f} ms after its stamp, which shuffles "
        "them; the history (0.1 s) inserts each at its time. Scored as the node publishes: at "
        "each camera frame's arrival, the estimate at that frame's time. The horizon columns are "
        "the RMSE of the predicted position 1 and 10 steps (10 ms, 100 ms) ahead against the "
        "truth, last command held. kappa: rear slip ratio RMSE (the model's Frx / C_kappa at the "
        "estimate; 'wheel': from the encoder, smoothed). "
        f"These rows took {fusion_s:.0f} s.",
        "",
        fb.markdown_table(fagg),
        "",
        "Bias error (absolute; accel: norm of x and y) at times into the run, mean over seeds:",
        "",
        fb.bias_table(fagg),
        "",
        "| goal | measured | met |",
        "|---|---|---|",
        *[f"| {g} | {m} | {'yes' if ok else 'no'} |" for g, m, ok in fgoal_rows],
        "",
    ]
    out.mkdir(parents=True, exist_ok=True)
    (out / "accuracy.md").write_text("\n".join(lines))
    (out / "accuracy.json").write_text(json.dumps({
        "commit": rev, "seeds": args.seeds, "duration_s": args.duration,
        "aggregate": agg, "goals": [{"goal": g, "measured": m, "met": bool(ok)}
                                    for g, m, ok in goal_rows],
        "open_loop": [{"scenario": s, "degradation": d, "err_1s_m": e1, "err_3s_m": e3}
                      for s, d, e1, e3 in open_rows],
        "runs": [r.__dict__ for r in results],
        "fusion": {"aggregate": fagg, "goals": [{"goal": g, "measured": m, "met": bool(ok)}
                                                for g, m, ok in fgoal_rows],
                   "runs": [r.__dict__ for r in fresults]},
    }, indent=1))
    written = []
    if {"nominal", "drift"} <= set(args.scenarios):
        written = figures(kept, out / "img", Track.orca())
    if fkept is not None:
        frun, flogs = fkept
        written.append(plots.save(plots.fig_bias(frun, flogs["EKF + IMU"],
                                                 "nominal, seed 0: EKF + IMU"),
                                  out / "img" / "imu_bias.png"))
    print("\n".join(lines))
    print(f"wrote {out / 'accuracy.md'}, {out / 'accuracy.json'}"
          + (f" and {len(written)} figures in {out / 'img'}" if written else ""))


if __name__ == "__main__":
    main()
