"""`orca_sim_bag`: write a simulated run as an MCAP bag, as the rig would record it, plus the
simulator's ground truth (orca_estimator.sim.sim_bag lists the topics).

    orca_sim_bag out/run.mcap [--scenario nominal] [--seed 0] [--duration 20] [--ns /car1]
"""

from __future__ import annotations

import argparse

import numpy as np

from orca_estimator.cli import write_failed
from orca_estimator.sim.scenarios import EXTRA, SCENARIOS, make_scenario
from orca_estimator.sim.sim_bag import write_run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_sim_bag", description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="a .mcap file, or a folder name for a rosbag2 bag folder")
    ap.add_argument("--scenario", default="nominal", choices=SCENARIOS + EXTRA)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--ns", default="", help="topic namespace, e.g. /car1")
    ap.add_argument("--no-truth", action="store_true", help="leave out the truth topics")
    args = ap.parse_args(argv)
    run = make_scenario(args.scenario, args.seed, duration_s=args.duration).run(args.seed)
    try:
        path = write_run(run, args.out, args.ns, truth=not args.no_truth)
    except OSError as exc:  # the disk is full, say
        return write_failed("orca_sim_bag", exc, args.out)
    n_frames = int(np.sum(run.cam_valid))
    print(f"wrote {path}: {args.scenario} seed {args.seed}, {args.duration:g} s, "
          f"{n_frames} camera frames, {len(run.cmd_t)} commands")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
