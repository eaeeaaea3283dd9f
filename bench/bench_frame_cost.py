"""CPU time of the live node's work per camera frame, without DDS: decode the command and the
pose, CarEstimator.on_command and on_pose, encode `state` and `tyres` (with --horizon-steps,
the horizon and its two messages too), as estimator_node's callbacks do.

    python bench/bench_frame_cost.py [--frames 1500] [--repeats 3] [--compare TREE] [--stages]
                                     [--spin]

Each frame is timed alone (thread CPU time), in two ways:
- back to back: frame after frame, as a replay or a microbenchmark runs it;
- paced: one frame per 10 ms, sleeping in between, as the live node at 100 Hz runs it.
On this shared VM the paced frame costs 3 to 5 times the back-to-back one: between frames
the caches and branch predictors go cold. The paced figure is what the node's CPU share is
made of (bench_node_latency.py measures that share with DDS), so code is judged paced.
--spin adds a third way: paced, but waiting for the next tick in a busy loop instead of a
sleep. The CPU never idles then; if the frame still costs what it costs after a sleep, the
CPU's idle states are not the cause, and the caches refilled in between are.

--stages measures, paced, how the cost builds up: nothing at all (the timer), the two decodes
alone, the decodes and the estimator, and everything; the first few microseconds of Python
after a sleep cost the most.

--compare TREE runs the same in another source tree (a git worktree of another commit), in
alternation with this one, each in its own process; the ratios are between neighbours.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


STAGES = ("nothing", "decode", "decode + estimate", "decode + estimate + encode")


MODES = ("back to back", "paced 100 Hz", "paced 100 Hz, busy wait")  # the `paced` values


def measure(frames: int, horizon_steps: int, paced: int, stage: int = len(STAGES) - 1,
            ) -> dict[str, float]:
    """Median and mean thread CPU time [us] of one frame's work (up to STAGES[stage]), after 100
    frames of warm-up; paced: an index of MODES."""
    from msg_adapters import cdr, serialized
    from msg_adapters.geometry import xyzw_from_yaw
    from orca_estimator.core.params import default_params_path, load_params
    from orca_estimator.pipeline import CarEstimator, PipelineConfig
    from orca_estimator.sim.scenarios import make_scenario

    warmup = 100
    run = make_scenario("nominal", 0, duration_s=(frames + warmup) / 100 + 1.0).run(0)
    poses = [cdr.encode_pose_stamped(int(round(t * 1e9)), "track",
                                     (float(z[0]), float(z[1]), 0.0, *xyzw_from_yaw(float(z[2]))))
             for t, z in zip(run.cam_t, run.cam_z)]
    commands = [cdr.encode_joint_state(int(round(t * 1e9)), "", ["throttle", "steering"],
                                       [float(v) for v in u])
                for t, u in zip(run.cmd_t, run.cmd_u)]
    car = CarEstimator(load_params(default_params_path()), PipelineConfig())
    cost = []
    tick = time.perf_counter()
    clock = time.thread_time_ns
    for k in range(1, min(frames + warmup, len(poses))):
        if paced:
            tick += 0.01
            if paced == 2:
                while time.perf_counter() < tick:
                    pass
            else:
                time.sleep(max(0.0, tick - time.perf_counter()))
        c0 = clock()
        if stage >= 1:
            t, duty, steering = serialized.command(commands[k - 1], 0.0)
            stamp, z = serialized.pose_ns(poses[k])
        if stage >= 2:
            car.on_command(t, duty, steering)
            res = car.on_pose(stamp * 1e-9, z)
        if stage >= 3 and res.estimate is not None:
            serialized.odometry_cdr(res.estimate, stamp, "track", "base_link")
            serialized.tyres_cdr(res.estimate, stamp, "base_link")
            if horizon_steps:
                h = car.horizon(horizon_steps)
                serialized.horizon_path_cdr(h, "track")
                serialized.horizon_slip_angles_cdr(h)
        c1 = clock()
        if k >= warmup:
            cost.append((c1 - c0) * 1e-3)
    a = np.array(cost)
    return {"median_us": float(np.median(a)), "mean_us": float(a.mean()),
            "p99_us": float(np.percentile(a, 99)), "frames": len(a)}


def _child(tree: Path | None, frames: int, horizon_steps: int, paced: int,
           stage: int = len(STAGES) - 1) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree or ROOT))
    out = subprocess.run([sys.executable, __file__, "--as-child", str(frames),
                          str(horizon_steps), str(paced), str(stage)], env=env,
                         cwd=tree or ROOT,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--horizon-steps", type=int, default=0)
    ap.add_argument("--compare", metavar="TREE", type=Path, default=None)
    ap.add_argument("--stages", action="store_true", help="the paced cost stage by stage")
    ap.add_argument("--spin", action="store_true",
                    help="also paced with a busy wait between frames instead of a sleep")
    ap.add_argument("--as-child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.as_child:
        frames, steps, paced, stage = (int(v) for v in args.as_child)
        print(json.dumps(measure(frames, steps, paced, stage)))
        return
    if args.stages:
        runs = {name: [] for name in STAGES}
        for _ in range(args.repeats):
            for i, name in enumerate(STAGES):
                runs[name].append(_child(None, args.frames, args.horizon_steps, 1, i))
        print(f"paced 100 Hz, CPU per frame [us], {args.frames} frames a run, {args.repeats} "
              "runs (median of the run medians; each run's median)")
        print("| work per frame | median | runs |")
        print("|---|---:|---|")
        for name, rs in runs.items():
            meds = [r["median_us"] for r in rs]
            print(f"| {name} | {np.median(meds):.1f} | {', '.join(f'{m:.0f}' for m in meds)} |")
        return
    trees = [("this tree", None)] + ([(str(args.compare), args.compare)] if args.compare else [])
    rows: dict[tuple[str, str], list[dict]] = {}
    for _ in range(args.repeats):
        for paced in range(3 if args.spin else 2):
            for label, tree in trees:
                r = _child(tree, args.frames, args.horizon_steps, paced)
                rows.setdefault((label, MODES[paced]), []).append(r)
    print(f"CPU per frame [us], {args.frames} frames a run, {args.repeats} runs, horizon "
          f"{args.horizon_steps}, {os.cpu_count()} cores")
    print("| tree | mode | median of run medians | mean | p99 | ratio to this tree (per run) |")
    print("|---|---|---:|---:|---:|---|")
    for (label, mode), rs in rows.items():
        base = rows[("this tree", mode)]
        ratios = ", ".join(f"{r['median_us'] / b['median_us']:.2f}" for r, b in zip(rs, base))
        med = np.median([r["median_us"] for r in rs])
        print(f"| {label} | {mode} | {med:.1f} | {np.median([r['mean_us'] for r in rs]):.1f} | "
              f"{np.median([r['p99_us'] for r in rs]):.1f} | {ratios} |")


if __name__ == "__main__":
    main()
