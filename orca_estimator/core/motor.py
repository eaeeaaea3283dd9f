"""Longitudinal rear force from the motor duty (thesis eq. 3.4)."""

from __future__ import annotations


def motor_force(
    duty: float,
    vx: float,
    cm0: float,
    c0: float,
    c1: float,
    frx_max: float,
    c0_ramp: float,
) -> tuple[float, float, float]:
    """Frx = CM0*D - C0 - C1*vx, saturated at +-frx_max (Appendix B).

    Departure from the printed eq. 3.4: C0 is a resistance, so it opposes motion; it ramps
    linearly to zero for |vx| < c0_ramp, or a car standing at D = 0 would drive backwards.
    Returns (Frx, dFrx/dD, dFrx/dvx).
    """
    if vx >= c0_ramp:
        res, dres = c0, 0.0
    elif vx <= -c0_ramp:
        res, dres = -c0, 0.0
    else:
        res, dres = c0 * vx / c0_ramp, c0 / c0_ramp
    frx = cm0 * duty - res - c1 * vx
    if frx > frx_max:
        return frx_max, 0.0, 0.0
    if frx < -frx_max:
        return -frx_max, 0.0, 0.0
    return frx, cm0, -dres - c1
