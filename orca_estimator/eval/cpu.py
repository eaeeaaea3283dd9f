"""CPU time of another process, for the benchmarks' and the rig's shares of a core."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path


def cpu_seconds(pid: int) -> float:
    """User + system CPU time [s] the process has used so far, from Linux's /proc (the same
    pid after an exec, as under `nice` or `ip netns exec`); NaN where it cannot be read (not
    Linux, or the process has exited)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return math.nan
    fields = stat.rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def sibling_slowdown(repeats: int = 3, loops: int = 2_000_000) -> float:
    """The CPU time a pure-Python loop takes while one busy process spins beside it, over its
    time alone (each the best of `repeats`). 1.0 where the machine's cores are independent;
    more where they share a physical core (SMT siblings, as a VM's vCPUs may be) or its
    caches. Then two processes give at most 2 / this of one process's throughput."""

    def loop() -> float:
        t0, s = time.process_time(), 0
        for i in range(loops):
            s += i * i
        return time.process_time() - t0

    alone = min(loop() for _ in range(repeats))
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.2)  # started, and spinning
        beside = min(loop() for _ in range(repeats))
    finally:
        busy.kill()
        busy.wait()
    return beside / alone
