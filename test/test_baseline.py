"""The Appendix A estimator: decoupled constant-velocity filters with the EKF's interface."""

import math

import numpy as np
from helpers import model_trajectory, run_filter

from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.thesis_ekf import ThesisEKF


def test_constant_velocity_line_is_estimated(params, rng):
    n = 400
    t = np.arange(n) * 0.01
    heading = 0.6
    truth = np.c_[1.5 * t * math.cos(heading), 1.5 * t * math.sin(heading), np.full(n, heading)]
    Z = truth + rng.standard_normal((n, 3)) * np.sqrt([2.05e-8, 5.3e-8, 4.1e-5])
    est = run_filter(AppendixAFilter(params), Z, np.zeros((n, 2)))
    assert isinstance(est[-1], Estimate) and est[-1].status is UpdateStatus.ACCEPTED
    x = est[-1].x
    assert abs(x[1] - 1.5) < 0.02  # car-frame forward speed
    assert abs(x[3]) < 0.02  # no lateral speed on a straight line
    r = np.array([e.x[5] for e in est[200:]])
    assert abs(r.mean()) < 0.05 and r.std() < 0.6  # noisy (yaw noise / Ts), but unbiased


def test_baseline_is_worse_than_the_ekf_on_slip(params, model, rng):
    _t, X, U, Z = model_trajectory(model, 15.0, rng)
    errs = {}
    for cls in (ThesisEKF, AppendixAFilter):
        est = run_filter(cls(params), Z, U)
        err = [e.tyres.slip_angle_rear - model.tyre_forces(X[k], U[k - 1]).slip_angle_rear
               for k, e in enumerate(est) if k >= 200]
        errs[cls.name] = float(np.sqrt(np.mean(np.square(err))))
    assert errs["appendix_a"] > 2.0 * errs["thesis_ekf"], errs


def test_baseline_handles_yaw_wrap_and_nan(params, model, rng):
    U = np.tile([0.35, 0.3], (1200, 1))
    _t, X, U, Z = model_trajectory(model, 12.0, rng, x0=[0, 1.2, 0, 0, 3.0, 0], inputs=U)
    Z[500] = np.nan
    est = run_filter(AppendixAFilter(params), Z, U)
    assert est[500].status is UpdateStatus.REJECTED_NONFINITE
    r = np.array([e.x[5] for e in est])
    assert np.all(np.isfinite(r)) and np.max(np.abs(r[300:] - X[300:, 5])) < 1.5
