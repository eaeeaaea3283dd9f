"""The filters' time update and camera update compiled with numba: the same arithmetic as
SingleTrackModel.step_jacobian_into, ThesisEKF.predict, FusionEKF.predict, kalman_update,
FusionEKF.imu_measurement and predict_horizon, in one call each instead of dozens of small numpy
operations.

The model itself is not written twice: wheel_forces, dynamics, dynamics_jacobian and
kinematic_dynamics (core/model.py) are plain Python that numba compiles inline here
(core/jit.register_jitable). What is written here is the loop around them, and
test/test_compiled.py keeps it equal to the plain-Python path, which stays the reference:
without numba, or with ORCA_COMPILED=0, the filters run that path (core/jit.COMPILED).

The kernels called from Python take the model's constants as a one-element record array
(SingleTrackModel.constants_record): numba unpacks a 21-field tuple argument at every call,
which cost more than a camera update's arithmetic. They write their arrays into arrays the
caller allocates (the `*_out` arguments) and return only numbers: numba wraps each array it
returns to Python in about 1 us, three times np.empty's cost, and a camera frame returned five.
The kernels they call (the `_` ones) return theirs, which inside numba costs nothing.

Compiled once per machine into numba's cache beside this file (`make` does it when it installs;
otherwise the first process to use the kernels compiles those it uses: an estimator_node's
first start took 42 to 45 s on this project's 2-core VM, the next ones a second)."""

from __future__ import annotations

import math
import warnings

import numpy as np
from numba import njit

from orca_estimator.core import jit
from orca_estimator.core.angles import wrap
from orca_estimator.core.model import (
    PSI,
    PSI_DOT,
    PX,
    PY,
    VX,
    VY,
    ModelConstants,
    _trapezoid_kinematics,
    angles,
    dynamics,
    dynamics_jacobian,
    kinematic_dynamics,
    wheel_forces,
)
from orca_estimator.core.motor import motor_force
from orca_estimator.core.stability import substep_count

# FusionEKF's IMU states after the six (d_ax, d_ay, b_gz, b_ax, b_ay): its layout, which
# test_compiled.py's IMU measurement test holds this to
DAX, DAY, BGZ, BAX, BAY = range(6, 11)


# Products of the filters' small matrices, as loops: numba's @ calls BLAS, whose call and the
# arrays it allocates cost more than the arithmetic of a 6x6 product (a camera frame's predict
# and update took 9 us with @).
@njit(cache=True)
def mat_mul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B, with A's zeros skipped: the filters' F and I - K H are mostly zeros. Each
    C[i, c] is still the sum over j in order, so where B is finite the result is the full
    loops' to the bit (a zero product added to a partial sum leaves it as it was)."""
    n, k = A.shape
    m = B.shape[1]
    C = np.zeros((n, m))
    for i in range(n):
        for j in range(k):
            a = A[i, j]
            if a != 0.0:
                for col in range(m):
                    C[i, col] += a * B[j, col]
    return C


@njit(cache=True)
def mat_vec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A @ v."""
    n, k = A.shape
    y = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(k):
            acc += A[i, j] * v[j]
        y[i] = acc
    return y


@njit(cache=True)
def mat_mul_t(A: np.ndarray, F: np.ndarray) -> np.ndarray:
    """A @ F.T, with F's zeros skipped (and no transposed view to read down its columns):
    C[i, c] sums A[i, j] F[c, j] over j in order, the full loops' result to the bit where A is
    finite."""
    n, m = A.shape[0], F.shape[0]
    C = np.zeros((n, m))
    for c in range(m):
        for j in range(F.shape[1]):
            f = F[c, j]
            if f != 0.0:
                for i in range(n):
                    C[i, c] += A[i, j] * f
    return C


@njit(cache=True)
def sandwich(F: np.ndarray, P: np.ndarray) -> np.ndarray:
    """F @ P @ F.T, with F's zeros skipped in both products (the same to the bit)."""
    return mat_mul_t(mat_mul(F, P), F)


@njit(cache=True)
def _derivatives(c, kinematic, x, u0, u1):
    vx, vy, psi, r = x[VX], x[VY], x[PSI], x[PSI_DOT]
    if kinematic:
        return kinematic_dynamics(vx, vy, psi, r)
    delta = u1 + c.delta0
    f = wheel_forces(c, vx, vy, r, u0, delta)
    trig = angles(psi, delta)
    return dynamics(c, vx, vy, r, trig, f), dynamics_jacobian(c, vx, vy, r, trig, f)


