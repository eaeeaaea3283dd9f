"""The MPC on a machine where a solve takes longer than it does alone: the simulated ORCA car in
closed loop, each solve's command acting `solve time` after the state it answers.

    python bench/mpc_late.py [--solve-ms 5 20 40 60] [--seeds 4] [--laps 4] [--jobs 2]
        [--estimator truth|ekf]

Two controllers per solve time, both behind the same state:
- `prompt plan`: what a controller that ignores its own lateness does. It solves as often as
  the solve time allows, its plan starts at the state's time, and each command is held until
  the next solve, at the full tyre range.
- `paced`: control/pacing.py as mpc_node uses it. It solves once per `every` periods, plans
  from the state predicted to when its command acts, plays the plan's inputs in between, and
  plans with `caution` times the tyres' range.
Per row: runs stopped (spun or stalled), flying laps clean of all driven, and the median clean
lap. The closed loop is chaotic, so read the counts, not one lap. It writes docs/mpc_late.md.
"""

from __future__ import annotations

import argparse
import math
import subprocess
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from orca_estimator.control.mpcc import Mpcc, MpccConfig, MpccDriver
from orca_estimator.control.pacing import SolvePacer
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import default_params_path, load_params, load_section
from orca_estimator.eval.closed_loop import LapResult, run_lap
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.track import Track

CONFIG = Path(__file__).resolve().parents[1] / "config" / "mpcc.yaml"


def plan(c: MpccConfig, solve_s: float, paced: bool) -> tuple[int, float, float]:
    """(periods between solves, lookahead [s], caution) of each controller."""
    if not paced:  # a timer that fires while a solve runs fires once it is done
        return max(1, math.ceil(solve_s / c.ts_s - 1e-9)), 0.0, 1.0
    pacer = SolvePacer(c)  # as the node's, after a window of solves this long
    for _ in range(pacer.window):
        pacer.record(solve_s)
    return pacer.every, pacer.expected_solve_s, pacer.caution


def _run(job: tuple[float, bool, int, int, str]) -> tuple[float, bool, LapResult]:
    solve_s, paced, seed, laps, estimator = job
    p = load_params(default_params_path())
    track = Track.orca()
    c = MpccConfig.from_flat(load_section(CONFIG, "mpc_node"))
    every, ahead, cau = plan(c, solve_s, paced)

    def driver() -> MpccDriver:
        m = Mpcc(SingleTrackModel(p), track, c)
        m.caution = cau
        return MpccDriver(m, period_s=every * c.ts_s, lookahead_s=ahead, play_plan=paced)

    start = (seed * 0.381966) % 1.0 * track.length  # golden-ratio spacing of the starts
    est = (lambda: ThesisEKF(p)) if estimator == "ekf" else None
    r = run_lap(est, 0.0, seed, track, laps=laps, timeout_s=15.0 * laps, start_s=start,
                make_driver=driver, latency_s=solve_s)
    return solve_s, paced, r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--solve-ms", type=float, nargs="+", default=[5.0, 20.0, 40.0, 60.0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--laps", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--estimator", choices=("truth", "ekf"), default="truth")
    ap.add_argument("--out", default=str(CONFIG.parents[1] / "docs" / "mpc_late.md"))
    args = ap.parse_args(argv)
    c = MpccConfig.from_flat(load_section(CONFIG, "mpc_node"))
    jobs = [(ms * 1e-3, paced, seed, args.laps, args.estimator) for ms in args.solve_ms
            for paced in (False, True) for seed in range(args.seeds)]
    with ProcessPoolExecutor(args.jobs) as ex:
        runs = list(ex.map(_run, jobs))
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, cwd=CONFIG.parent).stdout.strip() or "unknown"
    lines = [f"# The MPC when a solve is late (bench/mpc_late.py, commit {rev})", "",
             f"State from: {args.estimator}. {args.seeds} runs per row from spread starts, "
             f"{args.laps} laps each (the first not timed). A solve's command acts the solve "
             "time after its state.", "",
             "| solve | controller | every | caution | runs stopped | clean laps | median clean "
             "lap |", "|---:|---|---:|---:|---:|---:|---:|"]
    for ms in args.solve_ms:
        for paced in (False, True):
            rs = [r for s, p, r in runs if p == paced and abs(s - ms * 1e-3) < 1e-12]
            laps = [lap for r in rs for lap in r.laps]
            clean = [lap.time_s for lap in laps if lap.clean]
            every, _, cau = plan(c, ms * 1e-3, paced)
            med = f"{np.median(clean):.2f} s" if clean else "-"
            lines.append(f"| {ms:g} ms | {'paced' if paced else 'prompt plan'} | {every} | "
                         f"{cau:.2f} | {sum(r.spun for r in rs)}/{len(rs)} | "
                         f"{len(clean)}/{len(rs) * (args.laps - 1)} | {med} |")
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
