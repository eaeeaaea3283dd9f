"""The filter the node and the offline tools run, as the params choose it."""

from __future__ import annotations

from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.filters.imm import IMMFilter
from orca_estimator.filters.kalman import Filter


def make_ekf(params: EstimatorParams) -> Filter:
    """The IMM blend (filter.imm_enabled, camera only), else the thesis EKF with the on-car
    sensors that sensors.* switch on."""
    s = params.sensors
    if params.filter.imm_enabled and not (s.imu_enabled or s.wheel_enabled):
        return IMMFilter(params)
    return FusionEKF(params)