@njit(cache=True)
def _xdot(c, kinematic, x, u0, u1):
    """dx/dt alone (SingleTrackModel.evaluate without the partials)."""
    vx, vy, psi, r = x[VX], x[VY], x[PSI], x[PSI_DOT]
    if kinematic:
        return kinematic_dynamics(vx, vy, psi, r)[0]
    delta = u1 + c.delta0
    return dynamics(c, vx, vy, r, angles(psi, delta), wheel_forces(c, vx, vy, r, u0, delta))


@njit(cache=True)
def step_jacobian(c: ModelConstants, kinematic: bool, x: np.ndarray, u0: float, u1: float,
                  h: float, n: int, trapezoid: bool):
    """n Euler steps of h from x (its first six entries) and F = prod(I + h A_k), with c the
    constants (a record of constants_record inside the kernels, or the tuple):
    SingleTrackModel.step_jacobian_into."""
    xs = x[:6].copy()
    F = np.eye(6)
    Fk = np.eye(6)
    x1 = np.empty(6)
    for k in range(n):
        xd, j = _derivatives(c, kinematic, xs, u0, u1)
        Fk[:, :] = 0.0
        for i in range(6):
            Fk[i, i] = 1.0
        Fk[PX, VX], Fk[PX, VY], Fk[PX, PSI] = h * j[0], h * j[1], h * j[2]
        Fk[PY, VX], Fk[PY, VY], Fk[PY, PSI] = h * j[3], h * j[4], h * j[5]
        Fk[VX, VX], Fk[VX, VY], Fk[VX, PSI_DOT] = 1.0 + h * j[6], h * j[7], h * j[8]
        Fk[VY, VX], Fk[VY, VY], Fk[VY, PSI_DOT] = h * j[9], 1.0 + h * j[10], h * j[11]
        Fk[PSI, PSI_DOT] = h
        Fk[PSI_DOT, VX], Fk[PSI_DOT, VY] = h * j[12], h * j[13]
        Fk[PSI_DOT, PSI_DOT] = 1.0 + h * j[14]
        if k == 0:
            F[:, :] = Fk
        else:
            F = mat_mul(Fk, F)
        for i in range(6):
            x1[i] = xs[i] + h * xd[i]
        if trapezoid:
            _trapezoid_kinematics(xs, x1, h)
        xs[:] = x1
    return xs, F


@njit(cache=True)
def predict(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray, u0: float,
            u1: float, dtc: float, substeps: int, chunks: int, Q: np.ndarray, trapezoid: bool,
            x_out: np.ndarray, P_out: np.ndarray) -> None:
    """ThesisEKF.predict: per chunk of dtc, x and F in `substeps` steps, P = F P F^T + Q (Q
    already for dtc). ca: the model's constants_record."""
    x, P = _predict(ca[0], kinematic, x, P, u0, u1, dtc, substeps, chunks, Q, trapezoid)
    x_out[:], P_out[:, :] = x, P


@njit(cache=True)
def _predict(c, kinematic, x, P, u0, u1, dtc, substeps, chunks, Q, trapezoid):
    xs = x
    for _ in range(chunks):
        xs, F = step_jacobian(c, kinematic, xs, u0, u1, dtc / substeps, substeps, trapezoid)
        P = sandwich(F, P)
        P += Q
    return xs, P


@njit(cache=True)
def predict_segments(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray,
                     segments: np.ndarray, ts: float, substeps: int, Q: np.ndarray,
                     trapezoid: bool, x_out: np.ndarray, P_out: np.ndarray) -> None:
    """ThesisEKF.predict over each row (D, delta, dt) of segments in turn, each cut into chunks
    of at most ts as its plain path cuts it (stability.substep_count): one call for the pieces
    of input between two measurements instead of one call each."""
    x, P = _predict_segments(ca[0], kinematic, x, P, segments, ts, substeps, Q, trapezoid)
    x_out[:], P_out[:, :] = x, P


@njit(cache=True)
def _predict_segments(c, kinematic, x, P, segments, ts, substeps, Q, trapezoid):
    for k in range(segments.shape[0]):
        dt = segments[k, 2]
        if dt <= 0.0:
            continue
        chunks = substep_count(dt, ts, substeps) // substeps
        dtc = dt / chunks
        q = Q if dtc == ts else Q * (dtc / ts)
        x, P = _predict(c, kinematic, x, P, segments[k, 0], segments[k, 1], dtc, substeps,
                        chunks, q, trapezoid)
    return x, P


