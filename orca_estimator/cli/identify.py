"""`orca_identify`: fit the filter model's parameters to a recorded run.

    orca_identify BAG [BAG ...] [--pose-topic /camera/pose] [--command-topic /command]
                  [--params config/dnano.yaml] [--out out/identified.yaml]
                  [--report out/identify] [--fit-inertia] [--fit-ellipse] [--fit-delay]
                  [--fit-lag] [--fit-trim]

Several bags (runs of the same car) are fitted as one: each estimated by its own EKF, windows
inside each, every fifth of each held back.

Exit status: 0 written; 2 bad input; 3 the quality gate kept the prior (the fit predicted the
held-back data worse than the prior did): nothing written.

orca_estimator.offline.identify has the method.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orca_estimator.bag import BagError
from orca_estimator.cli import write_failed
from orca_estimator.core.params import (
    EstimatorParams,
    ParameterError,
    default_params_path,
    load_params,
)
from orca_estimator.nodes.estimator_params import ignored_warning
from orca_estimator.offline.identify import (
    Fit,
    IdentificationError,
    fit,
    report,
    write_params,
)
from orca_estimator.offline.paths import writes_over
from orca_estimator.pipeline import PipelineConfig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_identify", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", nargs="+", help="one or more runs of the car")
    ap.add_argument("--pose-topic", default="/camera/pose")
    ap.add_argument("--command-topic", default="/command")
    ap.add_argument("--params", default=None)
    ap.add_argument("--out", default="out/identified.yaml")
    ap.add_argument("--report", default="out/identify")
    ap.add_argument("--window", type=float, default=0.5, help="prediction window [s]")
    ap.add_argument("--fit-inertia", action="store_true")
    ap.add_argument("--fit-ellipse", action="store_true")
    ap.add_argument("--fit-delay", action="store_true",
                    help="fit the actuation delay (0 to 0.2 s) before the parameters")
    ap.add_argument("--fit-trim", action="store_true",
                    help="fit the steering trim (limits.steering_offset_rad) with the tyres")
    ap.add_argument("--fit-lag", action="store_true",
                    help="fit the steering servo's first-order lag "
                         "(limits.steering_time_constant_s, 0 to 0.1 s) with the delay, then "
                         "the throttle's (limits.duty_time_constant_s, 0 to 0.12 s)")
    args = ap.parse_args(argv)
    base_path = Path(args.params) if args.params else default_params_path()
    if writes_over(args.out, args.bag):
        print(f"orca_identify: --out {args.out} would write over a run it reads", file=sys.stderr)
        return 2
    try:
        params = load_params(base_path)
        config = PipelineConfig.from_params_file(base_path)
        ignored = ignored_warning(base_path)
        if ignored:
            print(ignored, file=sys.stderr)
        f = fit(args.bag, params, args.pose_topic, args.command_topic, args.window,
                fit_inertia=args.fit_inertia, fit_ellipse=args.fit_ellipse, config=config,
                fit_delay=args.fit_delay, fit_trim=args.fit_trim, fit_lag=args.fit_lag)
    except (BagError, IdentificationError, ParameterError, ValueError) as exc:
        print(f"orca_identify: {exc}", file=sys.stderr)
        return 2
    try:
        return _outputs(f, args, base_path, params)
    except OSError as exc:  # a report or params file that cannot be written
        return write_failed("orca_identify", exc)


def _outputs(f: Fit, args: argparse.Namespace, base_path: Path,
             params: EstimatorParams) -> int:
    rep = report(f, Path(args.report))
    print(rep.read_text())
    for n, why in f.not_identified.items():
        print(f"not identified: {n}: {why}", file=sys.stderr)
    if f.kept_prior:
        print(f"orca_identify: quality gate: held-back residual {f.rms_held:.3f} is not below "
              f"the prior's {f.rms_held_prior:.3f}; the prior is kept, {args.out} not written",
              file=sys.stderr)
        return 3
    write_params(f, base_path, Path(args.out), params)
    print(f"wrote {args.out} and {rep}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

