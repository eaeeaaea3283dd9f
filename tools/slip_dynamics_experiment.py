"""Does adding slip-angle dynamics to the filter help (thesis 6.3, eqs. 6.2, 6.3)? An experiment,
not part of the estimator.

Eqs. 6.2 and 6.3 are the time derivatives of the geometric slip angles (eqs. 3.2, 3.3); as states
"updated with the geometric expressions" they add nothing the algebraic model lacks unless the
tyre force lags the geometric slip. The physical form of that lag is the relaxation length sigma:
    alpha_s' = (|vx| / sigma) (alpha_geometric - alpha_s),
with the lateral forces taken at alpha_s. This script runs an 8-state EKF (the thesis model plus
alpha_f_s, alpha_r_s; numerical Jacobians, exact exponential for the lag) camera-only over the
benchmark scenarios and compares its slip errors with the thesis EKF's.

    python tools/slip_dynamics_experiment.py [--seeds 3] [--sigma 0.005 0.01 0.03]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.model import SingleTrackModel, TyreForces
from orca_estimator.core.motor import motor_force
from orca_estimator.core.params import EstimatorParams, default_params_path, load_params
from orca_estimator.core.tyres import friction_ellipse_factor, linear_saturated
from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.sim.scenarios import make_scenario


class SlipDynamicsEKF:
    name = "slip dynamics EKF"

    def __init__(self, params: EstimatorParams, sigma_m: float, q_slip_rad2: float = 1e-6):
        self.m = SingleTrackModel(params)
        self.sigma = sigma_m
        n = params.noise
        self.Q = np.diag([n.q_px_m2, n.q_vx_m2_s2, n.q_py_m2, n.q_vy_m2_s2, n.q_yaw_rad2,
                          n.q_yaw_rate_rad2_s2, q_slip_rad2, q_slip_rad2])
        self.R = np.diag([n.r_px_m2, n.r_py_m2, n.r_yaw_rad2])
        self.H = np.zeros((3, 8))
        self.H[0, 0] = self.H[1, 2] = self.H[2, 4] = 1.0
        self.ts = params.filter.ts_s
        self.init = params.filter
        self.gate = params.filter.gate_chi2
        self.x = np.zeros(8)
        self.P = np.eye(8)
        self.initialized = False

    def reset(self) -> None:
        self.initialized = False

    def _forces(self, x, u):
        m = self.m
        vx, vy, r = x[1], x[3], x[5]
        s = max(abs(vx), m.vx_min)
        af_g = u[1] - math.atan2(vy + m.lf * r, s)
        ar_g = math.atan2(m.lr * r - vy, s)
        ffy = linear_saturated(x[6], m.cf, m.ff_max)[0]
        fry0 = linear_saturated(x[7], m.cr, m.fr_max)[0]
        frx = motor_force(u[0], vx, m.cm0, m.c0, m.c1, m.frx_max, m.c0_ramp)[0]
        eta = friction_ellipse_factor(frx, m.frx_max, m.ratio_max)[0] if m.degradation else 1.0
        return s, af_g, ar_g, ffy, eta * fry0, frx

    def f(self, x, u, h):
        m = self.m
        _, vx, _, vy, psi, r, af, ar = x
        s, af_g, ar_g, ffy, fry, frx = self._forces(x, u)
        c, sn, cd, sd = math.cos(psi), math.sin(psi), math.cos(u[1]), math.sin(u[1])
        lag = 1.0 - math.exp(-h * s / self.sigma)
        return np.array([
            x[0] + h * (vx * c - vy * sn),
            vx + h * ((frx - ffy * sd) / m.m + vy * r),
            x[2] + h * (vx * sn + vy * c),
            vy + h * ((fry + ffy * cd) / m.m - vx * r),
            psi + h * r,
            r + h * (m.lf * ffy * cd - m.lr * fry) / m.iz,
            af + lag * (af_g - af),
            ar + lag * (ar_g - ar),
        ])

    def step(self, z, u, dt) -> Estimate:
        u = np.asarray(u, float)
        if not self.initialized:
            if z is None:
                return self._est(u, UpdateStatus.PREDICTED)
            f = self.init
            self.x = np.array([z[0], 0, z[1], 0, z[2], 0, 0, 0], float)
            self.P = np.diag([self.R[0, 0], f.init_std_vx_mps**2, self.R[1, 1],
                              f.init_std_vy_mps**2, self.R[2, 2], f.init_std_yaw_rate_rad_s**2,
                              0.1, 0.1])
            self.initialized = True
            return self._est(u, UpdateStatus.INITIALISED)
        n = max(1, math.ceil(dt / self.ts - 1e-3))
        for _ in range(n):
            h = dt / n
            x0 = self.x
            F = np.empty((8, 8))
            for i in range(8):
                d = np.zeros(8)
                d[i] = 1e-6 * max(1.0, abs(x0[i]))
                F[:, i] = (self.f(x0 + d, u, h) - self.f(x0 - d, u, h)) / (2 * d[i])
            self.x = self.f(x0, u, h)
            self.P = F @ self.P @ F.T + self.Q * (h / self.ts)
        status = UpdateStatus.PREDICTED
        if z is not None:
            e = np.array([z[0] - self.x[0], z[1] - self.x[2], wrap(z[2] - self.x[4])])
            S = self.H @ self.P @ self.H.T + self.R
            nis = float(e @ np.linalg.solve(S, e))
            status = UpdateStatus.GATED
            if not (self.gate > 0 and nis > self.gate):
                K = self.P @ self.H.T @ np.linalg.inv(S)
                self.x = self.x + K @ e
                A = np.eye(8) - K @ self.H
                self.P = A @ self.P @ A.T + K @ self.R @ K.T
                status = UpdateStatus.ACCEPTED
        return self._est(u, status)

    def _est(self, u, status) -> Estimate:
        _, _, _, ffy, fry, frx = self._forces(self.x, u) if self.initialized else (0,) * 6
        t = TyreForces(float(self.x[6]), float(self.x[7]), float(ffy), float(fry), float(frx))
        return Estimate(self.x[:6].copy(), self.P[:6, :6].copy(), t, status, math.nan,
                        np.zeros(3))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sigma", type=float, nargs="*", default=[0.005, 0.01, 0.03])
    ap.add_argument("--scenarios", nargs="*", default=["nominal", "limit", "drift"])
    args = ap.parse_args()
    params = load_params(default_params_path())
    rows = {}
    for scenario in args.scenarios:
        for seed in range(args.seeds):
            run = make_scenario(scenario, seed).run(seed)
            ests = {"thesis EKF": ThesisEKF(params)}
            ests.update({f"slip dynamics, sigma {s:g} m": SlipDynamicsEKF(params, s)
                         for s in args.sigma})
            for name, est in ests.items():
                m = score(run_estimator(est, run), run)
                rows.setdefault((scenario, name), []).append(
                    (m["rmse_slip_front_deg"], m["rmse_slip_rear_deg"], m["rmse_vy"]))
    print(f"camera only, seeds 0..{args.seeds - 1}, 20 s runs, means")
    print("| scenario | filter | front slip [deg] | rear slip [deg] | vy [m/s] | rear vs thesis |")
    print("|---|---|---:|---:|---:|---:|")
    for (scenario, name), vals in rows.items():
        f, r, vy = np.mean(vals, axis=0)
        ref = np.mean(rows[(scenario, "thesis EKF")], axis=0)[1]
        print(f"| {scenario} | {name} | {f:.2f} | {r:.2f} | {vy:.4f} | "
              f"{100 * (r / ref - 1):+.0f} % |")


if __name__ == "__main__":
    main()
