"""A fleet across two hosts: N cars estimated by P estimator_node processes in one network
namespace, fed and read (camera/MPC stand-in, recorder) from another across a veth pair
(orca_estimator/eval/fleet.py). Needs root for the namespaces.

    python bench/bench_fleet.py [--cars 8] [--processes 1 2 4] [--seconds 10]

Prints, per process count: the share of frames whose state came back, the latency from
publishing a frame on the lab host to its state arriving there (p50, p99 over every car), each
estimator process's CPU as a share of one core, and what the recorder wrote.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from orca_estimator.eval.fleet import run_fleet

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cars", type=int, default=8)
    ap.add_argument("--processes", type=int, nargs="*", default=[1, 2, 4])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        env["ROS_LOG_DIR"] = os.path.join(tmp, "ros_log")
        env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 50 + 150))
        env["AMENT_PREFIX_PATH"] = sys.prefix
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
        for p in args.processes:
            r = run_fleet(args.cars, p, args.seconds, Path(tmp) / f"p{p}",
                          ROOT / "config" / "dnano.yaml", env)
            if not r.probe.get("connected"):
                raise SystemExit(f"{p} processes: the hosts did not connect: {r.probe}")
            frames = r.probe["frames_per_car"] * args.cars
            answered = sum(c["answered"] for c in r.probe["cars"].values())
            p50 = np.median([c["p50_ms"] for c in r.probe["cars"].values() if c["p50_ms"]])
            p99 = max(c["p99_ms"] or np.nan for c in r.probe["cars"].values())
            cpu = " / ".join(f"{100 * e[2]:.0f}" for e in r.estimators)
            rec = r.recorder_log.strip().splitlines()[-1] if r.recorder_log.strip() else ""
            rows.append((p, frames, answered, p50, p99, cpu, sum(e[1] != 0 for e in r.estimators),
                         rec.split(" to ")[0].replace("recorder: wrote ", "")))
    print(f"{args.cars} cars at 100 Hz across two network namespaces, {args.seconds:g} s per "
          f"case, {os.cpu_count()} cores")
    print("| processes | frames | answered | p50 [ms] | worst car p99 [ms] | "
          "CPU per process [% of a core] | failed exits | recorder wrote |")
    print("|---:|---:|---:|---:|---:|---|---:|---|")
    for p, frames, answered, p50, p99, cpu, bad, rec in rows:
        print(f"| {p} | {frames} | {100 * answered / frames:.1f} % | {p50:.2f} | {p99:.2f} | "
              f"{cpu} | {bad} | {rec} |")


if __name__ == "__main__":
    main()
