"""CPU time of another process, for the benchmarks' and the rig's shares of a core."""

from __future__ import annotations

import math
import os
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
