"""Time one EKF step (predict + update) with the car model, against filterpy's
ExtendedKalmanFilter running the same model, in the same run.

    python bench/bench_ekf_step.py [--steps 20000] [--repeats 3]

Both filters see the same camera frames and inputs of a simulated nominal lap. Where numba is
installed, ThesisEKF runs its compiled kernels (filters/compiled.py); it also runs with them
switched off (the plain-Python path), in the same run. Each step is
timed alone with perf_counter_ns; the table gives the median and p99 over all steps of all
repeats, and the ratio of the medians. filterpy runs twice: with this package's fused
Euler-step-and-Jacobian function (isolates the filter code), and with the model's plain
f(x, u) and A(x, u) functions, as a filterpy user would wire it.
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import time

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from orca_estimator.core.angles import wrap
from orca_estimator.core.model import NX, SingleTrackModel
from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.sim.scenarios import make_scenario

H = np.zeros((3, NX))
H[0, 0] = H[1, 2] = H[2, 4] = 1.0


class FilterpyModelEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the same model: f(x, u) and F from SingleTrackModel."""

    def __init__(self, model: SingleTrackModel, dt: float, Q: np.ndarray, R: np.ndarray) -> None:
        super().__init__(dim_x=NX, dim_z=3, dim_u=2)
        self.model, self.dt = model, dt
        self.Q, self.R = Q.copy(), R.copy()
        self._F = np.eye(NX)

    def predict_x(self, u=0):
        self.x = self.model.step_jacobian_into(self.x, u, self.dt, 1, self._F)
        self.F = self._F


class FilterpyTextbookEKF(FilterpyModelEKF):
    """The same model as a filterpy user would wire it: f(x, u) and F = I + dt A(x, u) from
    the model's array-returning functions."""

    def predict_x(self, u=0):
        a, _ = self.model.jacobians(self.x, u)
        self.F = np.eye(NX) + self.dt * a
        self.x = self.model.step(self.x, u, self.dt)


def _h_jacobian(x):
    return H


def _hx(x):
    return x[::2]


def _residual(a, b):
    r = a - b
    r[2] = wrap(r[2])
    return r


def frames(steps: int):
    run = make_scenario("nominal", 0, duration_s=steps / 100.0 + 1.0).run(0)
    z = run.cam_z[:steps]
    u = np.array([run.cmd_u[max(0, k - 1)] for k in range(steps)])
    return z, u


def time_ours(params, z, u, plain: bool = False) -> np.ndarray:
    if plain:  # the kernels off (jit.COMPILED is read at call time)
        with kernels_off():
            return time_ours(params, z, u)
    ekf = ThesisEKF(params)
    ekf.initialize(z[0])
    out = np.empty(len(z) - 1)
    clock = time.perf_counter_ns
    for k in range(1, len(z)):
        t0 = clock()
        ekf.predict(u[k], 0.01)
        ekf.update_pose(z[k])
        out[k - 1] = clock() - t0
    return out, ekf.x


@contextlib.contextmanager
def kernels_off():
    from orca_estimator.core import jit

    saved, jit.COMPILED = jit.COMPILED, False
    try:
        yield
    finally:
        jit.COMPILED = saved


def time_fusion(params, z, u) -> tuple[np.ndarray, np.ndarray]:
    """The 11-state FusionEKF (IMU on): per 10 ms, two IMU samples (predict 5 ms, 3-row update)
    and the camera update. Times one IMU sample and one camera update separately."""
    ekf = FusionEKF(params.replace(**{"sensors.imu_enabled": True}))
    ekf.initialize(z[0])
    ekf.P[1, 1] = ekf.P[3, 3] = 0.01  # as after start-up: the accelerometer is fused
    imu, cam = np.empty(2 * (len(z) - 1)), np.empty(len(z) - 1)
    clock = time.perf_counter_ns
    for k in range(1, len(z)):
        for i in range(2):
            t0 = clock()
            ekf.predict(u[k], 0.005)
            ekf.update_imu(0.0, 0.0, 0.0, u[k])
            imu[2 * (k - 1) + i] = clock() - t0
        t0 = clock()
        ekf.update_pose(z[k])
        cam[k - 1] = clock() - t0
    return imu, cam


def time_filterpy(params, z, u, cls=FilterpyModelEKF) -> np.ndarray:
    ref = ThesisEKF(params)
    ekf = cls(ref.model, 0.01, ref.Q, ref.R)
    ref.initialize(z[0])
    ekf.x, ekf.P = ref.x.copy(), ref.P.copy()
    out = np.empty(len(z) - 1)
    clock = time.perf_counter_ns
    for k in range(1, len(z)):
        t0 = clock()
        ekf.predict(u[k])
        ekf.update(z[k], _h_jacobian, _hx, residual=_residual)
        out[k - 1] = clock() - t0
    return out, ekf.x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--params", default=None)
    args = ap.parse_args()
    params = load_params(args.params or default_params_path())
    z, u = frames(args.steps + 1)
    ours, plain, theirs, textbook, imu, cam = [], [], [], [], [], []
    for _ in range(args.repeats):  # interleaved, so machine load hits all alike
        t, x_ours = time_ours(params, z, u)
        ours.append(t)
        t, x_plain = time_ours(params, z, u, plain=True)
        plain.append(t)
        t, x_fp = time_filterpy(params, z, u)
        theirs.append(t)
        t, x_tb = time_filterpy(params, z, u, FilterpyTextbookEKF)
        textbook.append(t)
        t_imu, t_cam = time_fusion(params, z, u)
        imu.append(t_imu)
        cam.append(t_cam)
    diff = max(float(np.max(np.abs(x_ours - x_fp))), float(np.max(np.abs(x_ours - x_tb))))
    diff = max(diff, float(np.max(np.abs(x_ours - x_plain))))
    ours, plain, theirs, textbook, imu, cam = (
        np.concatenate(a) / 1e3 for a in (ours, plain, theirs, textbook, imu, cam))
    from orca_estimator.core import jit
    print(f"EKF step (predict + update), {args.steps} steps x {args.repeats} repeats; "
          f"{platform.python_implementation()} {platform.python_version()}, "
          f"{platform.machine()}")
    print("| filter | median [us] | p99 [us] | median / ours |")
    print("|---|---:|---:|---:|")
    rows = (
        ("orca_estimator ThesisEKF" + (", compiled kernels" if jit.COMPILED else ""),
         ours),
        ("orca_estimator ThesisEKF, plain Python", plain),
        ("filterpy ExtendedKalmanFilter, our fused model step", theirs),
        ("filterpy ExtendedKalmanFilter, textbook f and F functions", textbook),
    )
    for name, t in rows:
        ratio = np.median(t) / np.median(ours)
        print(f"| {name} | {np.median(t):.1f} | {np.percentile(t, 99):.1f} | {ratio:.2f}x |")
    print(f"largest state difference between the filters at the end: {diff:.2e}")
    print("FusionEKF, IMU on (11 states), same frames:")
    print("| step | median [us] | p99 [us] |")
    print("|---|---:|---:|")
    for name, t in (("IMU sample: predict 5 ms + update", imu), ("camera update", cam)):
        print(f"| {name} | {np.median(t):.1f} | {np.percentile(t, 99):.1f} |")


if __name__ == "__main__":
    main()