@njit(cache=True)
def predict_augmented(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray,
                      u0: float, u1: float, h: float, n: int, F: np.ndarray, Q: np.ndarray,
                      trapezoid: bool, x_out: np.ndarray, P_out: np.ndarray) -> None:
    """FusionEKF.predict with states after the six: F and Q are the cached step's (F's first
    six rows beyond column six carry h where a disturbance acts). n steps of h."""
    x, P = _predict_augmented(ca[0], kinematic, x, P, u0, u1, h, n, F, Q, trapezoid)
    x_out[:], P_out[:, :] = x, P


@njit(cache=True)
def _predict_augmented(c, kinematic, x, P, u0, u1, h, n, F, Q, trapezoid):
    F = F.copy()
    coupling, Fe = F[:6, 6:].copy(), F[6:, 6:].copy()
    nx = len(x)
    xs = x.copy()
    for _ in range(n):
        x6, F6 = step_jacobian(c, kinematic, xs, u0, u1, h, 1, trapezoid)
        rest = xs[6:].copy()
        x6 += mat_vec(coupling, rest)  # the disturbances acting over the step (Euler)
        xe = mat_vec(Fe, rest)
        xs = np.empty(nx)
        xs[:6] = x6
        xs[6:] = xe
        F[:6, :6] = F6
        P = sandwich(F, P)
        P += Q
    return xs, P


@njit(cache=True)
def camera_nis(P: np.ndarray, e: np.ndarray, R_diag: np.ndarray):
    """S = P[rows, rows] + R for the camera's rows (Px, Py, psi), its inverse by cofactors,
    and e^T S^-1 e: kalman.inv_sym3_and_nis. det <= 0 or not finite: nis NaN."""
    return _nis3(P, e, R_diag, PX, PY, PSI)


@njit(cache=True)
def _nis3(P, e, R_diag, i0, i1, i2):
    """camera_nis for any three rows i0, i1, i2 of P (the upper triangle read)."""
    a, b, cc = P[i0, i0] + R_diag[0], P[i0, i1], P[i0, i2]
    d, ee, f = P[i1, i1] + R_diag[1], P[i1, i2], P[i2, i2] + R_diag[2]
    A, B, C = d * f - ee * ee, cc * ee - b * f, b * ee - cc * d
    det = a * A + b * B + cc * C
    D, E, Fc = a * f - cc * cc, b * cc - a * ee, a * d - b * b
    Sinv = np.empty((3, 3))
    if not det > 0.0 or not np.isfinite(det):
        return Sinv, np.nan
    i = 1.0 / det
    A, B, C, D, E, Fc = A * i, B * i, C * i, D * i, E * i, Fc * i
    e0, e1, e2 = e[0], e[1], e[2]
    nis = (A * e0 * e0 + D * e1 * e1 + Fc * e2 * e2
           + 2.0 * (B * e0 * e1 + C * e0 * e2 + E * e1 * e2))
    Sinv[0, 0], Sinv[0, 1], Sinv[0, 2] = A, B, C
    Sinv[1, 0], Sinv[1, 1], Sinv[1, 2] = B, D, E
    Sinv[2, 0], Sinv[2, 1], Sinv[2, 2] = C, E, Fc
    return Sinv, nis


@njit(cache=True)
def camera_update(x: np.ndarray, P: np.ndarray, e: np.ndarray, R_diag: np.ndarray,
                  Sinv: np.ndarray):
    """kalman_update's row-selection path once admitted: K = P H^T S^-1, x + K e, and the
    Joseph form P+ = AP + (K R - AP H^T) K^T with AP = P - K H P, symmetrised."""
    PHt = np.empty((len(x), 3))
    PHt[:, 0], PHt[:, 1], PHt[:, 2] = P[:, PX], P[:, PY], P[:, PSI]
    K = mat_mul(PHt, Sinv)
    x1 = x + mat_vec(K, e)
    AP = P - mat_mul_t(K, PHt)
    M = K * R_diag
    M[:, 0] -= AP[:, PX]
    M[:, 1] -= AP[:, PY]
    M[:, 2] -= AP[:, PSI]
    AP += mat_mul_t(M, K)
    AP = 0.5 * (AP + AP.T)
    return x1, AP


