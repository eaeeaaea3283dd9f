"""A starved node on a real car: frames cut out of the DART recordings as a node that got no CPU
sees them, and what the estimate is on the frames after.

    python bench/starved_node.py [--data ../shared/data/dart] [--gaps 0.4 0.8 1.2]
                                 [--silent] [--camera-timeout S]

Along each run (the tuning run left out, as bench/real_data.py does) a gap starts every
--every seconds: its frames never reach the filter but the newest 10 of them, which the node
sheds as too late (CarEstimator.on_shed_frame, as the node calls it: a queue of 10 frames held
them). Commands all arrive. Two pipelines: as the params file configures it (a filter blind for
longer than camera_timeout_s restarts from the chord of the newest shed frame), and with
camera_timeout_s at 10 s, so that every gap is predicted across and the first frames back are
fused (what the pipeline did with shed frames before). Scored against the smoothing reference
of eval/real_data.py: per gap, the worst vx or vy error over the 0.5 s after it; the table has
the worst and the median of those, and the restarts. --silent: no frame of a gap reaches the
filter (the camera lost the car; a restart then holds the first frame back for the next);
--camera-timeout: the first pipeline's camera_timeout_s instead of the file's.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from msg_adapters import serialized
from orca_estimator.core.params import load_params
from orca_estimator.eval import real_data as rd
from orca_estimator.offline.csv_import import import_fitting, load_maps
from orca_estimator.pipeline import CarEstimator, PipelineConfig

ROOT = Path(__file__).resolve().parents[1]
SHED_FRAMES = 10  # a queue of this depth held the newest frames of the gap
SCORED_S = 0.5  # after each gap
FIRST_GAP_S = 3.0  # after the run's start


def _replay(rec: rd.Recording, ref: np.ndarray, params, config: PipelineConfig, gap_s: float,
            every_s: float, silent: bool = False) -> tuple[list[float], int]:
    """(worst speed error after each gap, restarts) of one pass with a gap every every_s."""
    t0 = rec.t[0]
    starts = np.arange(t0 + FIRST_GAP_S, rec.t[-1] - gap_s - SCORED_S, every_s)
    gap_of = np.searchsorted(starts, rec.t, side="right") - 1  # the gap at or before each frame
    in_gap = (gap_of >= 0) & (rec.t < starts[np.maximum(gap_of, 0)] + gap_s)
    shed = np.zeros(len(rec.t), bool)
    for g in range(len(starts)):
        idx = np.flatnonzero(in_gap & (gap_of == g))
        shed[idx[-SHED_FRAMES:]] = True
    index = {t: k for k, t in enumerate(rec.t)}
    car = CarEstimator(params, config)
    worst = np.zeros(len(starts))
    for m in rec.messages:
        if m.topic == "/camera/pose":
            stamp, pose = serialized.pose(m.data)
            k = index.get(stamp)
            if k is not None and in_gap[k]:
                if shed[k] and not silent:
                    car.on_shed_frame(stamp, pose)
                continue
            r = car.on_pose(stamp, pose)
            if k is None or r.estimate is None or gap_of[k] < 0 or not np.all(np.isfinite(ref[k])):
                continue
            g = gap_of[k]
            if rec.t[k] < starts[g] + gap_s + SCORED_S:
                err = np.abs(r.estimate.x[[1, 3]] - ref[k, :2]).max()
                worst[g] = max(worst[g], float(err))
        elif m.topic == "/command":
            car.on_command(*serialized.command(m.data, m.log_time_ns * 1e-9))
    c = car.counters
    return worst.tolist(), c.camera_timeouts + c.divergences + c.resets + c.time_jumps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rd.add_log_arguments(ap, ROOT)
    ap.add_argument("--gaps", type=float, nargs="+", default=[0.4, 0.8, 1.2])
    ap.add_argument("--every", type=float, default=4.0, help="seconds from one gap to the next")
    ap.add_argument("--silent", action="store_true", help="no frame of a gap reaches the filter")
    ap.add_argument("--camera-timeout", type=float, default=None, metavar="S")
    args = ap.parse_args()
    logs = [p for p in sorted(args.data.glob("*.csv")) if p.stem != args.tuning]
    if not logs:
        print(f"no CSV logs in {args.data}", file=sys.stderr)
        return 2
    params = load_params(args.params)
    config = PipelineConfig.from_params_file(args.params)
    across = dataclasses.replace(config, camera_timeout_s=10.0)
    if args.camera_timeout is not None:
        config = dataclasses.replace(config, camera_timeout_s=args.camera_timeout)
    maps = load_maps(args.columns)
    gaps = "no frame of a gap delivered" if args.silent else \
        f"the newest {SHED_FRAMES} frames of each gap shed"
    print(f"params {args.params.name}, camera_timeout_s {config.camera_timeout_s:g} s; {gaps}; "
          f"worst vx or vy error [m/s] over the {SCORED_S:g} s after each gap")
    print()
    print("| run | gap [s] | gaps | pipeline | restarts | worst | median of the gaps' worst |")
    print("|---|---:|---:|---|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for log in logs:
            bag = Path(tmp) / f"{log.stem}.mcap"
            import_fitting(log, maps, bag)
            rec = rd.load(bag, params.marker)
            ref = rd.reference(rec, params)
            name = log.stem[6:] if log.stem.startswith("car_") else log.stem
            for gap_s in args.gaps:
                for label, cfg in (("as configured", config), ("predicted across", across)):
                    worst, restarts = _replay(rec, ref, params, cfg, gap_s, args.every,
                                              args.silent)
                    print(f"| {name} | {gap_s:g} | {len(worst)} | {label} | {restarts} | "
                          f"{max(worst):.3f} | {float(np.median(worst)):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
