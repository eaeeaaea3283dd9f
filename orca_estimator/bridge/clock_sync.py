"""Map the sensor PCB's sample clock (microseconds, wrapping at 2^32) to host time.

Each sample gives a pair (pcb time t, host receive time r) with r = offset + (1 + drift) t +
delay and delay >= 0 (transport, scheduling). Over a sliding window the line is fitted to the
lower envelope: the slope through the least-delayed sample of each half of the window, the
offset from the least-delayed sample overall. So the mapped stamp says when the sample was
taken, not when it was read; it is never later than the read itself.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field

WRAP = 1 << 32


@dataclass
class ClockSync:
    window: int = 2000  # samples
    refit_every: int = 50
    max_drift: float = 1e-3  # +-1000 ppm: a clock claiming more is not believed
    _pairs: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2000))
    _last_raw: int | None = None
    _wraps: int = 0
    _n: int = 0
    slope: float = 1.0  # host seconds per PCB second
    offset: float | None = None  # host time of PCB time 0 [s]
    resets: int = 0

    def __post_init__(self) -> None:
        self._pairs = collections.deque(maxlen=self.window)

    def unwrap(self, t_us: int) -> int:
        if self._last_raw is not None:
            if t_us < self._last_raw:
                if self._last_raw - t_us > WRAP // 2:
                    self._wraps += 1  # the 32-bit counter wrapped (every 71.6 min)
                else:
                    self.reset()  # the PCB clock went back: a firmware reset
                    self.resets += 1
        self._last_raw = t_us
        return t_us + self._wraps * WRAP

    def reset(self) -> None:
        self._pairs.clear()
        self._wraps = 0
        self._n = 0
        self.slope, self.offset = 1.0, None

    def add(self, t_us: int, host_s: float) -> float:
        """Record a sample read at host time host_s; returns its mapped stamp [s]."""
        t = self.unwrap(t_us) * 1e-6
        self._pairs.append((t, host_s))
        self._n += 1
        if self.offset is None or self._n % self.refit_every == 0:
            self._fit()
        elif host_s - self.slope * t < self.offset:
            # read sooner than the line allows: the lower envelope's new point, at once. Left to
            # the next refit, a line fitted while the bridge was starved (just after a reset,
            # say) stays late by that delay, and the next sample read late jumps by it.
            self.offset = host_s - self.slope * t
        return min(self.to_host(t), host_s)

    def to_host(self, t_s: float) -> float:
        return self.offset + self.slope * t_s

    def _fit(self) -> None:
        pairs = list(self._pairs)
        n = len(pairs)
        if n >= 20 and pairs[-1][0] - pairs[0][0] > 1.0:
            half = n // 2
            t1, r1 = min(pairs[:half], key=lambda p: p[1] - p[0])
            t2, r2 = min(pairs[half:], key=lambda p: p[1] - p[0])
            if t2 - t1 > 0.5:
                slope = (r2 - r1) / (t2 - t1)
                self.slope = min(1.0 + self.max_drift, max(1.0 - self.max_drift, slope))
        self.offset = min(r - self.slope * t for t, r in pairs)

    @property
    def drift_ppm(self) -> float:
        return (self.slope - 1.0) * 1e6