@njit(cache=True)
def camera_fuse(x: np.ndarray, P: np.ndarray, e: np.ndarray, R_diag: np.ndarray,
                x_out: np.ndarray, P_out: np.ndarray) -> float:
    """camera_nis and camera_update in one call: x+ and P+ into the outputs, and the NIS. The
    update is made whatever the NIS; the caller keeps it only where the gate admits it (an
    outlier costs one update)."""
    Sinv, nis = camera_nis(P, e, R_diag)
    x_out[:], P_out[:, :] = camera_update(x, P, e, R_diag, Sinv)
    return nis


@njit(cache=True)
def camera_pose_fuse(x: np.ndarray, P: np.ndarray, zx: float, zy: float, zpsi: float,
                     R_diag: np.ndarray, x_out: np.ndarray, P_out: np.ndarray,
                     e_out: np.ndarray) -> float:
    """ThesisEKF.update_pose's innovation of a pose at the CoG (the yaw's wrapped) into e_out,
    and camera_fuse with it."""
    e_out[0], e_out[1], e_out[2] = zx - x[PX], zy - x[PY], wrap(zpsi - x[PSI])
    return camera_fuse(x, P, e_out, R_diag, x_out, P_out)


@njit(cache=True)
def predict_pose_fuse(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray,
                      segments: np.ndarray, ts: float, substeps: int, Q: np.ndarray,
                      trapezoid: bool, zx: float, zy: float, zpsi: float, R_diag: np.ndarray,
                      x_out: np.ndarray, P_out: np.ndarray, x1_out: np.ndarray,
                      P1_out: np.ndarray, e_out: np.ndarray) -> float:
    """predict_segments into (x_out, P_out), then camera_pose_fuse at the predicted state into
    (x1_out, P1_out, e_out): a camera frame's filter work in one call. Returns the NIS."""
    x, P = _predict_segments(ca[0], kinematic, x, P, segments, ts, substeps, Q, trapezoid)
    x_out[:], P_out[:, :] = x, P
    return camera_pose_fuse(x, P, zx, zy, zpsi, R_diag, x1_out, P1_out, e_out)


@njit(cache=True)
def augmented_pose_fuse(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray,
                        u0: float, u1: float, h: float, n: int, F: np.ndarray, Q: np.ndarray,
                        trapezoid: bool, zx: float, zy: float, zpsi: float,
                        R_diag: np.ndarray, x_out: np.ndarray, P_out: np.ndarray,
                        x1_out: np.ndarray, P1_out: np.ndarray, e_out: np.ndarray) -> float:
    """predict_augmented into (x_out, P_out), then camera_pose_fuse at the predicted state:
    FusionEKF's camera frame after one piece of input (n steps of h; n = 0: none), in one call.
    Returns the NIS."""
    x, P = _predict_augmented(ca[0], kinematic, x, P, u0, u1, h, n, F, Q, trapezoid)
    x_out[:], P_out[:, :] = x, P
    return camera_pose_fuse(x, P, zx, zy, zpsi, R_diag, x1_out, P1_out, e_out)


@njit(cache=True)
def augmented_imu_fuse(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray,
                       u0: float, u1: float, h: float, n: int, F: np.ndarray, Q: np.ndarray,
                       trapezoid: bool, gyro: float, accel_x: float, accel_y: float,
                       var_max: float, R: np.ndarray, x_out: np.ndarray, P_out: np.ndarray,
                       x1_out: np.ndarray, P1_out: np.ndarray, H_out: np.ndarray,
                       e_out: np.ndarray):
    """predict_augmented into (x_out, P_out), imu_measurement at the predicted state with the
    same input into (H_out, e_out), and dense_fuse with its rows of R into (x1_out, P1_out):
    FusionEKF's IMU sample after one piece of input (or none), in one call. Returns (NIS,
    rows)."""
    x, P = _predict_augmented(ca[0], kinematic, x, P, u0, u1, h, n, F, Q, trapezoid)
    x_out[:], P_out[:, :] = x, P
    rows = imu_measurement(ca, kinematic, x, P, gyro, accel_x, accel_y, u0, u1, var_max, H_out,
                           e_out)
    nis = dense_fuse(x, P, H_out[:rows], e_out[:rows], R[:rows, :rows], x1_out, P1_out)
    return nis, rows


