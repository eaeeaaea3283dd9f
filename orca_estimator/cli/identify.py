"""`orca_identify`: fit the filter model's parameters to a recorded run.

    orca_identify BAG [--pose-topic /camera/pose] [--command-topic /command]
                  [--params config/dnano.yaml] [--out out/identified.yaml]
                  [--report out/identify] [--fit-inertia] [--fit-ellipse]

orca_estimator.offline.identify has the method.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orca_estimator.bag import BagError
from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.offline.identify import IdentificationError, fit, report, write_params


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_identify", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag")
    ap.add_argument("--pose-topic", default="/camera/pose")
    ap.add_argument("--command-topic", default="/command")
    ap.add_argument("--params", default=None)
    ap.add_argument("--out", default="out/identified.yaml")
    ap.add_argument("--report", default="out/identify")
    ap.add_argument("--window", type=float, default=0.5, help="prediction window [s]")
    ap.add_argument("--fit-inertia", action="store_true")
    ap.add_argument("--fit-ellipse", action="store_true")
    args = ap.parse_args(argv)
    base_path = Path(args.params) if args.params else default_params_path()
    params = load_params(base_path)
    try:
        f = fit(args.bag, params, args.pose_topic, args.command_topic, args.window,
                fit_inertia=args.fit_inertia, fit_ellipse=args.fit_ellipse)
    except (BagError, IdentificationError) as exc:
        print(f"orca_identify: {exc}", file=sys.stderr)
        return 2
    write_params(f, base_path, Path(args.out), params)
    rep = report(f, Path(args.report))
    print(rep.read_text())
    for n, why in f.not_identified.items():
        print(f"not identified: {n}: {why}", file=sys.stderr)
    print(f"wrote {args.out} and {rep}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

