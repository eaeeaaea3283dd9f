"""Single-track (bicycle) model of the thesis, chapter 3, with analytic Jacobians (chapter 4.2).

State x = [Px, vx, Py, vy, psi, psi_dot] (thesis table 1.1): position in the track frame [m],
velocity in the car frame [m/s], yaw [rad], yaw rate [rad/s]. Input u = [D, delta]: motor duty
[-] and front steering angle [rad]. Axes follow REP-103 (x forward, y left, z up, yaw CCW).

Departures from the printed text (the scan has slips; the physics decides):
- eq. 3.1: the global y velocity is sin(psi) vx + cos(psi) vy (printed: - cos(psi) vy).
- eq. 4.2: Euler steps of eq. 3.1 itself, i.e. vy += Ts (Fry + Ffy cos d)/m - Ts vx psi_dot and
  psi_dot += Ts (l1 Ffy cos d - l2 Fry)/Iz (printed: a sign slip on vy and Iz dropped on the right).
- Low speed: slip angles (eqs. 3.2, 3.3) use v = max(|vx|, vx_min) as the speed, so
  arctan(../vx) is finite at standstill and when reversing; below vx_min the tyres act as
  lateral dampers, which is what a rolling tyre does at walking pace.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from orca_estimator.core.jit import register_jitable
from orca_estimator.core.motor import motor_force
from orca_estimator.core.params import EstimatorParams
from orca_estimator.core.tyres import friction_ellipse_factor, lateral_force

PX, VX, PY, VY, PSI, PSI_DOT = range(6)
STATE_NAMES = ("Px", "vx", "Py", "vy", "psi", "psi_dot")
NX, NU = 6, 2


class TyreForces(NamedTuple):
    slip_angle_front: float  # [rad]
    slip_angle_rear: float  # [rad]
    Ffy: float  # front lateral force [N]
    Fry: float  # rear lateral force [N]
    Frx: float  # rear longitudinal force [N]
    Ffx: float = 0.0  # front longitudinal force, along the wheel [N]: the drive's front share


class ModelConstants(NamedTuple):
    """The model's parameters as the functions below take them, by field name. The compiled
    kernels (filters/compiled.py) take the same fields as a numpy record (constants_record)."""

    m: float
    iz: float
    lf: float
    lr: float
    cf: float
    cr: float
    ff_max: float
    fr_max: float
    degradation: bool
    ratio_max: float
    cm0: float
    c0: float
    c1: float
    frx_max: float
    c0_ramp: float
    cm1: float
    deadzone: float
    drive_front: float
    vx_min: float
    delta0: float
    fiala_law: bool  # tyres.lateral_force_law: fiala, else linear_saturated


def constants_record(c: ModelConstants) -> np.ndarray:
    """The constants as a one-element numpy record array, for the compiled kernels: numba reads
    its fields by name as it reads the tuple's, but takes the array in a fraction of the time it
    takes to unpack a 21-field tuple at every call (2 us here). Every record shares one dtype
    object: numba's dispatcher knows a record array's type by its dtype's identity, and takes
    an array of any other dtype object (a second car's, with one dtype each) 1.5 us slower."""
    return np.array([tuple(c)], dtype=_record_dtype(
        tuple((name, isinstance(v, bool)) for name, v in zip(c._fields, c, strict=True))))


@functools.cache
def _record_dtype(fields: tuple[tuple[str, bool], ...]) -> np.dtype:
    """The record dtype of constants_record: (name, is a bool) per field."""
    return np.dtype([(name, np.bool_ if is_bool else np.float64) for name, is_bool in fields])


@register_jitable
def wheel_forces(c: ModelConstants, vx: float, vy: float, r: float, duty: float, delta: float):
    """Slip angles, tyre forces and their partial derivatives (all floats), at the wheels'
    steering angle delta."""
    if vx > c.vx_min:
        s, ds = vx, 1.0
    elif vx < -c.vx_min:
        s, ds = -vx, -1.0
    else:
        s, ds = c.vx_min, 0.0
    nf = vy + c.lf * r
    nr = c.lr * r - vy
    alpha_f = delta - math.atan2(nf, s)  # thesis eq. 3.2
    alpha_r = math.atan2(nr, s)  # thesis eq. 3.3
    df = 1.0 / (s * s + nf * nf)
    dr = 1.0 / (s * s + nr * nr)
    # d alpha / d(vx, vy, r)
    af_vx, af_vy, af_r = nf * df * ds, -s * df, -c.lf * s * df
    ar_vx, ar_vy, ar_r = -nr * dr * ds, -s * dr, c.lr * s * dr

    fx, fx_d, fx_vx = motor_force(duty, vx, c.cm0, c.c0, c.c1, c.frx_max, c.c0_ramp, c.cm1,
                                  c.deadzone)
    k = c.drive_front  # the drive force split between the axles
    frx, frx_d, frx_vx = (1.0 - k) * fx, (1.0 - k) * fx_d, (1.0 - k) * fx_vx
    ffx, ffx_d, ffx_vx = k * fx, k * fx_d, k * fx_vx
    ffy, kf = lateral_force(alpha_f, c.cf, c.ff_max, c.fiala_law)  # thesis eq. 3.6, or Fiala
    fry0, kr = lateral_force(alpha_r, c.cr, c.fr_max, c.fiala_law)
    if c.degradation:  # thesis eq. 3.10; the rear's share of the limit as of the force
        eta, deta = friction_ellipse_factor(fx, c.frx_max, c.ratio_max)
    else:
        eta, deta = 1.0, 0.0
    fry = eta * fry0
    g = deta * fry0  # dFry/dFx
    kr *= eta
    return (
        alpha_f, alpha_r, ffy, fry, frx, ffx,
        kf * af_vx, kf * af_vy, kf * af_r, kf,  # dFfy/d(vx, vy, r, delta)
        kr * ar_vx + g * fx_vx, kr * ar_vy, kr * ar_r, g * fx_d,  # dFry/d(vx, vy, r, D)
        frx_vx, frx_d, ffx_vx, ffx_d,
    )


@register_jitable
def angles(psi: float, delta: float):
    """(cos psi, sin psi, cos delta, sin delta): what dynamics() and its Jacobian share."""
    return math.cos(psi), math.sin(psi), math.cos(delta), math.sin(delta)


@register_jitable
def dynamics(c: ModelConstants, vx: float, vy: float, r: float, trig, f):
    """dx/dt of eq. 3.1 from wheel_forces' f, with trig = angles(psi, delta) at the wheels'
    angle delta (the sign of the vy term in the global y velocity corrected)."""
    ffy, fry, frx, ffx = f[2], f[3], f[4], f[5]
    cp, sp, cd, sd = trig
    # the front drive force Ffx acts along the steered wheel, like Ffy across it
    return (
        vx * cp - vy * sp,
        (frx + ffx * cd - ffy * sd) / c.m + vy * r,
        vx * sp + vy * cp,
        (fry + ffx * sd + ffy * cd) / c.m - vx * r,
        r,
        (c.lf * ffy * cd + c.lf * ffx * sd - c.lr * fry) / c.iz,
    )


@register_jitable
def dynamics_jacobian(c: ModelConstants, vx: float, vy: float, r: float, trig, f):
    """The partials of dynamics(): 15 of the state (the order of _A_FLAT), then 6 of the input
    (d(vx', vy', psi_dot')/dD, then /d delta)."""
    (_, _, ffy, _, _, ffx, ff_vx, ff_vy, ff_r, ff_d, fr_vx, fr_vy, fr_r, fr_dd, frx_vx,
     frx_d, ffx_vx, ffx_d) = f
    m, iz, lf, lr = c.m, c.iz, c.lf, c.lr
    cp, sp, cd, sd = trig
    return (
        # d(Px')/d(vx, vy, psi)
        cp, -sp, -vx * sp - vy * cp,
        # d(Py')/d(vx, vy, psi)
        sp, cp, vx * cp - vy * sp,
        # d(vx')/d(vx, vy, r)
        (frx_vx + cd * ffx_vx - sd * ff_vx) / m, -sd * ff_vy / m + r, -sd * ff_r / m + vy,
        # d(vy')/d(vx, vy, r)
        (fr_vx + sd * ffx_vx + cd * ff_vx) / m - r, (fr_vy + cd * ff_vy) / m,
        (fr_r + cd * ff_r) / m - vx,
        # d(psi_dot')/d(vx, vy, r)
        (lf * cd * ff_vx + lf * sd * ffx_vx - lr * fr_vx) / iz,
        (lf * cd * ff_vy - lr * fr_vy) / iz, (lf * cd * ff_r - lr * fr_r) / iz,
        # input partials: d(vx', vy', psi_dot')/dD and /d delta
        (frx_d + cd * ffx_d) / m, (fr_dd + sd * ffx_d) / m,
        (lf * sd * ffx_d - lr * fr_dd) / iz,
        (-cd * ffy - sd * ff_d - sd * ffx) / m, (-sd * ffy + cd * ff_d + cd * ffx) / m,
        lf * (-sd * ffy + cd * ff_d + cd * ffx) / iz,
    )


class SingleTrackModel:
    """Continuous-time model f(x, u), its Jacobians, and the Euler discretisation (eq. 4.2)."""

    kinematic = False

    def __init__(self, params: EstimatorParams) -> None:
        v, t, mo = params.vehicle, params.tyres, params.motor
        self.params = params
        self.m = v.mass_kg
        self.iz = v.inertia_z_kg_m2
        self.lf = v.lf_m
        self.lr = v.lr_m
        self.cf = t.cornering_stiffness_front_n_per_rad
        self.cr = t.cornering_stiffness_rear_n_per_rad
        self.ff_max = t.saturation_force_front_n
        self.fr_max = t.saturation_force_rear_n
        self.degradation = t.rear_force_degradation
        self.ratio_max = t.friction_ellipse_ratio_max
        self.cm0, self.c0, self.c1 = mo.cm0_n, mo.c0_n, mo.c1_n_s_per_m
        self.frx_max = mo.frx_max_n
        self.c0_ramp = mo.c0_ramp_speed_mps
        self.cm1, self.deadzone = mo.cm1_n_s_per_m, mo.duty_deadzone
        self.drive_front = mo.drive_share_front
        self.vx_min = params.filter.low_speed_vx_min_mps
        self.delta0 = params.limits.steering_offset_rad  # the servo's trim
        self.constants = ModelConstants(
            self.m, self.iz, self.lf, self.lr, self.cf, self.cr, self.ff_max, self.fr_max,
            bool(self.degradation), self.ratio_max, self.cm0, self.c0, self.c1, self.frx_max,
            self.c0_ramp, self.cm1, self.deadzone, self.drive_front, self.vx_min, self.delta0,
            t.lateral_force_law == "fiala")
        self.constants_record = constants_record(self.constants)

    # -- forces --------------------------------------------------------------------------------
    def forces(self, vx: float, vy: float, r: float, duty: float, delta: float):
        """Slip angles, tyre forces and their partial derivatives (all floats), at the
        commanded steering angle delta (the trim is added here)."""
        return self._forces(vx, vy, r, duty, delta + self.delta0)

    def _forces(self, vx: float, vy: float, r: float, duty: float, delta: float):
        """forces() at the wheels' steering angle delta."""
        return wheel_forces(self.constants, vx, vy, r, duty, delta)

    def rear_drive_force(self, duty: float, vx: float) -> tuple[float, float]:
        """The rear axle's share of the drive force Frx and dFrx/dvx."""
        fx, _, fx_vx = motor_force(duty, vx, self.cm0, self.c0, self.c1, self.frx_max,
                                   self.c0_ramp, self.cm1, self.deadzone)
        k = 1.0 - self.drive_front
        return k * fx, k * fx_vx

    def tyre_forces(self, x: np.ndarray, u: np.ndarray) -> TyreForces:
        f = self.forces(float(x[VX]), float(x[VY]), float(x[PSI_DOT]), float(u[0]), float(u[1]))
        return TyreForces(f[0], f[1], f[2], f[3], f[4], f[5])

    # -- dynamics ------------------------------------------------------------------------------
    def derivatives(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt of eq. 3.1 (with the sign of the vy term in the global y velocity corrected)."""
        xdot, _ = self.evaluate(np.asarray(x, float).tolist(), np.asarray(u, float).tolist(), False)
        return np.array(xdot)

    def evaluate(self, x, u, jacobian: bool):
        """x, u: sequences of floats (lists are fastest). Returns (xdot, partials or None)."""
        _, vx, _, vy, psi, r = x
        c = self.constants
        delta = u[1] + c.delta0  # the wheels' angle
        f = wheel_forces(c, vx, vy, r, u[0], delta)
        trig = angles(psi, delta)
        xdot = dynamics(c, vx, vy, r, trig, f)
        if not jacobian:
            return xdot, None
        return xdot, dynamics_jacobian(c, vx, vy, r, trig, f)

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time A = df/dx (6x6) and B = df/du (6x2)."""
        _, a, b = self.linearise(np.asarray(x, float).tolist(), np.asarray(u, float).tolist())
        return a, b

    def linearise(self, x: list, u: list) -> tuple[tuple, np.ndarray, np.ndarray]:
        """dx/dt, A and B from one evaluation (x, u: lists of floats)."""
        xdot, j = self.evaluate(x, u, True)
        a = _A_BASE.copy()
        a.ravel()[_A_FLAT] = j[:15]
        b = np.zeros((NX, NU))
        b.ravel()[_B_FLAT] = j[15:21]
        return xdot, a, b

    def linearise_many(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
        """dx/dt [K, 6], A [K, 6, 6] and B [K, 6, 2] at K operating points (an MPC's stages)."""
        k = len(xs)
        xdot, jac = np.empty((k, NX)), np.empty((k, 21))
        for i, (x, u) in enumerate(zip(xs.tolist(), us.tolist())):
            xdot[i], j = self.evaluate(x, u, True)
            jac[i] = j[:21]
        a = np.tile(_A_BASE.ravel(), (k, 1))
        a[:, _A_FLAT] = jac[:, :15]
        b = np.zeros((k, NX * NU))
        b[:, _B_FLAT] = jac[:, 15:21]
        return xdot, a.reshape(k, NX, NX), b.reshape(k, NX, NU)

    def specific_force(self, x: np.ndarray, u: np.ndarray) -> tuple[tuple[float, float], tuple]:
        """What an accelerometer at the CoG reads, in the car frame: a_x = vx' - vy psi_dot =
        (Frx - Ffy sin d)/m, a_y = vy' + vx psi_dot = (Fry + Ffy cos d)/m (eq. 3.1 without the
        kinematic terms); and its partials d(a_x)/d(vx, vy, psi_dot), d(a_y)/d(vx, vy, psi_dot)."""
        xs = x.tolist()
        xdot, j = self.evaluate(xs, u.tolist(), True)
        vx, vy, r = xs[1], xs[3], xs[5]
        a = (xdot[1] - vy * r, xdot[3] + vx * r)
        return a, ((j[6], j[7] - r, j[8] - vy), (j[9] + r, j[10], j[11] + vx))

    # -- discretisation ------------------------------------------------------------------------
    def step(self, x: np.ndarray, u: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
        """Euler discretisation of eq. 3.1 over dt in `substeps` equal steps (thesis eq. 4.2)."""
        xs = np.asarray(x, float).tolist()
        us = np.asarray(u, float).tolist()
        h = dt / substeps
        for _ in range(substeps):
            xdot, _ = self.evaluate(xs, us, jacobian=False)
            xs = [a + h * b for a, b in zip(xs, xdot)]
        return np.array(xs)

    def step_jacobian_into(
        self, x: np.ndarray, u: np.ndarray, dt: float, substeps: int, f_out: np.ndarray,
        trapezoid: bool = False,
    ) -> np.ndarray:
        """Euler step of x (returned as a new array) and its state-transition Jacobian
        F = prod(I + h A_k), written into f_out (the EKF keeps one such array). The hot path of
        the plain-Python EKF.
        trapezoid: position and yaw by the trapezoid rule from the stepped velocities and yaw
        rate (F stays Euler's: the difference is second order in h)."""
        h = dt / substeps
        xs, us = x.tolist(), u.tolist()
        # from the identity every time: a product of several steps (this call's, or a previous
        # call's after a dropout) fills entries that one step leaves at identity
        f_out[:] = _IDENTITY
        for k in range(substeps):
            xdot, j = self.evaluate(xs, us, jacobian=True)
            fk = f_out if k == 0 else _IDENTITY.copy()
            fk.ravel()[_F_FLAT] = (
                h * j[0], h * j[1], h * j[2], h * j[3], h * j[4], h * j[5],
                1.0 + h * j[6], h * j[7], h * j[8], h * j[9], 1.0 + h * j[10], h * j[11], h,
                h * j[12], h * j[13], 1.0 + h * j[14],
            )
            if k > 0:
                f_out[:] = fk @ f_out
            x1 = [a + h * b for a, b in zip(xs, xdot)]
            if trapezoid:
                _trapezoid_kinematics(xs, x1, h)
            xs = x1
        return np.array(xs)


class KinematicModel(SingleTrackModel):
    """Constant car-frame velocity and yaw rate: no forces act (the tyre forces reported are
    still the single-track model's at the state). With the IMU, the accelerometer then measures
    the acceleration states and the centripetal terms (-vy r, vx r)."""

    kinematic = True  # filters/compiled.py: kinematic_dynamics in place of the forces

    def evaluate(self, x, u, jacobian: bool):
        _, vx, _, vy, psi, r = x
        xdot, jac = kinematic_dynamics(vx, vy, psi, r)
        return xdot, (jac if jacobian else None)


@register_jitable
def kinematic_dynamics(vx: float, vy: float, psi: float, r: float):
    """KinematicModel's dx/dt and partials (dynamics_jacobian's order)."""
    c, s = math.cos(psi), math.sin(psi)
    return ((vx * c - vy * s, 0.0, vx * s + vy * c, 0.0, r, 0.0),
            (c, -s, -vx * s - vy * c, s, c, vx * c - vy * s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
             0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


@register_jitable
def _trapezoid_kinematics(x0, x1, h: float) -> None:
    """Px, Py, psi of x1 by the trapezoid rule over the step from x0 (velocities, yaw rate of
    x1 as Euler stepped them). Euler's yaw lags by h^2/2 psi_dot'' per step: 10 mrad over a
    0.2 s turn-in at 200 Hz, the largest yaw error left with a gyro in a camera dropout."""
    psi1 = x0[PSI] + 0.5 * h * (x0[PSI_DOT] + x1[PSI_DOT])
    c0, s0 = math.cos(x0[PSI]), math.sin(x0[PSI])
    c1, s1 = math.cos(psi1), math.sin(psi1)
    x1[PX] = x0[PX] + 0.5 * h * (x0[VX] * c0 - x0[VY] * s0 + x1[VX] * c1 - x1[VY] * s1)
    x1[PY] = x0[PY] + 0.5 * h * (x0[VX] * s0 + x0[VY] * c0 + x1[VX] * s1 + x1[VY] * c1)
    x1[PSI] = psi1


_IDENTITY = np.eye(NX)
# Flat indices of the entries of F = I + h A that the model changes, in the order written above.
_F_FLAT = np.array([
    r * NX + c
    for r, c in (
        (PX, VX), (PX, VY), (PX, PSI), (PY, VX), (PY, VY), (PY, PSI),
        (VX, VX), (VX, VY), (VX, PSI_DOT), (VY, VX), (VY, VY), (VY, PSI_DOT), (PSI, PSI_DOT),
        (PSI_DOT, VX), (PSI_DOT, VY), (PSI_DOT, PSI_DOT),
    )
])

# The same entries of A itself (its psi row: d(psi')/d(psi_dot) = 1, in _A_BASE), and of B
_A_FLAT = np.array([r * NX + c for r, c in (
    (PX, VX), (PX, VY), (PX, PSI), (PY, VX), (PY, VY), (PY, PSI),
    (VX, VX), (VX, VY), (VX, PSI_DOT), (VY, VX), (VY, VY), (VY, PSI_DOT),
    (PSI_DOT, VX), (PSI_DOT, VY), (PSI_DOT, PSI_DOT))])
_A_BASE = np.zeros((NX, NX))
_A_BASE[PSI, PSI_DOT] = 1.0
_B_FLAT = np.array([r * NU + c for c, rows in ((0, (VX, VY, PSI_DOT)), (1, (VX, VY, PSI_DOT)))
                    for r in rows])