@njit(cache=True)
def augmented_wheel_fuse(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray,
                         u0: float, u1: float, h: float, n: int, F: np.ndarray, Q: np.ndarray,
                         trapezoid: bool, omega: float, radius: float, c_kappa: float,
                         R: np.ndarray, x_out: np.ndarray, P_out: np.ndarray,
                         x1_out: np.ndarray, P1_out: np.ndarray, H_out: np.ndarray,
                         e_out: np.ndarray) -> float:
    """predict_augmented into (x_out, P_out), FusionEKF.wheel_measurement at the predicted
    state into (H_out [1, nx], e_out [1]), and dense_fuse into (x1_out, P1_out): a rear wheel
    speed after one piece of input (or none), in one call. Returns the NIS."""
    c = ca[0]
    x, P = _predict_augmented(c, kinematic, x, P, u0, u1, h, n, F, Q, trapezoid)
    x_out[:], P_out[:, :] = x, P
    vx = x[VX]
    fx, _, fx_vx = motor_force(u0, vx, c.cm0, c.c0, c.c1, c.frx_max, c.c0_ramp, c.cm1,
                               c.deadzone)
    k = 1.0 - c.drive_front  # SingleTrackModel.rear_drive_force
    frx, frx_vx = k * fx, k * fx_vx
    H_out[:, :] = 0.0
    H_out[0, VX] = (1.0 + frx / c_kappa + vx * frx_vx / c_kappa) / radius
    e_out[0] = omega - vx * (1.0 + frx / c_kappa) / radius
    return dense_fuse(x, P, H_out, e_out, R, x1_out, P1_out)


@njit(cache=True)
def dense_nis(P: np.ndarray, H: np.ndarray, e: np.ndarray, R: np.ndarray):
    """kalman_update with a dense H, up to the gate: P H^T, S = H P H^T + R (symmetrised),
    S^-1 (by cofactors for three rows, as kalman.inv_sym3_and_nis) and e^T S^-1 e. S singular
    or not positive definite (three rows): nis NaN."""
    PHt = mat_mul_t(P, H)
    S = mat_mul(H, PHt) + R
    S = 0.5 * (S + S.T)
    m = len(e)
    if m == 3:
        Sinv, nis = _nis3(S, e, np.zeros(3), 0, 1, 2)
        return PHt, Sinv, nis
    if m == 1:
        Sinv = np.empty((1, 1))
        if S[0, 0] == 0.0:
            return PHt, Sinv, np.nan
        Sinv[0, 0] = 1.0 / S[0, 0]
        return PHt, Sinv, e[0] * Sinv[0, 0] * e[0]
    Sinv = np.linalg.inv(S)
    return PHt, Sinv, np.sum(e * mat_vec(Sinv, e))


@njit(cache=True)
def dense_update(x: np.ndarray, P: np.ndarray, H: np.ndarray, e: np.ndarray, R: np.ndarray,
                 PHt: np.ndarray, Sinv: np.ndarray):
    """kalman_update with a dense H once admitted: K = P H^T S^-1, x + K e, and the Joseph
    form (I - K H) P (I - K H)^T + K R K^T, symmetrised."""
    K = mat_mul(PHt, Sinv)
    x1 = x + mat_vec(K, e)
    A = np.eye(len(x)) - mat_mul(K, H)
    P1 = sandwich(A, P) + mat_mul_t(mat_mul(K, R), K)
    return x1, 0.5 * (P1 + P1.T)


@njit(cache=True)
def horizon(ca: np.ndarray, kinematic: bool, x0: np.ndarray, plan: np.ndarray, steps: int,
            ts: float, substeps: int, d: np.ndarray, phi_xy: float, phi_r: float,
            X: np.ndarray, alpha_front: np.ndarray, alpha_rear: np.ndarray) -> None:
    """predict_horizon: Euler steps of ts / substeps from x0 with plan[k] (D, delta) held over
    step k, the disturbances d = (x, y, yaw) added and decaying; the states into X
    [steps + 1, 6] and the front and rear slip angles at each into alpha_front, alpha_rear."""
    c = ca[0]
    x = x0[:6].copy()
    dx, dy, dr = d[0], d[1], d[2]
    h = ts / substeps
    for k in range(steps + 1):
        X[k, :] = x
        u0, u1 = plan[k, 0], plan[k, 1]
        f = wheel_forces(c, x[VX], x[VY], x[PSI_DOT], u0, u1 + c.delta0)
        alpha_front[k], alpha_rear[k] = f[0], f[1]
        if k == steps:
            break
        for _ in range(substeps):
            xd = _xdot(c, kinematic, x, u0, u1)
            for i in range(6):
                x[i] = x[i] + h * xd[i]
        if dx != 0.0 or dy != 0.0 or dr != 0.0:
            x[VX] += ts * dx
            x[VY] += ts * dy
            x[PSI_DOT] += ts * dr
            dx, dy, dr = dx * phi_xy, dy * phi_xy, dr * phi_r


