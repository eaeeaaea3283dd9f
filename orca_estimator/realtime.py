"""Keeping a live node on the newest data: which inputs arrived too late to be worth processing.

A message's delay is the node's clock at arrival minus its stamp. That includes any offset
between the sender's clock and the node's, and the transport, so it is measured against the
smallest delay seen recently (the lower envelope, as the bridge maps the PCB clock): the excess
over it is the time the message waited in this process's queues. A message whose excess is above
the bound is shed (counted, not fused): a node that fell behind answers the newest frames at
once instead of working through a backlog. The offline replay sheds nothing.

With shallow KEEP_LAST queues a real backlog is a few hundred milliseconds at most: an excess
above `jump_s` is the sender's clock jumping (a restarted source, a replayed bag), not lateness.
Then the envelope starts again from this message, which goes on to the pipeline (that handles
the jump).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

ENVELOPE_WINDOW_S = 5.0  # the lower envelope follows clock drift over this long


@dataclass
class LagStats:
    seen: int = 0
    shed: int = 0
    last_excess_s: float = 0.0  # of the newest message
    worst_excess_s: float = 0.0  # since the last reset_period()
    shed_in_period: int = 0

    def reset_period(self) -> None:
        self.worst_excess_s = 0.0
        self.shed_in_period = 0


class LagGate:
    """Decides per message whether it is fresh enough to process. Not thread-safe (one per
    input stream, called from the node's executor)."""

    def __init__(self, max_lag_s: float, jump_s: float = 1.0,
                 window_s: float = ENVELOPE_WINDOW_S) -> None:
        self.max_lag_s = max_lag_s
        self.jump_s = jump_s
        self.window_s = window_s
        self._env: collections.deque[tuple[float, float]] = collections.deque()  # (now, delay)
        self.stats = LagStats()

    def fresh(self, now: float, stamp: float) -> bool:
        """True: process the message; False: it waited longer than max_lag_s here, shed it.
        Non-finite stamps are passed on (the pipeline rejects and counts them)."""
        st = self.stats
        st.seen += 1
        delay = now - stamp
        if self.max_lag_s <= 0.0 or not math.isfinite(delay):
            return True
        env = self._env
        while env and env[-1][1] >= delay:  # sliding-window minimum (monotonic deque)
            env.pop()
        env.append((now, delay))
        while env[0][0] < now - self.window_s:
            env.popleft()
        excess = delay - env[0][1]
        if excess >= self.jump_s:  # the sender's clock jumped back: start again from here
            env.clear()
            env.append((now, delay))
            excess = 0.0
        st.last_excess_s = excess
        st.worst_excess_s = max(st.worst_excess_s, excess)
        if excess > self.max_lag_s:
            st.shed += 1
            st.shed_in_period += 1
            return False
        return True
