"""The whole rig (`orca_rig`) alone and beside busy processes: does it complete its laps, and
how far does the live EKF's error move under load?

    python bench/bench_rig_load.py [--laps 2] [--busy 0 1] [--repeats 1]
        [--freeze-every 5 --freeze-for 0.3]

Each case runs `orca_rig --laps N` (every process of the rig on this machine), with that many
Python busy loops beside it, and reads its summary.json: the laps, the exit codes, and the
live node's recorded estimates against the simulator's truth. The ratio column divides each
loaded run's live rear slip error by the mean of the unloaded runs of the same invocation.
--freeze-every stops every process of the rig (SIGSTOP, then SIGCONT after --freeze-for) that
often: the whole host stalled, the car's firmware included, which a real car's never is.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

BUSY_LOOP = "while True: pass"


def descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def freezer(pid: int, every_s: float, for_s: float, done: threading.Event,
            count: list[int]) -> None:
    while not done.wait(every_s):
        pids = descendants(pid)
        for sig in (signal.SIGSTOP, signal.SIGCONT):
            for p in pids:
                try:
                    os.kill(p, sig)
                except ProcessLookupError:
                    pass
            if sig == signal.SIGSTOP:
                count[0] += 1
                time.sleep(for_s)


def rig(laps: int, busy: int, out: Path, extra: list[str], freeze: tuple[float, float]) -> dict:
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(busy)]
    done, freezes = threading.Event(), [0]
    try:
        proc = subprocess.Popen([str(Path(sys.executable).parent / "orca_rig"), "--laps",
                                 str(laps), "--out", str(out), *extra],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if freeze[0] > 0:
            threading.Thread(target=freezer, args=(proc.pid, *freeze, done, freezes),
                             daemon=True).start()
        try:
            proc.wait(timeout=40 * laps + 240)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    finally:
        done.set()
        for h in hogs:
            h.kill()
            h.wait()
    summary = json.loads((out / "summary.json").read_text()) if (
        out / "summary.json").is_file() else {}
    summary["rc"] = proc.returncode
    summary["freezes"] = freezes[0]
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--busy", type=int, nargs="*", default=[0, 1])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--controller", choices=("stanley", "mpc"), default="stanley")
    ap.add_argument("--priority", type=int, default=5, help="orca_rig --priority")
    ap.add_argument("--freeze-every", type=float, default=0.0, help="[s]; 0: never")
    ap.add_argument("--freeze-for", type=float, default=0.3, help="[s]")
    args = ap.parse_args()
    extra = ["--controller", args.controller, "--priority", str(args.priority)]
    env_ok = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"
    if not env_ok:
        raise SystemExit("set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (and ROS_LOG_DIR)")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for b in args.busy:
                s = rig(args.laps, b, Path(tmp) / f"rig_{b}_{i}", extra,
                        (args.freeze_every, args.freeze_for))
                live = s.get("accuracy", {}).get("live EKF", {})
                rows.append((b, s.get("laps", []), s.get("rc"),
                             all(v == 0 for v in s.get("exit_codes", {"?": 1}).values()),
                             live.get("slip_rear_deg", float("nan")),
                             live.get("vy", float("nan")),
                             s.get("accuracy", {}).get("baseline", {}).get("slip_rear_deg",
                                                                           float("nan")),
                             s.get("estimator_counts", {}), s.get("freezes", 0)))
    base = [r[4] for r in rows if r[0] == 0]
    ref = sum(base) / len(base) if base else float("nan")
    print(f"orca_rig --laps {args.laps} {' '.join(extra)}, {os.cpu_count()} cores, "
          f"{args.repeats} run(s) per case")
    print("| busy | freezes | laps [s] | rig exit | every process exit 0 | live EKF rear slip "
          "[deg] | live EKF vy [m/s] | ratio to unloaded | Appendix A replay slip [deg] | gated, "
          "resets, neutral-command frames |")
    print("|---:|---:|---|---:|---|---:|---:|---:|---:|---|")
    for b, laps, rc, clean, slip, vy, base_slip, n, freezes in rows:
        print(f"| {b} | {freezes} | {', '.join(f'{t:.2f}' for t in laps) or 'none'} | {rc} | "
              f"{'yes' if clean else 'no'} | {slip:.2f} | {vy:.4f} | {slip / ref:.2f} | "
              f"{base_slip:.2f} | {n.get('gated', '?')}, {n.get('resets', '?')}, "
              f"{n.get('command_timeouts', '?')} |")


if __name__ == "__main__":
    main()
