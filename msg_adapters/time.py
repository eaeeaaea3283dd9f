"""builtin_interfaces/Time <-> float seconds."""

from __future__ import annotations

from builtin_interfaces.msg import Time


def to_sec(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _split(t: float) -> tuple[int, int]:
    sec = int(t // 1)
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return sec, nanosec


def from_sec(t: float) -> Time:
    sec, nanosec = _split(t)
    return Time(sec=sec, nanosec=nanosec)


def fill_stamp(stamp: Time, t: float) -> None:
    """Set an existing Time to t seconds (refilling messages: no new object)."""
    stamp.sec, stamp.nanosec = _split(t)


def is_zero(stamp: Time) -> bool:
    return stamp.sec == 0 and stamp.nanosec == 0
