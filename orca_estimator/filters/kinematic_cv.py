"""A kinematic constant-velocity EKF like robot_localization's planar (two_d_mode) model: the
estimator most ROS users would reach for. State [x, y, yaw, vx, vy, yaw_rate] with car-frame
velocities held constant, and process noise scaled by dt as robot_localization does.
robot_localization's default process_noise_covariance (x 0.05, y 0.05, yaw 0.06, vx 0.025,
vy 0.025, vyaw 0.02) is tuned for slow, large robots: it lets the yaw rate change by ~1 rad/s^2
where this car reaches 30. The velocity entries are therefore set from the Appendix A filter's
white-noise accelerations (sigma^2), the way a user would tune it for this car. Slip angles
and forces are derived from its velocities like the baseline's."""

from __future__ import annotations

import math

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import EstimatorParams


class KinematicCVEKF:
    name = "kinematic_cv_ekf"

    def __init__(self, params: EstimatorParams) -> None:
        n = params.noise
        self.params = params
        self.model = SingleTrackModel(params)
        self.R = np.diag([n.r_px_m2, n.r_py_m2, n.r_yaw_rad2])
        a, ay = n.baseline_sigma_accel_mps2**2, n.baseline_sigma_yaw_accel_rad_s2**2
        # State order [Px, vx, Py, vy, psi, psi_dot]; robot_localization's pose entries.
        self.Q = np.diag([0.05, a, 0.05, a, 0.06, ay])
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self.initialized = False

    def reset(self) -> None:
        self.initialized = False

    def initialize(self, z: np.ndarray) -> None:
        self.x = np.array([z[0], 0.0, z[1], 0.0, z[2], 0.0])
        self.P = np.diag([self.R[0, 0], 1.0, self.R[1, 1], 1.0, self.R[2, 2], 1.0])
        self.initialized = True

    def predict(self, dt: float) -> None:
        px, vx, py, vy, psi, r = self.x
        c, s = math.cos(psi), math.sin(psi)
        self.x = np.array([px + (vx * c - vy * s) * dt, vx, py + (vx * s + vy * c) * dt, vy,
                           psi + r * dt, r])
        F = np.eye(6)
        F[0, 1], F[0, 3], F[0, 4] = c * dt, -s * dt, (-vx * s - vy * c) * dt
        F[2, 1], F[2, 3], F[2, 4] = s * dt, c * dt, (vx * c - vy * s) * dt
        F[4, 5] = dt
        self.P = F @ self.P @ F.T + self.Q * dt

    def step(self, z: np.ndarray | None, u: np.ndarray, dt: float) -> Estimate:
        nis, eps = math.nan, np.zeros(3)
        if not self.initialized:
            if z is None or not np.all(np.isfinite(z)):
                st = UpdateStatus.PREDICTED if z is None else UpdateStatus.REJECTED_NONFINITE
                return self._estimate(u, st, nis, eps)
            self.initialize(z)
            return self._estimate(u, UpdateStatus.INITIALISED, nis, eps)
        if dt > 0:
            self.predict(dt)
        if z is None:
            return self._estimate(u, UpdateStatus.PREDICTED, nis, eps)
        if not np.all(np.isfinite(z)):
            return self._estimate(u, UpdateStatus.REJECTED_NONFINITE, nis, eps)
        eps = np.array([z[0] - self.x[0], z[1] - self.x[2], wrap(z[2] - self.x[4])])
        PHt = self.P[:, ::2]
        S = PHt[::2] + self.R
        Sinv = np.linalg.inv(S)
        K = PHt @ Sinv
        nis = float(eps @ Sinv @ eps)
        self.x = self.x + K @ eps
        A = np.eye(6)
        A[:, ::2] -= K
        self.P = A @ self.P @ A.T + K @ self.R @ K.T
        return self._estimate(u, UpdateStatus.ACCEPTED, nis, eps)

    def _estimate(self, u, status, nis, eps) -> Estimate:
        return Estimate(x=self.x.copy(), P=self.P.copy(), tyres=self.model.tyre_forces(self.x, u),
                        status=status, nis=nis, innovation=eps)
