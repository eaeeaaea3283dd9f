"""The simulator's "true" car: the ORCA model of alexliniger/MPCC (data/orca_mpcc/model.json).

It deliberately differs from the filter's model, as a real car does:
- Pacejka magic-formula lateral tyres, front and rear (not linear-saturated);
- drivetrain F_rx = Cm1 D - Cm2 D vx - Cr0 - Cr2 vx^2 (not eq. 3.4), limited by rear traction;
- rear friction ellipse (E_long, E_eps of model.json) on the combined rear force;
- integrated with RK4 at 1 kHz (not Euler at 100 Hz).
State and input layout are the filter's: x = [Px, vx, Py, vy, psi, psi_dot], u = [D, delta].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from orca_estimator.core.tyres import pacejka
from orca_estimator.track import orca_model


def specific_force(x, xdot) -> tuple[float, float]:
    """What an accelerometer at the CoG reads in the car frame, from the state and its
    derivative: (vx' - vy psi_dot, vy' + vx psi_dot) [m/s^2]."""
    return xdot[1] - x[3] * x[5], xdot[3] + x[1] * x[5]


@dataclass(frozen=True)
class PlantParams:
    m: float
    Iz: float
    lf: float
    lr: float
    Bf: float
    Cf: float
    Df: float
    Br: float
    Cr: float
    Dr: float
    Cm1: float
    Cm2: float
    Cr0: float
    Cr2: float
    E_long: float
    E_eps: float
    vx_min: float = 0.05  # slip-angle speed floor of the plant [m/s]
    cr0_ramp: float = 0.02  # rolling resistance opposes motion, ramped below this |vx| [m/s]
    ellipse_ratio_max: float = 0.98  # a fully spinning rear keeps ~20 % of its lateral grip

    @classmethod
    def orca(cls, **overrides: float) -> PlantParams:
        d = orca_model()
        keys = ("m", "Iz", "lf", "lr", "Bf", "Cf", "Df", "Br", "Cr", "Dr",
                "Cm1", "Cm2", "Cr0", "Cr2", "E_long", "E_eps")
        return cls(**{**{k: float(d[k]) for k in keys}, **overrides})

    @property
    def frx_traction_max(self) -> float:
        """Largest rear longitudinal force: the friction ellipse at zero lateral force,
        (E_long Frx)^2 + Fry^2 <= (E_eps Dr)^2 as in the MPCC constraint."""
        return self.E_eps * self.Dr / self.E_long


@dataclass(frozen=True)
class PlantForces:
    slip_angle_front: float
    slip_angle_rear: float
    Ffy: float
    Fry: float
    Frx: float


class OrcaPlant:
    def __init__(self, p: PlantParams | None = None) -> None:
        self.p = p or PlantParams.orca()

    def forces(self, x, u) -> PlantForces:
        p = self.p
        _, vx, _, vy, _, r = x
        duty, delta = u
        s = max(abs(vx), p.vx_min)
        alpha_f = delta - math.atan2(vy + p.lf * r, s)
        alpha_r = math.atan2(p.lr * r - vy, s)
        ramp = max(-1.0, min(1.0, vx / p.cr0_ramp))
        frx = p.Cm1 * duty - p.Cm2 * duty * vx - p.Cr0 * ramp - p.Cr2 * vx * abs(vx)
        fx_max = p.frx_traction_max
        frx = max(-fx_max, min(fx_max, frx))
        rho = min(abs(frx) / fx_max, p.ellipse_ratio_max)
        ffy = pacejka(alpha_f, p.Bf, p.Cf, p.Df)
        fry = pacejka(alpha_r, p.Br, p.Cr, p.Dr) * math.sqrt(1.0 - rho * rho)
        return PlantForces(alpha_f, alpha_r, ffy, fry, frx)

    def derivatives(self, x, u) -> tuple[list[float], PlantForces]:
        p = self.p
        _, vx, _, vy, psi, r = x
        f = self.forces(x, u)
        c, s = math.cos(psi), math.sin(psi)
        cd, sd = math.cos(u[1]), math.sin(u[1])
        xdot = [
            vx * c - vy * s,
            (f.Frx - f.Ffy * sd) / p.m + vy * r,
            vx * s + vy * c,
            (f.Fry + f.Ffy * cd) / p.m - vx * r,
            r,
            (p.lf * f.Ffy * cd - p.lr * f.Fry) / p.Iz,
        ]
        return xdot, f

    def step(self, x: list[float], u, h: float) -> list[float]:
        """One classic Runge-Kutta (RK4) step of h [s]."""
        k1, _ = self.derivatives(x, u)
        k2, _ = self.derivatives([a + 0.5 * h * b for a, b in zip(x, k1)], u)
        k3, _ = self.derivatives([a + 0.5 * h * b for a, b in zip(x, k2)], u)
        k4, _ = self.derivatives([a + h * b for a, b in zip(x, k3)], u)
        return [a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e)
                for a, b, c, d, e in zip(x, k1, k2, k3, k4)]


class FilterModelPlant:
    """The filter's own model (model.py) behind the plant interface: simulated data whose
    true parameters are known exactly, for validating identification."""

    def __init__(self, params) -> None:
        from orca_estimator.core.model import SingleTrackModel

        self.model = SingleTrackModel(params)

    def forces(self, x, u) -> PlantForces:
        f = self.model.tyre_forces(x, u)
        return PlantForces(f.slip_angle_front, f.slip_angle_rear, f.Ffy, f.Fry, f.Frx)

    def derivatives(self, x, u) -> tuple[list[float], PlantForces]:
        return list(self.model.derivatives(x, u)), self.forces(x, u)

    def step(self, x, u, h: float) -> list[float]:
        """One step of the filter's own integrator (Euler, thesis eq. 4.2): data whose model
        is exactly the filter's."""
        return list(self.model.step(x, u, h, substeps=1))
