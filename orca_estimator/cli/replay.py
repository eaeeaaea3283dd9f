"""`orca_replay`: estimate a recorded bag again, offline, as estimator_node would.

    orca_replay BAG [--pose-topic /camera/pose] [--command-topic /command]
                [--params config/dnano.yaml] [--out out/replayed.mcap] [--csv out/est.csv]
                [--estimator ekf|baseline|both] [--plots out/plots] [--track orca]
                [--jobs 1|2]

BAG is a bare .mcap or a rosbag2 bag folder. The params file is read as the node reads it:
the filter's parameters and the node's pipeline settings (actuation_delay_s, history_s, ...)
and wheel_joint_names.
"""

from __future__ import annotations

import argparse
import sys

from orca_estimator.bag import BagError
from orca_estimator.cli import write_failed
from orca_estimator.core.params import (
    EstimatorParams,
    ParameterError,
    default_params_path,
    load_params,
    load_section,
)
from orca_estimator.core.stability import integration
from orca_estimator.nodes.estimator_params import ignored_warning
from orca_estimator.offline.replay import replay
from orca_estimator.offline.report import plots, summary_lines, write_csv
from orca_estimator.pipeline import PipelineConfig
from orca_estimator.track import Track

TRACKS = {"orca": Track.orca}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="a .mcap file or a rosbag2 bag folder")
    ap.add_argument("--pose-topic", default="/camera/pose")
    ap.add_argument("--command-topic", default="/command")
    ap.add_argument("--params", default=None, help="params YAML (default config/dnano.yaml)")
    ap.add_argument("--out", default=None, help="output .mcap (or bag folder) with estimates")
    ap.add_argument("--csv", default=None, help="also write the estimates as CSV")
    ap.add_argument("--estimator", choices=("ekf", "baseline", "both"), default="ekf")
    ap.add_argument("--plots", default=None, help="folder for the chapter 5 figures")
    ap.add_argument("--track", choices=sorted(TRACKS), default=None,
                    help="draw this track's edges behind the path figure")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--actuation-delay", type=float, default=None,
                    help="override the params file's actuation_delay_s [s]")
    ap.add_argument("--reorder", type=float, default=1.0,
                    help="feed inputs in stamp order within this window [s]; 0: as recorded")
    ap.add_argument("--jobs", type=int, choices=(1, 2), default=None,
                    help="2: the estimators in a second process, beside the bag's reading "
                    "and writing; 1: one process (default: 2 for a bag of 5000 messages or "
                    "more, where two cores are free); the estimates are the same")
    args = ap.parse_args(argv)
    path = args.params or default_params_path()
    try:
        params = load_params(path)
        overrides = ({} if args.actuation_delay is None
                     else {"actuation_delay_s": args.actuation_delay})
        config = PipelineConfig.from_params_file(path, **overrides)
        joints = load_section(path, "estimator_node").get("wheel_joint_names")
        ignored = ignored_warning(path)
    except (ParameterError, ValueError) as exc:
        print(f"orca_replay: {exc}", file=sys.stderr)
        return 2
    if ignored:
        print(ignored, file=sys.stderr)
    names = ("ekf", "baseline") if args.estimator == "both" else (args.estimator,)
    print(integration(params).line(params.filter.ts_s))
    try:
        return _run(args, params, config, names, joints)
    except OSError as exc:  # an output that cannot be written: the disk is full, say
        return write_failed("orca_replay", exc)


def _run(args: argparse.Namespace, params: EstimatorParams, config: PipelineConfig,
         names: tuple[str, ...], joints: list[str] | None) -> int:
    try:
        s = replay(args.bag, params, args.pose_topic, args.command_topic, args.out, names,
                   keep_tracks=True if (args.csv or args.plots) else None,
                   progress=not args.quiet, config=config, reorder_s=args.reorder,
                   jobs=args.jobs,
                   **({"wheel_joint_names": tuple(joints)} if joints else {}))
    except BagError as exc:
        print(f"orca_replay: {exc}", file=sys.stderr)
        return 2
    if s.truncation:
        print(f"warning: {s.truncation}", file=sys.stderr)
    print("\n".join(summary_lines(args.bag, s)))
    if args.out:
        print(f"wrote {args.out}")
    if args.csv:
        print(f"wrote {write_csv(s, args.csv)}")
    if args.plots:
        track = TRACKS[args.track]() if args.track else None
        for p in plots(s, args.plots, track):
            print(f"wrote {p}")
    if not s.frames:  # nothing estimated: a damaged bag or the wrong topic is not a success
        print(f"orca_replay: no camera frame of {args.pose_topic} could be read from "
              f"{args.bag}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
