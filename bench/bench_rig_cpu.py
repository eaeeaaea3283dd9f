"""What the whole rig costs: each process's CPU while it drives, as a share of one core.
Goal: the rig, every process together, within one core of this machine.

    python bench/bench_rig_cpu.py [--seconds 20] [--repeats 2] [--compare TREE]

Each run is `orca_rig --drive-for SECONDS` (the MPC, the IMU and wheel fused; a fixed time
rather than laps, since the MPC's lap times vary by 2x from run to run), which samples every
process's user + system time from /proc when the driving starts and when it ends
(summary.json's cpu_percent). --compare TREE runs another source tree's rig (a git worktree
of another commit, started from that tree, on this venv) in alternation with this one: on
this shared VM only ratios measured together mean anything.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROCESSES = ("estimator_node", "controller", "sim_car", "bridge_node", "recorder", "orca_rig")


def rig_cpu(tree: Path, seconds: float, out: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(tree), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.setdefault("ROS_LOG_DIR", str(out / "ros_log"))
    proc = subprocess.run([sys.executable, "-m", "orca_estimator.nodes.rig", "--drive-for",
                           str(seconds), "--out", str(out)], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=seconds + 240)
    summary = out / "summary.json"
    if proc.returncode != 0 or not summary.is_file():
        raise SystemExit(f"orca_rig in {tree} failed ({proc.returncode}):\n{proc.stdout[-3000:]}")
    return json.loads(summary.read_text())["cpu_percent"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--compare", type=Path, default=None, help="another source tree")
    args = ap.parse_args()
    trees = [("this tree", ROOT)] + ([(str(args.compare), args.compare.resolve())]
                                     if args.compare else [])
    runs: dict[str, list[dict[str, float]]] = {name: [] for name, _ in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for name, tree in trees:
                cpu = rig_cpu(tree, args.seconds, Path(tmp) / f"rig_{len(runs[name])}_{i}")
                runs[name].append(cpu)
                print(f"{name}, run {i + 1}: " + ", ".join(f"{k} {v:.1f}" for k, v in
                                                         cpu.items()), flush=True)
    print(f"\norca_rig --drive-for {args.seconds:g}, {os.cpu_count()} cores, {args.repeats} "
          "run(s) each, alternating; CPU while driving [% of one core], medians")
    names = [name for name, _ in trees]
    head = "| process | " + " | ".join(names) + (" | ratio |" if len(names) == 2 else " |")
    print(head)
    print("|---|" + "---:|" * (len(names) + (len(names) == 2)))
    for p in (*PROCESSES, "total"):
        med = [float(np.median([r.get(p, np.nan) for r in runs[n]])) for n in names]
        cells = " | ".join(f"{m:.1f}" for m in med)
        ratio = f" | {med[0] / med[1]:.2f}" if len(med) == 2 and med[1] > 0 else ""
        print(f"| {p} | {cells}{ratio} |")


if __name__ == "__main__":
    main()
