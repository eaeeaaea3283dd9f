"""Lateral tyre force laws. Scalar functions on floats: they sit on the filter's hot path
(lateral_force, the params' choice of law); lateral_force_many is the same choice over arrays,
for offline identification and the tools."""

from __future__ import annotations

import math

import numpy as np

from orca_estimator.core.jit import register_jitable

LATERAL_FORCE_LAWS = ("linear_saturated", "fiala")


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
def fiala(alpha: float, stiffness: float, f_max: float) -> tuple[float, float]:
    """Fiala's brush tyre with one friction coefficient (Pacejka, Tire and Vehicle Dynamics,
    ch. 3; as in Hindiyeh and Gerdes' drift controller): with z = tan(alpha),
    Fy = C z - C^2/(3 Fmax) |z| z + C^3/(27 Fmax^2) z^3 up to the full-sliding slip
    tan(alpha_sl) = 3 Fmax / C, and +-Fmax beyond. The same two parameters as
    linear_saturated (initial slope C, limit Fmax), but the grip falls off gradually towards
    the limit, as the DART car's measured curves do (docs/real_data.md). Returns (Fy, dFy/dalpha),
    continuous at alpha_sl."""
    z_sl = 3.0 * f_max / stiffness
    if -0.5 * math.pi < alpha < 0.5 * math.pi:
        z = math.tan(alpha)
        if -z_sl < z < z_sl:
            a = abs(z)
            k = stiffness / f_max
            fy = stiffness * z * (1.0 - k * a / 3.0 + k * k * z * z / 27.0)
            dfy_dz = stiffness * (1.0 - 2.0 * k * a / 3.0 + k * k * z * z / 9.0)
            return fy, dfy_dz * (1.0 + z * z)
    return (f_max if alpha > 0.0 else -f_max), 0.0


@register_jitable
def lateral_force(alpha: float, stiffness: float, f_max: float,
                  fiala_law: bool) -> tuple[float, float]:
    """The lateral force law the params choose (tyres.lateral_force_law): (Fy, dFy/dalpha)."""
    if fiala_law:
        return fiala(alpha, stiffness, f_max)
    return linear_saturated(alpha, stiffness, f_max)


def lateral_force_many(alpha: np.ndarray, stiffness: float, f_max: float,
                       fiala_law: bool) -> np.ndarray:
    """lateral_force()'s force over an array of slip angles."""
    if fiala_law:
        return fiala_many(alpha, stiffness, f_max)
    return np.minimum(np.maximum(stiffness * alpha, -f_max), f_max)


def fiala_many(alpha: np.ndarray, stiffness: float, f_max: float) -> np.ndarray:
    """fiala()'s force over an array of slip angles."""
    z = np.tan(np.clip(alpha, -1.5, 1.5))
    k = stiffness / f_max
    fy = stiffness * z * (1.0 - k * np.abs(z) / 3.0 + k * k * z * z / 27.0)
    inside = (np.abs(z) < 3.0 / k) & (np.abs(alpha) < 0.5 * math.pi)
    return np.where(inside, fy, np.sign(alpha) * f_max)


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
