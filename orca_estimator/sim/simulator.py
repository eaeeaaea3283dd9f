"""Closed-loop car simulator with ground truth: the ORCA plant (plant.py) at 1 kHz RK4, a driver,
and configurable sensors (camera, IMU, rear wheel speed) with noise, latency and faults."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.sim.plant import OrcaPlant, specific_force

Controller = Callable[[float, np.ndarray], tuple[float, float]]


@dataclass
class CameraConfig:
    rate_hz: float = 100.0
    var_px_m2: float = 2.05e-8  # thesis eq. 3.12
    var_py_m2: float = 5.3e-8  # thesis eq. 3.13
    var_yaw_rad2: float = 4.1e-5  # chosen, docs/parameters.md (eq. 3.14 is cut off)
    latency_s: float = 0.0  # capture to delivery
    drop_prob: float = 0.0  # independent frame drops
    bursts: list[tuple[float, float]] = field(default_factory=list)  # (start, duration) [s]
    outlier_prob: float = 0.0
    outlier_pos_m: float = 0.04  # outliers are off by up to this much
    outlier_yaw_rad: float = math.pi / 2  # and have a wrong yaw, up to this much


@dataclass
class ImuConfig:
    rate_hz: float = 200.0
    gyro_noise_rad_s: float = 0.02
    accel_noise_mps2: float = 0.3
    gyro_bias_rad_s: float = 0.0
    accel_bias_mps2: tuple[float, float] = (0.0, 0.0)
    bias_walk_gyro: float = 0.0  # random-walk density [rad/s/sqrt(s)]
    bias_walk_accel: float = 0.0  # [m/s^2/sqrt(s)]


@dataclass
class WheelConfig:
    rate_hz: float = 100.0
    radius_m: float = 0.0105
    counts_per_rev: int = 32  # encoder quantisation
    slip_stiffness_n: float = 1.0  # Frx = C_kappa * kappa for the rear slip ratio


@dataclass
class SimConfig:
    duration_s: float = 20.0
    dt_s: float = 0.001  # plant step (RK4)
    control_rate_hz: float = 100.0
    actuation_delay_s: float = 0.0
    steering_time_constant_s: float = 0.0  # the servo's first-order lag on delta (0: none)
    camera: CameraConfig = field(default_factory=CameraConfig)
    imu: ImuConfig | None = None
    wheel: WheelConfig | None = None
    x0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass
class SimRun:
    """Everything one run produced. Truth arrays are per plant step."""

    t: np.ndarray  # [N] plant step times [s]
    x: np.ndarray  # [N, 6] true state
    u_applied: np.ndarray  # [N, 2] input acting on the plant (after the actuation delay)
    slip_angle_front: np.ndarray  # tyre truth: left limits at t (input before a switch at t)
    slip_angle_rear: np.ndarray
    Ffy: np.ndarray
    Fry: np.ndarray
    Frx: np.ndarray
    accel: np.ndarray  # [N, 2] true specific force in the car frame [m/s^2]
    cmd_t: np.ndarray  # [M] command issue times
    cmd_u: np.ndarray  # [M, 2] commands (D, delta) as the controller sent them
    cam_t: np.ndarray  # [K] capture times (the stamp a camera frame carries)
    cam_arrival: np.ndarray  # [K] delivery times (capture + latency)
    cam_z: np.ndarray  # [K, 3] measured (x, y, yaw wrapped); NaN rows never arrive
    cam_valid: np.ndarray  # [K] bool: delivered
    cam_outlier: np.ndarray  # [K] bool: delivered but corrupted
    imu_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    imu: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # [gyro_z, ax, ay]
    imu_bias: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # true biases
    wheel_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wheel_omega: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [rad/s]
    dt: float = 0.001

    def truth_index(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(np.asarray(t) / self.dt).astype(int), 0, len(self.t) - 1)


def simulate(cfg: SimConfig, controller: Controller, seed: int = 0,
             plant: OrcaPlant | None = None) -> SimRun:
    """Run the plant in closed loop with `controller(t, true_state) -> (D, delta)`."""
    rng = np.random.default_rng(seed)
    plant = plant or OrcaPlant()
    n = int(round(cfg.duration_s / cfg.dt_s)) + 1
    h = cfg.dt_s
    ctrl_every = max(1, int(round(1.0 / (cfg.control_rate_hz * h))))
    cam_every = max(1, int(round(1.0 / (cfg.camera.rate_hz * h))))
    delay_steps = int(round(cfg.actuation_delay_s / h))

    t = np.arange(n) * h
    X = np.zeros((n, 6))
    U = np.zeros((n, 2))
    F = np.zeros((n, 5))
    A = np.zeros((n, 2))
    cmd_t: list[float] = []
    cmd_u: list[tuple[float, float]] = []
    pending: list[tuple[int, tuple[float, float]]] = []  # (apply at step, u)

    x = list(cfg.x0)
    u_plant = u_target = (0.0, 0.0)
    tau = cfg.steering_time_constant_s
    decay = math.exp(-h / tau) if tau > 0.0 else 0.0  # the servo's lag over one plant step
    for k in range(n):
        if k % ctrl_every == 0:
            cmd = controller(t[k], np.array(x))
            cmd_t.append(t[k])
            cmd_u.append(cmd)
            pending.append((k + delay_steps, cmd))
        # Tyre truth is the left limit at t_k: the input in effect over [t_{k-1}, t_k), the one
        # an estimate stamped t_k can know of. The state is continuous, so X[k] is unambiguous.
        f = plant.forces(x, u_plant)
        F[k] = (f.slip_angle_front, f.slip_angle_rear, f.Ffy, f.Fry, f.Frx)
        while pending and pending[0][0] <= k:
            u_target = pending.pop(0)[1]
        u_plant = (u_target[0], u_target[1] + (u_plant[1] - u_target[1]) * decay)
        xdot, _ = plant.derivatives(x, u_plant)
        X[k] = x
        U[k] = u_plant
        A[k] = specific_force(x, xdot)
        x = plant.step(x, u_plant, h)

    run = SimRun(
        t=t, x=X, u_applied=U, slip_angle_front=F[:, 0], slip_angle_rear=F[:, 1], Ffy=F[:, 2],
        Fry=F[:, 3], Frx=F[:, 4], accel=A, cmd_t=np.array(cmd_t), cmd_u=np.array(cmd_u),
        cam_t=np.zeros(0), cam_arrival=np.zeros(0), cam_z=np.zeros((0, 3)),
        cam_valid=np.zeros(0, bool), cam_outlier=np.zeros(0, bool), dt=h,
    )
    _camera(run, cfg.camera, cam_every, rng)
    if cfg.imu is not None:
        _imu(run, cfg.imu, rng)
    if cfg.wheel is not None:
        _wheel(run, cfg.wheel, plant, rng)
    return run


def _camera(run: SimRun, c: CameraConfig, every: int, rng: np.random.Generator) -> None:
    idx = np.arange(0, len(run.t), every)
    tc = run.t[idx]
    truth = run.x[idx][:, [0, 2, 4]]
    std = np.sqrt([c.var_px_m2, c.var_py_m2, c.var_yaw_rad2])
    z = truth + rng.standard_normal(truth.shape) * std
    valid = rng.random(len(tc)) >= c.drop_prob
    for start, dur in c.bursts:
        valid &= ~((tc >= start) & (tc < start + dur))
    outlier = valid & (rng.random(len(tc)) < c.outlier_prob)
    k = int(outlier.sum())
    if k:
        ang = rng.uniform(0, 2 * np.pi, k)
        mag = rng.uniform(0.5, 1.0, k) * c.outlier_pos_m
        z[outlier, 0] += mag * np.cos(ang)
        z[outlier, 1] += mag * np.sin(ang)
        z[outlier, 2] += rng.choice([-1, 1], k) * rng.uniform(0.3, 1.0, k) * c.outlier_yaw_rad
    z[:, 2] = [wrap(a) for a in z[:, 2]]
    z[~valid] = np.nan
    run.cam_t, run.cam_arrival, run.cam_z = tc, tc + c.latency_s, z
    run.cam_valid, run.cam_outlier = valid, outlier


def _imu(run: SimRun, c: ImuConfig, rng: np.random.Generator) -> None:
    every = max(1, int(round(1.0 / (c.rate_hz * run.dt))))
    idx = np.arange(0, len(run.t), every)
    dt = every * run.dt
    m = len(idx)
    bias = np.zeros((m, 3))
    bias[0] = (c.gyro_bias_rad_s, *c.accel_bias_mps2)
    walk = rng.standard_normal((m, 3)) * math.sqrt(dt) * np.array(
        [c.bias_walk_gyro, c.bias_walk_accel, c.bias_walk_accel]
    )
    bias = bias[0] + np.cumsum(np.vstack([np.zeros(3), walk[1:]]), axis=0)
    meas = np.c_[run.x[idx, 5], run.accel[idx]] + bias
    meas += rng.standard_normal((m, 3)) * np.array(
        [c.gyro_noise_rad_s, c.accel_noise_mps2, c.accel_noise_mps2]
    )
    run.imu_t, run.imu, run.imu_bias = run.t[idx], meas, bias


def _wheel(run: SimRun, c: WheelConfig, plant: OrcaPlant, rng: np.random.Generator) -> None:
    # Rear wheel speed: vehicle speed plus longitudinal slip kappa = Frx / C_kappa, and extra
    # spin when the drivetrain asks for more than traction allows.
    kappa = run.Frx / c.slip_stiffness_n
    omega_true = run.x[:, 1] * (1.0 + kappa) / c.radius_m
    angle = np.cumsum(omega_true) * run.dt
    counts = np.floor(angle / (2 * np.pi) * c.counts_per_rev)
    every = max(1, int(round(1.0 / (c.rate_hz * run.dt))))
    idx = np.arange(every, len(run.t), every)
    dcount = counts[idx] - counts[idx - every]
    run.wheel_t = run.t[idx]
    run.wheel_omega = dcount * 2 * np.pi / c.counts_per_rev / (every * run.dt)
