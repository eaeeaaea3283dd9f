"""A kinematic constant-velocity EKF like robot_localization's planar (two_d_mode) model: the
estimator most ROS users would reach for. State [x, y, yaw, vx, vy, yaw_rate] with car-frame
velocities held constant, and process noise scaled by dt as robot_localization does.
robot_localization's default process_noise_covariance (x 0.05, y 0.05, yaw 0.06, vx 0.025,
vy 0.025, vyaw 0.02) is tuned for slow, large robots: it lets the yaw rate change by ~1 rad/s^2
where this car reaches 30. The velocity entries are therefore set from the Appendix A filter's
white-noise accelerations (sigma^2), the way a user would tune it for this car. Slip angles
and forces are derived from its velocities like the baseline's."""

from __future__ import annotations

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate
from orca_estimator.core.model import KinematicModel, SingleTrackModel
from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.camera import camera_r, cog_pose
from orca_estimator.filters.kalman import (
    NONFINITE,
    CameraFilter,
    FilterState,
    Rates,
    Update,
    kalman_update,
    positive_definite,
)
from orca_estimator.filters.thesis_ekf import CAM


class KinematicCVEKF(CameraFilter):
    name = "kinematic_cv_ekf"

    def __init__(self, params: EstimatorParams) -> None:
        n = params.noise
        self.params = params
        self.model = SingleTrackModel(params)  # the slip angles and forces it reports
        self._kinematics = KinematicModel(params)
        self._F = np.eye(6)
        self.R = camera_r(params, wobble_states=False)
        a, ay = n.baseline_sigma_accel_mps2**2, n.baseline_sigma_yaw_accel_rad_s2**2
        # State order [Px, vx, Py, vy, psi, psi_dot]; robot_localization's pose entries.
        self.Q = np.diag([0.05, a, 0.05, a, 0.06, ay])
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self._initialized = False

    def reset(self) -> None:
        self._initialized = False

    def initialize(self, z: np.ndarray, rates: Rates | None = None) -> None:
        z = cog_pose(z, self.params.marker)  # the marker's pose moved to the CoG
        vx, vy, r = rates or (0.0, 0.0, 0.0)
        self.x = np.array([z[0], vx, z[1], vy, z[2], r])
        self.P = np.diag([self.R[0, 0], 1.0, self.R[1, 1], 1.0, self.R[2, 2], 1.0])
        self._initialized = True

    def predict(self, u: np.ndarray, dt: float) -> None:
        if dt <= 0.0:
            return
        F = self._F  # one Euler step over dt, as robot_localization predicts
        self.x = self._kinematics.step_jacobian_into(self.x, np.asarray(u, float), dt, 1, F)
        self.P = F @ self.P @ F.T + self.Q * dt

    def update_pose(self, z: np.ndarray) -> Update:
        if not np.all(np.isfinite(z)):
            return NONFINITE
        z = cog_pose(z, self.params.marker)
        eps = np.array([z[0] - self.x[0], z[1] - self.x[2], wrap(z[2] - self.x[4])])
        self.x, self.P, nis, status = kalman_update(self.x, self.P, eps, self.R, CAM)
        return Update(status, nis, eps)

    def get_state(self) -> FilterState:
        return FilterState(self.x.copy(), self.P.copy(), self._initialized)

    def set_state(self, state: FilterState) -> None:
        self.x, self.P, self._initialized = state.x.copy(), state.P.copy(), state.initialized

    def healthy(self) -> bool:
        return positive_definite(self.x, self.P)

    def estimate(self, u: np.ndarray, update: Update) -> Estimate:
        return Estimate(x=self.x.copy(), P=self.P.copy(), tyres=self.model.tyre_forces(self.x, u),
                        status=update.status, nis=update.nis, innovation=update.innovation)
