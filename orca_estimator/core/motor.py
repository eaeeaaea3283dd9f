"""Drive force from the motor duty (thesis eq. 3.4)."""

from __future__ import annotations

from orca_estimator.core.jit import register_jitable


@register_jitable
def motor_force(
    duty: float,
    vx: float,
    cm0: float,
    c0: float,
    c1: float,
    frx_max: float,
    c0_ramp: float,
    cm1: float = 0.0,
    deadzone: float = 0.0,
) -> tuple[float, float, float]:
    """Fx = (CM0 - CM1*vx)*D' - C0 - C1*vx, saturated at +-frx_max (Appendix B), where
    D' = D - deadzone beyond the dead zone (D + deadzone below -deadzone), else 0.

    Departure from the printed eq. 3.4: C0 is a resistance, so it opposes motion; it ramps
    linearly to zero for |vx| < c0_ramp, or a car standing at D = 0 would drive backwards.
    CM1 is the back-EMF term of Liniger's model; with CM1 = 0 and no dead zone this is eq. 3.4.
    Returns (Fx, dFx/dD, dFx/dvx).
    """
    if vx >= c0_ramp:
        res, dres = c0, 0.0
    elif vx <= -c0_ramp:
        res, dres = -c0, 0.0
    else:
        res, dres = c0 * vx / c0_ramp, c0 / c0_ramp
    gain = cm0 - cm1 * vx
    if deadzone == 0.0:
        d_eff, d_gain = duty, gain
    elif duty > deadzone:
        d_eff, d_gain = duty - deadzone, gain
    elif duty < -deadzone:
        d_eff, d_gain = duty + deadzone, gain
    else:
        d_eff, d_gain = 0.0, 0.0
    frx = gain * d_eff - res - c1 * vx
    if frx > frx_max:
        return frx_max, 0.0, 0.0
    if frx < -frx_max:
        return -frx_max, 0.0, 0.0
    return frx, d_gain, -cm1 * d_eff - dres - c1
