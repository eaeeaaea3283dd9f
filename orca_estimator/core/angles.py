"""Yaw angle helpers: wrapping and the phase-jump handling of thesis Appendix B."""

from __future__ import annotations

import math

from orca_estimator.core.jit import register_jitable

TWO_PI = 2.0 * math.pi


@register_jitable
def wrap(angle: float) -> float:
    """Wrap to [-pi, pi)."""
    return (angle + math.pi) % TWO_PI - math.pi


class YawUnwrapper:
    """Turns wrapped camera yaw into a continuous angle (Appendix B's phase counter).

    The printed code adds +-2 pi when consecutive samples jump by more than 5 pi / 6; here the
    jump is taken to the nearest multiple of 2 pi, which is the same for any real motion at
    100 Hz and also right after a dropout."""

    def __init__(self) -> None:
        self._last: float | None = None

    def reset(self) -> None:
        self._last = None

    def __call__(self, yaw: float) -> float:
        if self._last is None:
            self._last = yaw
        else:
            self._last = self._last + wrap(yaw - self._last)
        return self._last
