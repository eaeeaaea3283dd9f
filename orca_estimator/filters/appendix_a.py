"""The estimator the thesis replaced (Appendix A): three decoupled constant-velocity filters.

State [X, Xdot, Y, Ydot, phi, phi_dot] in the track frame (eq. A.1); process noise is the
discrete white-noise-acceleration block per axis (eq. A.2, whose last entry the scan prints
as Ts sigma^2; the standard form Ts^2 sigma^2 is used). The measurement is the camera pose
(eqs. A.3, A.4). Car-frame velocities, slip angles and tyre forces are derived from the
estimate with the same single-track formulas as the EKF, so both share one interface
(filters.kalman.Filter). The update is filterpy's KalmanFilter, as a filterpy user builds
the baseline: the shared kalman_update is for this package's own filters.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag

from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.camera import camera_r, cog_pose
from orca_estimator.filters.kalman import (
    NONFINITE,
    CameraFilter,
    FilterState,
    Rates,
    Update,
    positive_definite,
)


class AppendixAFilter(CameraFilter):
    name = "appendix_a"

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self.model = SingleTrackModel(params)
        n = params.noise
        self._sigmas = (n.baseline_sigma_accel_mps2, n.baseline_sigma_accel_mps2,
                        n.baseline_sigma_yaw_accel_rad_s2)
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.H = np.zeros((3, 6))
        kf.H[0, 0] = kf.H[1, 2] = kf.H[2, 4] = 1.0
        kf.R = camera_r(params, wobble_states=False)
        self.kf = kf
        self._dt = math.nan
        self._initialized = False
        self._f = params.filter


    def reset(self) -> None:
        self._initialized = False

    def initialize(self, z: np.ndarray, rates: Rates | None = None) -> None:
        f = self._f
        z = cog_pose(z, self.params.marker)  # the marker's pose moved to the CoG
        vx, vy, r = rates or (0.0, 0.0, 0.0)
        c, s = math.cos(z[2]), math.sin(z[2])  # its velocities are the track frame's
        self.kf.x = np.array([z[0], c * vx - s * vy, z[1], s * vx + c * vy, z[2], r], dtype=float)
        self.kf.P = np.diag([self.kf.R[0, 0], f.init_std_vx_mps**2, self.kf.R[1, 1],
                             f.init_std_vx_mps**2, self.kf.R[2, 2], f.init_std_yaw_rate_rad_s**2])
        self._initialized = True

    def _set_dt(self, dt: float) -> None:
        if dt == self._dt:
            return
        block = np.array([[1.0, dt], [0.0, 1.0]])
        self.kf.F = block_diag(block, block, block)
        self.kf.Q = block_diag(*(Q_discrete_white_noise(2, dt, s * s) for s in self._sigmas))
        self._dt = dt

    def predict(self, u: np.ndarray, dt: float) -> None:
        """Constant velocity over dt (the input is not used: Appendix A has no model)."""
        if dt > 0.0:
            self._set_dt(dt)
            self.kf.predict()

    def update_pose(self, z: np.ndarray) -> Update:
        if not np.all(np.isfinite(z)):
            return NONFINITE
        z = cog_pose(z, self.params.marker)
        kf = self.kf
        # Unwrap the measured yaw next to the prediction (Appendix B's phase jump).
        zu = np.array([z[0], z[1], kf.x[4] + wrap(z[2] - kf.x[4])])
        kf.update(zu)
        eps = kf.y.copy()
        return Update(UpdateStatus.ACCEPTED, float(eps @ kf.SI @ eps), eps)




    def get_state(self) -> FilterState:
        return FilterState(self.kf.x.copy(), self.kf.P.copy(), self._initialized)

    def set_state(self, state: FilterState) -> None:
        self.kf.x, self.kf.P = state.x.copy(), state.P.copy()
        self._initialized = state.initialized

    def healthy(self) -> bool:
        return positive_definite(self.kf.x, self.kf.P)


    def state_car_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The estimate as the EKF's state [Px, vx, Py, vy, psi, psi_dot] and its covariance."""
        g = self.kf.x
        c, s = math.cos(g[4]), math.sin(g[4])
        x = np.array([g[0], c * g[1] + s * g[3], g[2], -s * g[1] + c * g[3], g[4], g[5]])
        # Linearised map from [X, Xd, Y, Yd, phi, phid] to the car-frame state.
        J = np.eye(6)
        J[1] = [0.0, c, 0.0, s, x[3], 0.0]
        J[3] = [0.0, -s, 0.0, c, -x[1], 0.0]
        return x, J @ self.kf.P @ J.T

    def estimate(self, u: np.ndarray, update: Update) -> Estimate:
        x, P = self.state_car_frame() if self._initialized else (np.zeros(6), np.eye(6))
        return Estimate(x=x, P=P, tyres=self.model.tyre_forces(x, u), status=update.status,
                        nis=update.nis, innovation=update.innovation)
