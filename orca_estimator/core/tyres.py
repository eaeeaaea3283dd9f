"""Lateral tyre force laws. Scalar functions on floats: they sit on the filter's hot path."""

from __future__ import annotations

import math

from orca_estimator.core.jit import register_jitable


@register_jitable
def linear_saturated(alpha: float, stiffness: float, f_max: float) -> tuple[float, float]:
    """Fy = C_alpha * alpha, saturated at +-f_max (thesis eq. 3.6). Returns (Fy, dFy/dalpha)."""
    fy = stiffness * alpha
    if fy > f_max:
        return f_max, 0.0
    if fy < -f_max:
        return -f_max, 0.0
    return fy, stiffness


@register_jitable
def friction_ellipse_factor(fx: float, fx_max: float, ratio_max: float) -> tuple[float, float]:
    """eta = sqrt(1 - (Fx/Fx_max)^2), the share of lateral grip left (thesis eqs. 3.7-3.9).

    The printed eq. 3.9 reads (Fy_max/Fx_max)*sqrt(Fx_max^2 - Fx^2), which has units of N; the
    ellipse of eq. 3.7 gives the dimensionless factor used here, applied to the whole curve
    (fig. 3.5). |Fx|/Fx_max is clipped at ratio_max, so eta never reaches 0 and the Jacobian
    stays finite where |Fx| reaches Fx_max. Returns (eta, deta/dFx).
    """
    rho = fx / fx_max
    if rho >= ratio_max or rho <= -ratio_max:
        return math.sqrt(1.0 - ratio_max * ratio_max), 0.0
    eta = math.sqrt(1.0 - rho * rho)
    return eta, -rho / (fx_max * eta)


def pacejka(alpha: float, b: float, c: float, d: float) -> float:
    """Simplified magic formula Fy = D sin(C atan(B alpha)) (thesis eq. 3.5 with E = 0)."""
    return d * math.sin(c * math.atan(b * alpha))
