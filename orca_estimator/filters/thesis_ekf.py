"""The thesis' Extended Kalman Filter (chapters 2.3 and 4) over the single-track model.

Riccati-form EKF, eqs. 2.1-2.7, in the usual predict-then-update order:
    x_{k|k-1} = f(x_{k-1|k-1}, u)                          (2.6)
    P_{k|k-1} = F P F^T + Q                                 (2.7, f_v = I: additive noise)
and the measurement update of filters.kalman (eqs. 2.1-2.5). The camera measures Px, Py and psi
(rows 0, 2, 4 of the state): H is a row selection. The filter is hand-written rather than built
on filterpy's ExtendedKalmanFilter for speed: bench/bench_ekf_step.py measures both on the same
model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from orca_estimator.core import jit
from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate
from orca_estimator.core.model import NX, PSI_DOT, VX, VY, SingleTrackModel, TyreForces
from orca_estimator.core.params import EstimatorParams
from orca_estimator.core.stability import stable_substeps
from orca_estimator.filters.camera import camera_r, cog_pose, marker_measurement
from orca_estimator.filters.kalman import (
    CAMERA_ROWS,
    NONFINITE,
    CameraFilter,
    FilterState,
    Gate,
    Rates,
    Update,
    camera_gated,
    kalman_update,
    kernels_take,
    positive_definite,
    substep_count,
)

if jit.NUMBA:
    from orca_estimator.filters import compiled

CAM = CAMERA_ROWS  # Px, Py, psi: the camera's rows of the state (a view, not a copy)
_RATES = np.array([VX, VY, PSI_DOT])  # the rows an input acts on within a step
_RATES_BLOCK = np.ix_(_RATES, _RATES)


def tyre_forces(model: SingleTrackModel, x: np.ndarray, u: np.ndarray) -> TyreForces:
    """model.tyre_forces(x, u), by the compiled kernel where there is one (a fifth of the time)."""
    if jit.COMPILED:
        return TyreForces(*compiled.tyre_forces(model.constants_record, float(x[VX]),
                                                float(x[VY]), float(x[PSI_DOT]), float(u[0]),
                                                float(u[1])))
    return model.tyre_forces(x, u)


def checked_tyre_forces(model: SingleTrackModel, x: np.ndarray, P: np.ndarray, u: np.ndarray,
                        ) -> tuple[TyreForces, bool | None]:
    """tyre_forces, and whether x, P and the forces are all finite (Estimate.finite), in one
    compiled call; without the kernels, None: the pipeline checks the estimate itself."""
    if kernels_take(x, P):
        *f, total = compiled.checked_tyre_forces(model.constants_record, x, P, float(u[0]),
                                                  float(u[1]))
        return TyreForces(*f), math.isfinite(total)
    return model.tyre_forces(x, u), None


class ThesisEKF(CameraFilter):
    """State [Px, vx, Py, vy, psi, psi_dot]; measurement [Px, Py, psi] from the camera."""

    name = "thesis_ekf"

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self.model = SingleTrackModel(params)
        n, f = params.noise, params.filter
        # Q per Ts step (eq. 3.11), scaled by dt / Ts for other steps
        self.Q = np.diag(
            [n.q_px_m2, n.q_vx_m2_s2, n.q_py_m2, n.q_vy_m2_s2, n.q_yaw_rad2, n.q_yaw_rate_rad2_s2]
        )
        self.R = self._R_file = camera_r(params, wobble_states=False)
        self.ts_s = f.ts_s
        self.substeps = stable_substeps(params)  # filter.substeps, more if Euler needs them
        self.trapezoid = f.trapezoid_kinematics
        self.camera_gate = Gate(f.gate_chi2, f.gate_max_consecutive, steps=True,
                                fault_max_consecutive=f.gate_fault_max_consecutive)
        self.marker = params.marker
        self._F = np.eye(NX)  # the state-transition Jacobian, refilled by each predict
        self._one_row = np.empty((1, 3))  # (D, delta, dt) of one piece of input, for the kernels
        self.x = np.zeros(NX)
        self.P = np.eye(NX)
        self._initialized = False

    @property
    def R(self) -> np.ndarray:
        """The camera's measurement covariance (3x3)."""
        return self._R

    @R.setter
    def R(self, value: np.ndarray) -> None:
        self._R = value
        self._R_diag = np.diagonal(value).copy()  # what the compiled update takes

    def scale_camera_noise(self, scale: Sequence[float]) -> None:
        self.R = np.diag(np.diagonal(self._R_file) * np.asarray(scale, float))

    # -- lifecycle -----------------------------------------------------------------------------

    def reset(self) -> None:
        self._initialized = False
        self.camera_gate.clear()

    def initialize(self, z: np.ndarray, rates: Rates | None = None) -> None:
        """Start at the measured pose, at rest (or at `rates`), with a broad velocity prior
        (cf. Appendix B)."""
        f = self.params.filter
        z = cog_pose(z, self.marker)
        vx, vy, r = rates or (0.0, 0.0, 0.0)
        self.x = np.array([z[0], vx, z[1], vy, z[2], r], dtype=float)
        self.P = np.diag(
            [
                self.R[0, 0],
                f.init_std_vx_mps**2,
                self.R[1, 1],
                f.init_std_vy_mps**2,
                self.R[2, 2],
                f.init_std_yaw_rate_rad_s**2,
            ]
        )
        self._initialized = True

    # -- filter --------------------------------------------------------------------------------
    def predict(self, u: np.ndarray, dt: float) -> None:
        """Time update over dt [s] with the input u held (eqs. 2.6, 2.7), once per frame: a
        longer gap (a dropout) is cut into chunks of at most Ts, each with its own F and Q, so
        that the velocity noise of one chunk grows the position variance of the next."""
        if dt <= 0.0:
            return
        chunks = substep_count(dt, self.ts_s, self.substeps) // self.substeps
        dtc = dt / chunks
        q = self.Q if dtc == self.ts_s else self.Q * (dtc / self.ts_s)
        if jit.COMPILED:
            m = self.model
            x, P = np.empty_like(self.x), np.empty_like(self.P)
            compiled.predict(m.constants_record, m.kinematic, self.x, self.P, float(u[0]),
                             float(u[1]), dtc, self.substeps, chunks, q, self.trapezoid, x, P)
            self.x, self.P = x, P
            return
        F, u = self._F, np.asarray(u, float)
        x, P = self.x, self.P
        for _ in range(chunks):
            x = self.model.step_jacobian_into(x, u, dtc, self.substeps, F, self.trapezoid)
            P = F.dot(P).dot(F.T)  # ndarray.dot: less call overhead than @ at 6x6
            P += q
        self.x, self.P = x, P

    def predict_segments(self, segments: Sequence[tuple[Sequence[float], float]]) -> None:
        """predict() over each (u, dt) in turn: with the kernels, in one call."""
        if jit.COMPILED and len(self.x) == NX:
            m = self.model
            x, P = np.empty(NX), np.empty((NX, NX))
            compiled.predict_segments(m.constants_record, m.kinematic, self.x, self.P,
                                      self._kernel_segments(segments), self.ts_s, self.substeps,
                                      self.Q, self.trapezoid, x, P)
            self.x, self.P = x, P
            return
        for u, dt in segments:
            self.predict(np.asarray(u, float), dt)

    def advance_pose(self, segments: Sequence[tuple[Sequence[float], float]],
                     z: np.ndarray) -> Update:
        """predict_segments(segments), then update_pose(z): with the kernels, a pose at the CoG
        in one call (compiled.predict_pose_fuse)."""
        zx, zy, zpsi = float(z[0]), float(z[1]), float(z[2])
        if not (jit.COMPILED and self.marker.at_cog and len(self.x) == NX
                and math.isfinite(zx) and math.isfinite(zy) and math.isfinite(zpsi)):
            return super().advance_pose(segments, z)
        m = self.model
        x, P, x1, P1 = self._kernel_outputs()
        eps = np.empty(3)
        nis = compiled.predict_pose_fuse(
            m.constants_record, m.kinematic, self.x, self.P, self._kernel_segments(segments),
            self.ts_s, self.substeps, self.Q, self.trapezoid, zx, zy, zpsi, self._R_diag,
            x, P, x1, P1, eps)
        self.x, self.P, nis, status = camera_gated(x, P, eps, self.R, self.camera_gate, nis,
                                                   x1, P1)
        return Update(status, nis, eps)

    def _kernel_segments(self, segments: Sequence[tuple[Sequence[float], float]]) -> np.ndarray:
        """_segment_rows, with one piece (a frame's usual input) written into a row kept for
        it: the kernels only read it."""
        if len(segments) != 1:
            return _segment_rows(segments)
        (u, dt), = segments
        row = self._one_row
        r = row[0]
        r[0], r[1], r[2] = u[0], u[1], dt
        return row

    def _kernel_outputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Arrays for a predict-and-update kernel to write into: predicted x and P, updated x
        and P, of this filter's state size."""
        n = len(self.x)
        return np.empty(n), np.empty((n, n)), np.empty(n), np.empty((n, n))

    def add_input_noise(self, u: np.ndarray, u_alt: np.ndarray, dt: float) -> None:
        """The input over the last dt was u or, as likely, u_alt: the rates of vx, vy and the
        yaw rate differ by f(x, u_alt) - f(x, u), so their covariance grows by that times dt/2,
        squared (the spread of an even mixture of the two), correlations included."""
        if self.model.kinematic or dt <= 0.0:
            return
        x6 = self.x[:NX]
        d = self.model.derivatives(x6, u_alt) - self.model.derivatives(x6, u)
        d = d[_RATES] * (0.5 * dt)
        if not np.all(np.isfinite(d)):
            return
        P = self.P.copy()
        P[_RATES_BLOCK] += np.outer(d, d)
        self.P = P

    def update_pose(self, z: np.ndarray) -> Update:
        """Measurement update with a camera pose z = [Px, Py, psi] (eqs. 2.1-2.5)."""
        zx, zy, zpsi = float(z[0]), float(z[1]), float(z[2])
        if not (math.isfinite(zx) and math.isfinite(zy) and math.isfinite(zpsi)):
            return NONFINITE
        if not self.marker.at_cog:  # the marker's lever arm: a dense H (filters/camera.py)
            eps, H = marker_measurement(self.x, np.array((zx, zy, zpsi)), self.marker)
            self.x, self.P, nis, status = kalman_update(self.x, self.P, eps, self.R, H,
                                                        self.camera_gate)
            return Update(status, nis, eps)
        if jit.COMPILED:
            x1, P1, eps = np.empty_like(self.x), np.empty_like(self.P), np.empty(3)
            nis = compiled.camera_pose_fuse(self.x, self.P, zx, zy, zpsi, self._R_diag, x1, P1,
                                            eps)
            self.x, self.P, nis, status = camera_gated(self.x, self.P, eps, self.R,
                                                       self.camera_gate, nis, x1, P1)
            return Update(status, nis, eps)
        px, py, psi = self.x[CAM].tolist()
        eps = np.array((zx - px, zy - py, wrap(zpsi - psi)))
        self.x, self.P, nis, status = kalman_update(self.x, self.P, eps, self.R, CAM,
                                                    self.camera_gate)
        return Update(status, nis, eps)

    def estimate(self, u: np.ndarray, update: Update) -> Estimate:
        x, P = self.x.copy(), self.P.copy()
        tyres, finite = checked_tyre_forces(self.model, x, P, u)
        return Estimate(x=x, P=P, tyres=tyres, status=update.status, nis=update.nis,
                        innovation=update.innovation, finite=finite)

    # -- state ---------------------------------------------------------------------------------
    def get_state(self) -> FilterState:
        return FilterState(self.x.copy(), self.P.copy(), self._initialized,
                           (self.camera_gate.state(),))

    def set_state(self, state: FilterState) -> None:
        self.x, self.P, self._initialized = state.x.copy(), state.P.copy(), state.initialized
        self.camera_gate.restore(state.memory[0] if state.memory else 0)

    def healthy(self) -> bool:
        return positive_definite(self.x, self.P)


def _segment_rows(segments: Sequence[tuple[Sequence[float], float]]) -> np.ndarray:
    """(u, dt) pieces as the kernels' rows (D, delta, dt). One piece, a frame's usual input,
    without the list (0.7 us less)."""
    if len(segments) == 1:
        (u, dt), = segments
        return np.array(((u[0], u[1], dt),), dtype=float)
    return np.array([(u[0], u[1], dt) for u, dt in segments], dtype=float).reshape(-1, 3)
