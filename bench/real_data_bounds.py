"""What any linear causal filter of the camera poses can reach on the real runs: a bound for the
goals of docs/real_data.md.

    python bench/real_data_bounds.py [--data ../shared/data/dart] [--taps 20]

For each quantity the best causal FIR filter (Wiener, least squares) is fitted on the tuning run
and scored on the others against the same smoothing-derivative reference as bench/real_data.py:
- yaw rate from the last `taps` CoG yaws (as differences from the newest);
- the track-frame velocity from the last `taps` CoG positions, turned into the car frame at the
  newest yaw (vx, vy);
- the yaw rate again with the commands added: speed x steering over the last `taps` frames
  (what a linear model of the inputs adds).
A filter of the poses alone that beats the first two rows on runs it never saw has to know more
than a linear filter can (a model of the car). Ratios are to causal differencing's RMSE.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from msg_adapters import serialized
from orca_estimator.core.params import load_params
from orca_estimator.eval import real_data as rd
from orca_estimator.offline.csv_import import import_fitting, load_maps
from orca_estimator.offline.pose_smoothing import smooth

ROOT = Path(__file__).resolve().parents[1]
SKIP_S = 1.0


def history(y: np.ndarray, taps: int) -> np.ndarray:
    """[K, taps]: y[k - j] - y[k], j = 1..taps (rows before `taps` are not valid)."""
    return np.stack([np.roll(y, j) - y for j in range(1, taps + 1)], axis=1)


def input_history(rec: rd.Recording, taps: int) -> np.ndarray:
    """[K, taps + 1]: causal speed x steering at k - j, and a constant."""
    cmds = [serialized.command(m.data, m.log_time_ns * 1e-9) for m in rec.messages
            if m.topic.endswith("/command")]
    tc, delta = np.array([c[0] for c in cmds]), np.array([c[2] for c in cmds])
    d = np.diff(rec.cog[:, :2], axis=0, prepend=rec.cog[:1, :2])
    speed = np.convolve(np.hypot(d[:, 0], d[:, 1]) / np.diff(rec.t, prepend=rec.t[0] - 0.01),
                        np.ones(10) / 10)[: len(rec.t)]
    cols = [speed * np.interp(rec.t - 0.01 * j, tc, delta) for j in range(taps)]
    return np.stack(cols + [np.ones(len(rec.t))], axis=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    rd.add_log_arguments(ap, ROOT)
    ap.add_argument("--taps", type=int, default=20)
    args = ap.parse_args()
    params = load_params(args.params)
    maps = load_maps(args.columns)
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for log in sorted(args.data.glob("*.csv")):
            bag = Path(tmp) / f"{log.stem}.mcap"
            import_fitting(log, maps, bag)
            rec = rd.load(bag, params.marker)
            runs[log.stem] = (rec, rd.reference(rec, params), rd.causal_difference(rec, params))
    if args.tuning not in runs:
        print(f"no tuning run {args.tuning} in {args.data}")
        return 2
    n = args.taps

    def design(name, rec):
        if name == "yaw rate":
            return [history(rec.cog[:, 2], n)]
        if name == "yaw rate, with the commands":
            return [np.hstack([history(rec.cog[:, 2], n), input_history(rec, n)])]
        return [history(rec.cog[:, 0], n), history(rec.cog[:, 1], n)]

    print(f"best causal linear filter, {n} taps, fitted on {args.tuning}; RMSE and the ratio to "
          "causal differencing's\n")
    print("| run | yaw rate [rad/s] | vx [m/s] | vy [m/s] | yaw rate, with the commands "
          "[rad/s] |")
    print("|---|---:|---:|---:|---:|")
    weights = {}
    for name in ("yaw rate", "velocity", "yaw rate, with the commands"):
        rec, ref, _ = runs[args.tuning]
        keep = rec.t - rec.t[0] >= SKIP_S
        X = design(name, rec)
        if name == "velocity":
            s = smooth(rec.t, rec.cog)
            rate = s.rate[s.grid]
            A, y = np.vstack([X[0][keep], X[1][keep]]), np.concatenate(
                [rate[keep, 0], rate[keep, 1]])
        else:
            A, y = X[0][keep], ref[keep, 2]
        weights[name] = np.linalg.lstsq(A, y, rcond=None)[0]
    for stem, (rec, ref, diff) in runs.items():
        if stem == args.tuning:
            continue
        keep = rec.t - rec.t[0] >= SKIP_S
        cells = []
        r = design("yaw rate", rec)[0].dot(weights["yaw rate"])
        cells.append((r, 2))
        gx, gy = (x.dot(weights["velocity"]) for x in design("velocity", rec))
        c, s_ = np.cos(rec.cog[:, 2]), np.sin(rec.cog[:, 2])
        cells += [(c * gx + s_ * gy, 0), (-s_ * gx + c * gy, 1)]
        cells.append((design("yaw rate, with the commands", rec)[0].dot(
            weights["yaw rate, with the commands"]), 2))
        row = []
        for est, i in cells:
            e = np.sqrt(np.mean((est - ref[:, i])[keep] ** 2))
            d = np.sqrt(np.mean((diff[:, i] - ref[:, i])[keep] ** 2))
            row.append(f"{e:.4f} ({e / d:.2f})")
        print(f"| {stem[6:]} | " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
