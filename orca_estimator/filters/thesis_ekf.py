"""The thesis' Extended Kalman Filter (chapters 2.3 and 4) over the single-track model.

Riccati-form EKF, eqs. 2.1-2.7, in the usual predict-then-update order:
    x_{k|k-1} = f(x_{k-1|k-1}, u)                          (2.6)
    P_{k|k-1} = F P F^T + Q                                 (2.7, f_v = I: additive noise)
    S = H P H^T + R                                         (2.1, the printed text omits + R)
    K = P H^T S^-1                                          (2.2)
    x_{k|k} = x_{k|k-1} + K eps,  eps = y - h(x)            (2.3, 2.4; yaw innovation wrapped)
    P_{k|k} = (I - K H) P (I - K H)^T + K R K^T             (2.5 in Joseph form)
H selects Px, Py and psi (rows 0, 2, 4 of the state), so H P H^T is the slice P[CAM, CAM] and no
H products are formed (also for fusion.FusionEKF's longer state, which reuses this update).
The filter is hand-written rather than built on filterpy's ExtendedKalmanFilter for speed:
bench/bench_ekf_step.py measures both on the same model.
"""

from __future__ import annotations

import math

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.model import NX, SingleTrackModel
from orca_estimator.core.params import EstimatorParams

CAM = slice(0, 5, 2)  # Px, Py, psi: the camera's rows of the state (a view, not a copy)


