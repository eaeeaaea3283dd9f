"""IMU and wheel samples that came ahead of the camera's frames, held in time order until the
frames catch up (pipeline.CarEstimator). A plain container: the pipeline decides what waits,
and counts what is dropped.

Fused on arrival, a sample more than history_s ahead of the newest frame would leave the frames
behind it too old to insert: a camera stream that runs behind the IMU (a slow camera PC, DDS
holding a topic back to resend one lost sample) would have every frame refused while the IMU
dead-reckoned alone, or read as a jump back in time.
"""

from __future__ import annotations

import bisect

Sample = tuple[float, str, tuple]  # (stamp [s], kind, measurement)


class WaitingSamples:
    """Samples sorted by stamp; at most window_s of them (the newest's stamp back)."""

    def __init__(self) -> None:
        self._w: list[Sample] = []

    def __len__(self) -> int:
        return len(self._w)

    def __bool__(self) -> bool:
        return bool(self._w)

    def add(self, t: float, kind: str, z: tuple, window_s: float) -> int:
        """Hold a sample; drop those more than window_s older than it. Returns how many."""
        w = self._w
        bisect.insort(w, (t, kind, z))
        oldest = t - window_s
        if w[0][0] >= oldest:
            return 0
        n = bisect.bisect_left(w, (oldest,))
        del w[:n]
        return n

    def has(self, t: float, kind: str) -> bool:
        """A sample of this kind with this stamp waits already (a duplicated message)."""
        w = self._w
        i = bisect.bisect_left(w, (t,))
        while i < len(w) and w[i][0] == t:
            if w[i][1] == kind:
                return True
            i += 1
        return False

    def take(self, upto: float, inclusive: bool = True) -> list[Sample]:
        """Remove and return, oldest first, the samples stamped up to `upto` (before it, where
        not inclusive)."""
        w = self._w
        n = bisect.bisect_right(w, (upto, "~")) if inclusive else bisect.bisect_left(w, (upto,))
        ready, self._w = w[:n], w[n:]
        return ready

    def keep_within(self, lo: float, hi: float) -> int:
        """Keep only the samples stamped in (lo, hi]; returns how many were dropped."""
        before = len(self._w)
        self._w = [s for s in self._w if lo < s[0] <= hi]
        return before - len(self._w)

    def newest(self) -> float | None:
        return self._w[-1][0] if self._w else None
