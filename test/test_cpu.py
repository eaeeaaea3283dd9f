"""eval.cpu: the CPU time of a process, and how much a busy neighbour slows this one."""

from __future__ import annotations

import math
import os
import subprocess
import sys

from orca_estimator.eval.cpu import cpu_seconds, sibling_slowdown


def test_cpu_seconds_counts_a_process_work_and_is_nan_once_it_has_gone() -> None:
    before = cpu_seconds(os.getpid())
    s = 0
    for i in range(3_000_000):
        s += i
    assert cpu_seconds(os.getpid()) - before > 0.02
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert math.isnan(cpu_seconds(proc.pid))


def test_sibling_slowdown_is_a_ratio_and_stops_its_busy_process() -> None:
    children = _children()
    ratio = sibling_slowdown(repeats=1, loops=200_000)
    assert math.isfinite(ratio) and 0.2 < ratio < 20.0
    assert _children() == children  # the busy process was killed and reaped


def _children() -> set[int]:
    """This process's live children (Linux)."""
    me = os.getpid()
    out = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == me:
                out.add(int(entry))
    return out
