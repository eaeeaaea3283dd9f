"""Is Euler at Ts stable for this car? The single-track model's fastest mode grows as the speed
falls (about -(Cf + Cr) / (m v) for the lateral motion), so a heavier-tyred car at low speed can
make an Euler step of Ts diverge. The filter takes as many Euler sub-steps per Ts as the
linearised model's eigenvalues need, over a range of operating points, and says so."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from orca_estimator.core.jit import register_jitable
from orca_estimator.core.model import NX, SingleTrackModel
from orca_estimator.core.params import EstimatorParams

SPEEDS_MPS = (0.5, 1.0, 2.0, 4.0, 8.0)  # besides the low-speed bound, where the model is stiffest
MAX_SUBSTEPS = 50
# Euler step h is stable for a real mode lambda < 0 while h |lambda| < 2; 10 % margin. Lightly
# damped oscillatory modes may grow a few per cent per open-loop step: the camera's update every
# step damps that, so only the stiff modes decide.
H_LAMBDA_MAX = 1.8


@dataclass(frozen=True)
class Integration:
    substeps: int  # Euler sub-steps per Ts the filter uses
    configured: int  # what filter.substeps asked for
    fastest_rate_per_s: float  # the largest |eigenvalue| of df/dx over the operating points
    at_speed_mps: float

    def line(self, ts_s: float) -> str:
        how = ("as configured" if self.substeps == self.configured
               else f"raised from filter.substeps {self.configured} for stability")
        return (f"filter: Euler, {self.substeps} sub-step(s) per Ts = {ts_s * 1e3:g} ms "
                f"({how}; fastest model mode {self.fastest_rate_per_s:.0f} 1/s at "
                f"vx {self.at_speed_mps:g} m/s)")


def _modes(model: SingleTrackModel, speeds) -> list[tuple[complex, float]]:
    out = []
    steer = model.params.limits.steering_max_rad
    for v in speeds:
        for delta in (0.0, steer):
            for duty in (0.0, model.params.limits.duty_max):
                x = np.zeros(NX)
                x[1] = v
                a, _ = model.jacobians(x, np.array([duty, delta]))
                out.extend((lam, v) for lam in np.linalg.eigvals(a) if abs(lam) > 1e-9)
    return out


@functools.lru_cache(maxsize=64)
def integration(params: EstimatorParams) -> Integration:
    """The sub-steps per Ts that keep h |lambda| <= H_LAMBDA_MAX for every mode. Cached: the
    filter and the pipeline both ask, at every start and parameter change (params are frozen)."""
    model = SingleTrackModel(params)
    speeds = (params.filter.low_speed_vx_min_mps, *SPEEDS_MPS)
    modes = _modes(model, speeds)
    ts, n0 = params.filter.ts_s, params.filter.substeps
    lam_max, v_max = max(modes, key=lambda m: abs(m[0]), default=(0.0, speeds[0]))
    need = math.ceil(ts * abs(lam_max) / H_LAMBDA_MAX)
    return Integration(min(MAX_SUBSTEPS, max(n0, need)), n0, float(abs(lam_max)),
                       float(v_max))


def stable_substeps(params: EstimatorParams) -> int:
    return integration(params).substeps


STEP_SLACK = 1e-3  # of Ts: stamp jitter (float seconds at epoch times resolve 0.24 us)


@register_jitable
def substep_count(dt: float, ts: float, substeps: int) -> int:
    """Integration steps over dt: `substeps` per Ts, and a longer gap (a dropout) cut into steps
    of at most Ts, so Euler stays stable. The slack keeps stamp jitter from doubling the steps
    of a nominal frame."""
    return substeps * max(1, math.ceil(dt / ts - STEP_SLACK))


__all__ = ["STEP_SLACK", "Integration", "integration", "stable_substeps", "substep_count"]
