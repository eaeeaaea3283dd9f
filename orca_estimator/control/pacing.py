"""How often a late MPC solves, and how cautious its plan is.

On a busy machine a solve that takes 3 ms alone can take 50 ms of wall time. A controller that
still solves every period sends each command a solve late and then holds it, and at the tyres'
limit that spins the car (bench/mpc_late.py). The pacer measures the solves' wall time and
answers with three things:
- `every`: solve once per that many periods and play the plan's later inputs in between
  (`MpccDriver.planned`), so the car keeps getting inputs on time;
- `expected_solve_s`: how far ahead of the state the plan must start, since the command goes
  out only when the solve is done;
- `caution`: the share of the tyres' linear range (and of the progress speed bound) the plan
  may use (`Mpcc.caution`): a plan acted on later, and updated less often, must keep further
  from the limit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from orca_estimator.control.mpcc import MpccConfig


@dataclass
class SolvePacer:
    """Until it has measured `warm_up` solves it assumes the worst: the plan played over the
    longest interval, at the least caution (a machine's load is not known at the start, and a
    standing start at full throttle on a late controller overshoots the first bend)."""

    config: MpccConfig
    window: int = 25  # solves the figures are taken over
    warm_up: int = 10
    every: int = 0  # set from the config in __post_init__
    caution: float = 0.0
    expected_solve_s: float = 0.0
    _times: deque[float] = field(default_factory=deque)

    def __post_init__(self) -> None:
        self.every = self.config.max_solve_interval
        self.caution = self.config.caution_min

    def record(self, solve_s: float) -> None:
        """One solve's wall time [s]; updates every, caution and expected_solve_s."""
        if not math.isfinite(solve_s) or solve_s < 0.0:
            return
        self._times.append(solve_s)
        if len(self._times) > self.window:
            self._times.popleft()
        if len(self._times) < self.warm_up:
            return
        c, t = self.config, sorted(self._times)  # 25 floats: plain Python beats numpy's setup
        self.expected_solve_s = percentile(t, 50.0)
        slow = percentile(t, 90.0)
        self.every = min(max(math.ceil(slow / (c.solve_budget_share * c.ts_s)), 1),
                         c.max_solve_interval)
        self.caution = caution(c, self.every, self.expected_solve_s)


def percentile(ordered: list[float], q: float) -> float:
    """The q-th percentile of sorted values, as numpy.percentile's default (linear) gives it."""
    pos = (len(ordered) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (pos - lo) * (ordered[hi] - ordered[lo])


def caution(c: MpccConfig, every: int, solve_s: float) -> float:
    """The share of the tyres' range for a plan solved every `every` periods and acted on
    solve_s after its state: 1 for a prompt controller, less as its loop delay grows."""
    late = (every - 1) + solve_s / c.ts_s  # loop delay beyond a prompt one [periods]
    return float(min(1.0, max(c.caution_min, 1.0 - c.caution_per_period * max(late - 0.5, 0.0))))
