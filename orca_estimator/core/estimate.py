"""What every estimator returns each step."""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.core.model import TyreForces


class UpdateStatus(enum.Enum):
    ACCEPTED = "accepted"  # measurement fused
    PREDICTED = "predicted"  # no measurement this step (dropout): prediction only
    REJECTED_NONFINITE = "rejected_nonfinite"  # NaN / Inf in the measurement: state unchanged
    GATED = "gated"  # Mahalanobis gate refused it (outlier)
    STEPPED = "stepped"  # the camera's level jumped (the tracker re-fitted the marker): the
    # position moved to it, the velocities kept (kalman.Gate.is_step)
    FAULT = "fault"  # refused, the second of a run in which the tracker's yaw flipped and its
    # position did not (kalman.Gate): the run is waited out, gate_fault_max_consecutive frames
    FORCED = "forced"  # fused after gate_max_consecutive refused in a row (kalman.Gate): the
    # filter, not the sensor, is off; the pipeline restarts where it is far beyond the gate
    INITIALISED = "initialised"  # first frame: state set from the measurement
    REJECTED_DUPLICATE = "rejected_duplicate"  # a sample with a stamp already fused
    REJECTED_TOO_OLD = "rejected_too_old"  # older than the state history: not inserted
    DIVERGED = "diverged"  # covariance no longer positive definite: the caller must reset
    WAITING = "waiting"  # an IMU/wheel sample ahead of the camera: held until a frame comes


class Estimate(NamedTuple):
    """One step's output, immutable. A NamedTuple: one is built per camera frame, in a fifth of
    a frozen dataclass's time."""

    x: np.ndarray  # [Px, vx, Py, vy, psi (continuous), psi_dot]
    P: np.ndarray  # 6x6 covariance of x
    tyres: TyreForces
    status: UpdateStatus
    nis: float  # normalised innovation squared of this update (nan when none)
    innovation: np.ndarray  # [dx, dy, dyaw] of this update (zeros when none)
    # rear longitudinal slip kappa (fusion.FusionEKF; 0 for other filters): the model's
    # Frx / C_kappa at the estimate, and (omega R - vx) / max(|vx|, vx_min) from the wheel
    # speeds, smoothed (the model's value while no wheel speed is fused)
    slip_ratio_rear: float = 0.0
    slip_ratio_rear_wheel: float = 0.0
    imu_bias: tuple[float, float, float] | None = None  # gyro z, accel x, y (with the IMU on)
    model_probability: float = 1.0  # the dynamic model's IMM mode probability (filters/imm.py)
    # x, P and the tyre forces all finite, where the filter checked it as it made this one (in
    # the same compiled call as the forces); None: not checked, the pipeline checks
    finite: bool | None = None

    @property
    def yaw(self) -> float:
        """Yaw wrapped to [-pi, pi); x[4] stays continuous across laps."""
        return wrap(float(self.x[4]))
