"""The filter the node and the offline tools run, as the params choose it."""

from __future__ import annotations

from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.filters.imm import IMMFilter
from orca_estimator.filters.kalman import Filter


def make_ekf(params: EstimatorParams) -> Filter:
    """The thesis EKF with the on-car sensors that sensors.* switch on; blended with a
    kinematic one (IMM) where filter.imm_enabled."""
    if params.filter.imm_enabled:
        return IMMFilter(params)
    return FusionEKF(params)