@njit(cache=True)
def imu_measurement(ca: np.ndarray, kinematic: bool, x: np.ndarray, P: np.ndarray, gyro: float,
                    accel_x: float, accel_y: float, u0: float, u1: float, var_max: float,
                    H_out: np.ndarray, e_out: np.ndarray) -> int:
    """FusionEKF.imu_measurement, in its state layout (DAX .. BAY): H and the innovation into
    the first rows of H_out [3, nx] and e_out [3], and how many rows: the gyro's alone (1)
    while the velocity variance exceeds var_max, else 3."""
    c = ca[0]
    H_out[:, :] = 0.0
    H_out[0, PSI_DOT] = H_out[0, BGZ] = 1.0
    if P[VX, VX] > var_max or P[VY, VY] > var_max:
        e_out[0] = gyro - x[PSI_DOT] - x[BGZ]
        return 1
    xd, j = _derivatives(c, kinematic, x, u0, u1)
    vx, vy, r = x[VX], x[VY], x[PSI_DOT]
    ax, ay = xd[1] - vy * r, xd[3] + vx * r  # SingleTrackModel.specific_force
    if abs(vx) > c.vx_min:
        H_out[1, VX], H_out[1, VY], H_out[1, PSI_DOT] = j[6], j[7] - r, j[8] - vy
        H_out[2, VX], H_out[2, VY], H_out[2, PSI_DOT] = j[9] + r, j[10], j[11] + vx
    H_out[1, DAX] = H_out[1, BAX] = H_out[2, DAY] = H_out[2, BAY] = 1.0
    e_out[0] = gyro - (x[PSI_DOT] + x[BGZ])
    e_out[1] = accel_x - (ax + x[DAX] + x[BAX])
    e_out[2] = accel_y - (ay + x[DAY] + x[BAY])
    return 3


@njit(cache=True)
def tyre_forces(ca: np.ndarray, vx: float, vy: float, r: float, duty: float, delta: float):
    """SingleTrackModel.tyre_forces' numbers at the commanded steering angle delta: (slip angle
    front, rear, Ffy, Fry, Frx, Ffx)."""
    c = ca[0]
    f = wheel_forces(c, vx, vy, r, duty, delta + c.delta0)
    return f[0], f[1], f[2], f[3], f[4], f[5]


@njit(cache=True)
def dense_fuse(x: np.ndarray, P: np.ndarray, H: np.ndarray, e: np.ndarray, R: np.ndarray,
               x_out: np.ndarray, P_out: np.ndarray) -> float:
    """dense_nis and dense_update in one call, as camera_fuse."""
    PHt, Sinv, nis = dense_nis(P, H, e, R)
    x_out[:], P_out[:, :] = dense_update(x, P, H, e, R, PHt, Sinv)
    return nis


@njit(cache=True)
def positive_definite(x: np.ndarray, P: np.ndarray) -> bool:
    """kalman.positive_definite: x and P finite, and a Cholesky factor of (P + P^T) / 2 exists
    (every pivot > 0), by the textbook loop (LAPACK's potrf fails at the same pivots, up to
    rounding of a pivot within a few ulp of zero)."""
    n = P.shape[0]
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    for i in range(n):
        for j in range(n):
            if not np.isfinite(P[i, j]):
                return False
    L = np.zeros((n, n))
    for j in range(n):
        d = 0.5 * (P[j, j] + P[j, j])
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            a = 0.5 * (P[i, j] + P[j, i])
            for k in range(j):
                a -= L[i, k] * L[j, k]
            L[i, j] = a / L[j, j]
    return True


@njit(cache=True)
def finite_sum(x: np.ndarray, P: np.ndarray) -> float:
    """sum(x) + sum(P): NaN or Inf where any entry is (the pipeline's check of an estimate)."""
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i]
    t = 0.0
    for i in range(P.shape[0]):
        for j in range(P.shape[1]):
            t += P[i, j]
    return s + t