class ThesisEKF:
    """State [Px, vx, Py, vy, psi, psi_dot]; measurement [Px, Py, psi] from the camera."""

    name = "thesis_ekf"

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self.model = SingleTrackModel(params)
        n = params.noise
        self._q = np.diag(
            [n.q_px_m2, n.q_vx_m2_s2, n.q_py_m2, n.q_vy_m2_s2, n.q_yaw_rad2, n.q_yaw_rate_rad2_s2]
        )
        self.R = np.diag([n.r_px_m2, n.r_py_m2, n.r_yaw_rad2])
        self._r_diag = np.diag(self.R).copy()
        self._ts = params.filter.ts_s
        self._substeps = params.filter.substeps
        self._trapezoid = params.filter.trapezoid_kinematics
        self._gate = params.filter.gate_chi2
        self._gate_max = params.filter.gate_max_consecutive
        self.gated_in_a_row = 0
        self._F = np.eye(NX)
        self._eye = np.eye(NX)
        self.x = np.zeros(NX)
        self.P = np.eye(NX)
        self.initialized = False
        self.last_nis = math.nan
        self.last_innovation = np.zeros(3)

    # -- lifecycle -----------------------------------------------------------------------------
    def reset(self) -> None:
        self.initialized = False
        self.gated_in_a_row = 0

    def initialize(self, z: np.ndarray) -> None:
        """Start at the measured pose, at rest, with a broad velocity prior (cf. Appendix B)."""
        f = self.params.filter
        self.x = np.array([z[0], 0.0, z[1], 0.0, z[2], 0.0], dtype=float)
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
        self.initialized = True

    # -- filter --------------------------------------------------------------------------------
    def predict(self, u: np.ndarray, dt: float) -> None:
        """Time update over dt [s] with the input u held (eqs. 2.6, 2.7)."""
        if dt <= 0.0:
            return
        # Longer gaps (dropouts) are cut into steps of at most Ts, so Euler stays stable. The
        # 0.1 % slack keeps stamp jitter (float seconds at epoch times resolve 0.24 us) from
        # doubling the steps of a nominal frame.
        substeps = self._substeps * max(1, math.ceil(dt / self._ts - 1e-3))
        F = self._F
        self.x = self.model.step_jacobian_into(self.x, np.asarray(u, float), dt, substeps, F,
                                               self._trapezoid)
        q = self._q if dt == self._ts else self._q * (dt / self._ts)
        P = F.dot(self.P).dot(F.T)  # ndarray.dot: less call overhead than @ at 6x6
        P += q
        self.P = P

    def update(self, z: np.ndarray) -> UpdateStatus:
        """Measurement update with a camera pose z = [Px, Py, psi] (eqs. 2.1-2.5)."""
        zx, zy, zpsi = float(z[0]), float(z[1]), float(z[2])
        if not (math.isfinite(zx) and math.isfinite(zy) and math.isfinite(zpsi)):
            return UpdateStatus.REJECTED_NONFINITE
        x, P = self.x, self.P
        px, py, psi = x[CAM].tolist()
        e0, e1, e2 = zx - px, zy - py, wrap(zpsi - psi)
        PHt = P[:, CAM]
        try:
            Sinv, nis = _inv_sym3_and_nis(PHt[CAM] + self.R, e0, e1, e2)
        except np.linalg.LinAlgError:
            return UpdateStatus.DIVERGED
        eps = np.array((e0, e1, e2))
        self.last_nis = nis
        self.last_innovation = eps
        if self._gate > 0.0 and nis > self._gate:
            # An outlier is rejected; a run of them means the filter, not the camera, is off
            # (after a long dropout, say): then the frame is fused anyway.
            self.gated_in_a_row += 1
            if self.gated_in_a_row <= self._gate_max:
                return UpdateStatus.GATED
        self.gated_in_a_row = 0
        K = PHt.dot(Sinv)
        self.x = x + K.dot(eps)
        # Joseph form (I-KH) P (I-KH)^T + K R K^T with H a row selection and R diagonal:
        # AP = P - K H P; AP A^T = AP - (AP H^T) K^T; so P+ = AP + (K R - AP H^T) K^T.
        AP = P - K.dot(PHt.T)
        M = K * self._r_diag
        M -= AP[:, CAM]
        AP += M.dot(K.T)
        AP += AP.T.copy()  # remove rounding asymmetry
        AP *= 0.5
        self.P = AP
        return UpdateStatus.ACCEPTED

    def step(self, z: np.ndarray | None, u: np.ndarray, dt: float) -> Estimate:
        """Predict over dt with input u, then fuse z if given. z None means a dropped frame."""
        self.last_nis = math.nan
        self.last_innovation = np.zeros(3)
        if not self.initialized:
            if z is None or not np.all(np.isfinite(z)):
                bad = UpdateStatus.PREDICTED if z is None else UpdateStatus.REJECTED_NONFINITE
                return self.estimate(u, bad)
            self.initialize(z)
            return self.estimate(u, UpdateStatus.INITIALISED)
        self.predict(u, dt)
        status = UpdateStatus.PREDICTED if z is None else self.update(z)
        return self.estimate(u, status)

    def predict_update(self, z: np.ndarray | None, segments, u_now) -> Estimate:
        """Predict through input pieces [(u, dt), ...] (the input changed within the frame
        interval), then fuse z. The outputs' tyre forces use u_now."""
        self.last_nis = math.nan
        self.last_innovation = np.zeros(3)
        for u, dt in segments:
            self.predict(np.asarray(u, float), dt)
        status = UpdateStatus.PREDICTED if z is None else self.update(z)
        return self.estimate(np.asarray(u_now, float), status)

    def estimate(self, u: np.ndarray, status: UpdateStatus) -> Estimate:
        return Estimate(
            x=self.x.copy(),
            P=self.P.copy(),
            tyres=self.model.tyre_forces(self.x, u),
            status=status,
            nis=self.last_nis,
            innovation=self.last_innovation,
        )

    def healthy(self) -> bool:
        """Finite state, and a covariance that is finite, symmetric and positive definite."""
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.P))):
            return False
        try:
            np.linalg.cholesky(0.5 * (self.P + self.P.T))
        except np.linalg.LinAlgError:
            return False
        return True


def _inv_sym3_and_nis(S: np.ndarray, e0: float, e1: float, e2: float) -> tuple[np.ndarray, float]:
    """Inverse of a symmetric positive-definite 3x3 by cofactors, and eps^T S^-1 eps.
    In floats: np.linalg.inv costs more than the whole rest of the update at this size."""
    (a, b, c), (_, d, e), (_, _, f) = S.tolist()
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * B + c * C
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    if not det > 0.0 or not math.isfinite(det):
        raise np.linalg.LinAlgError(f"innovation covariance not positive definite (det {det})")
    i = 1.0 / det
    A, B, C, D, E, F = A * i, B * i, C * i, D * i, E * i, F * i
    nis = A * e0 * e0 + D * e1 * e1 + F * e2 * e2 + 2.0 * (B * e0 * e1 + C * e0 * e2 + E * e1 * e2)
    return np.array(((A, B, C), (B, D, E), (C, E, F))), nis