@njit(cache=True)
def checked_tyre_forces(ca: np.ndarray, x: np.ndarray, P: np.ndarray, duty: float,
                        delta: float):
    """tyre_forces at x's vx, vy and yaw rate, and with them finite_sum(x, P) plus the forces'
    sum: NaN or Inf where any number of the estimate is (the pipeline's check, in the same
    call)."""
    f = tyre_forces(ca, x[VX], x[VY], x[PSI_DOT], duty, delta)
    total = finite_sum(x, P) + f[0] + f[1] + f[2] + f[3] + f[4] + f[5]
    return f[0], f[1], f[2], f[3], f[4], f[5], total


_warm = False


def warm() -> None:
    """Compile every kernel (or load it from the cache) on small inputs, once per process:
    a live node does it before its first frame, which would otherwise wait for it. Where numba
    cannot compile them (another numba than this was written for), a warning, and the plain
    path from then on."""
    global _warm
    if _warm:
        return
    _warm = True
    try:
        _compile_all()
    except Exception as exc:
        jit.COMPILED = False
        warnings.warn(f"orca_estimator: the compiled kernels failed ({type(exc).__name__}: "
                      f"{exc}); the filters run as plain Python", RuntimeWarning, stacklevel=2)


def _compile_all() -> None:
    from orca_estimator.core.model import SingleTrackModel
    from orca_estimator.core.params import default_params_path, load_params

    c = SingleTrackModel(load_params(default_params_path())).constants_record
    x, P, Q = np.zeros(6), np.eye(6), np.eye(6)
    xo, Po, eo = np.empty(6), np.empty((6, 6)), np.empty(3)
    x8, P8 = np.zeros(8), np.eye(8)
    tyre_forces(c, 1.0, 0.0, 0.0, 0.1, 0.0)
    checked_tyre_forces(c, x, P, 0.1, 0.0)
    for kinematic in (False, True):
        predict(c, kinematic, x, P, 0.1, 0.0, 0.01, 1, 1, Q, False, xo, Po)
        predict_segments(c, kinematic, x, P, np.zeros((2, 3)), 0.01, 1, Q, False, xo, Po)
        predict_augmented(c, kinematic, x8, P8, 0.1, 0.0, 0.01, 1, P8, P8, True, x8.copy(),
                          P8.copy())
        horizon(c, kinematic, x, np.zeros((11, 2)), 10, 0.01, 1, np.zeros(3), 0.9, 0.9,
                np.empty((11, 6)), np.empty(11), np.empty(11))
        imu_measurement(c, kinematic, np.zeros(11), np.eye(11), 0.0, 0.0, 0.0, 0.1, 0.0, 1.0,
                        np.empty((3, 11)), eo)
        x11, P11 = np.zeros(11), np.eye(11)
        augmented_pose_fuse(c, kinematic, x11, P11, 0.1, 0.0, 0.01, 1, P11, P11, False, 0.0,
                            0.0, 0.0, np.ones(3), x11.copy(), P11.copy(), x11.copy(),
                            P11.copy(), eo)
        augmented_imu_fuse(c, kinematic, x11, P11, 0.1, 0.0, 0.01, 1, P11, P11, False, 0.0,
                           0.0, 0.0, 1.0, np.eye(3), x11.copy(), P11.copy(), x11.copy(),
                           P11.copy(), np.empty((3, 11)), eo)
        augmented_wheel_fuse(c, kinematic, x11, P11, 0.1, 0.0, 0.01, 1, P11, P11, False, 0.0,
                             0.01, 10.0, np.eye(1), x11.copy(), P11.copy(), x11.copy(),
                             P11.copy(), np.empty((1, 11)), np.empty(1))
        predict_pose_fuse(c, kinematic, x, P, np.zeros((1, 3)), 0.01, 1, Q, False, 0.0, 0.0,
                          0.0, np.ones(3), xo, Po, xo.copy(), Po.copy(), eo)
    camera_fuse(x, P, np.zeros(3), np.ones(3), xo, Po)
    camera_pose_fuse(x, P, 0.0, 0.0, 0.0, np.ones(3), xo, Po, eo)
    positive_definite(x, P)
    finite_sum(x, P)
    for m in (1, 3):
        dense_fuse(x, P, np.ones((m, 6)), np.zeros(m), np.eye(m), xo, Po)

if __name__ == "__main__":
    warm()
