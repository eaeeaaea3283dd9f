"""The thesis EKF with the on-car sensors of chapter 6.2: gyro yaw rate, accelerometer with bias
states, and the rear wheel speed. Each sensor is optional (params.sensors); with both off this is
filters.thesis_ekf.ThesisEKF, state and arithmetic unchanged.

State with the IMU on (11): [Px, vx, Py, vy, psi, psi_dot, d_ax, d_ay, b_gz, b_ax, b_ay]
  d_ax, d_ay  the single-track model's acceleration error [m/s^2]: vx' = f_vx + d_ax,
              vy' = f_vy + d_ay; first-order Gauss-Markov (correlation time tau, std sigma_d)
  b_gz        gyro z bias [rad/s], random walk
  b_ax, b_ay  accelerometer biases [m/s^2], random walks
Next, where noise.disturbance_* ask for them, the model's error as states, the same
Gauss-Markov form with noise.disturbance_tau_s: camera only d_x, d_y (the IMU's d_ax, d_ay where
it is on), and d_r in psi_dot' = f + d_r either way. Q is white: an error of the model that
lasts (a yaw moment it gets wrong) would otherwise make the filter lag the car.
With marker.wobble_* set, six more follow (last): the marker's ringing, added to the camera's
pose (filters/marker_wobble.py).
Measurements
  gyro    z = psi_dot + b_gz                                              (thesis 6.2.2)
  accel   z = a(x, u) + d + b_a, a = ((Frx - Ffy sin d)/m, (Fry + Ffy cos d)/m)
  wheel   z = omega_r = vx (1 + kappa) / R, kappa = Frx(D, vx) / C_kappa   (thesis 6.3, fn. 3)

Why the accelerometer bias is observable (thesis 6.2.3): "acceleration plus a constant offset,
both constant" cannot be separated. Here the acceleration is not a free state: the tyre and motor
model predicts it from the state and the input (the thesis' hint: the motor model as a measurement
of the longitudinal force), the model's error d is pulled to zero within tau, and the camera pins
the integral of the acceleration through the positions. A reading that stays away from the
camera-tracked motion for longer than tau can only be b. bench/accuracy.py shows its error over
time on runs with a known simulated bias. The IMU is taken at the CoG, axes along base_link.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from orca_estimator.core import jit
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.model import NX, PSI, PSI_DOT, VX, VY
from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.camera import camera_r, marker_measurement
from orca_estimator.filters.kalman import (
    IMU,
    NONFINITE,
    WHEEL,
    Disturbance,
    FilterState,
    Gate,
    Rates,
    Update,
    camera_gated,
    dense_gated,
    kalman_update,
    substep_count,
)
from orca_estimator.filters.marker_wobble import MEASURED, N_WOBBLE, MarkerWobble
from orca_estimator.filters.thesis_ekf import ThesisEKF, checked_tyre_forces

if jit.NUMBA:
    from orca_estimator.filters import compiled

IMU_STATES = ("d_ax", "d_ay", "b_gz", "b_ax", "b_ay")
STEP_CACHE = 32  # step lengths whose (F, Q) are kept
DAX, DAY, BGZ, BAX, BAY = range(NX, NX + len(IMU_STATES))


class FusionEKF(ThesisEKF):
    """ThesisEKF plus gyro, accelerometer and wheel-speed updates, applied one at a time at
    their own timestamps by the caller (pipeline.CarEstimator orders them)."""

    name = "fusion_ekf"

    def __init__(self, params: EstimatorParams) -> None:
        super().__init__(params)
        s = params.sensors
        self.imu_enabled, self.wheel_enabled = s.imu_enabled, s.wheel_enabled
        self.sensors = frozenset(k for k, on in ((IMU, s.imu_enabled), (WHEEL, s.wheel_enabled))
                                 if on)
        self.nx = NX + (len(IMU_STATES) if self.imu_enabled else 0)
        # the model's own error as states (camera only: d_x, d_y; always: d_r), after the IMU's
        n = params.noise
        self._dist: list[tuple[int, int, float]] = []  # (state row, index, variance)
        for row, std, on in ((VX, n.disturbance_accel_x_std_mps2, not self.imu_enabled),
                             (VY, n.disturbance_accel_y_std_mps2, not self.imu_enabled),
                             (PSI_DOT, n.disturbance_yaw_accel_std_rad_s2, True)):
            if on and std > 0.0:
                self._dist.append((row, self.nx, std**2))
                self.nx += 1
        self._tau_dist = n.disturbance_tau_s
        # the marker's wobble states follow (filters/marker_wobble.py); None: none
        self.wobble = MarkerWobble(params.marker) if params.marker.wobbles else None
        self._wobble_rows = [self.nx + i for i in MEASURED]
        self.nx += N_WOBBLE if self.wobble else 0
        if self.wobble:
            self.R = self._R_file = camera_r(params, wobble_states=True)
        # (F, Q) by step length: a camera frame between two IMU samples makes steps of a few
        # lengths that alternate, so one cached step would be rebuilt at nearly every predict
        self._steps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._pieces: dict[float, tuple] = {}  # _one_piece's (h, n, F, Q) by a piece's length
        self._gyro_scale = s.gyro_scale  # the gyro reads scale x (psi_dot + bias)
        self._R_imu = np.diag([s.gyro_noise_rad_s**2, s.accel_noise_mps2**2,
                               s.accel_noise_mps2**2])
        self._R_gyro = self._R_imu[:1, :1].copy()  # the gyro's row alone (contiguous)
        self._R_wheel = np.array([[s.wheel_noise_rad_s**2]])
        self._tau = s.accel_disturbance_tau_s
        self._var_d = s.accel_disturbance_std_mps2**2
        self._walk = np.array([s.gyro_bias_walk_rad_s_sqrt_s, s.accel_bias_walk_mps2_sqrt_s,
                               s.accel_bias_walk_mps2_sqrt_s]) ** 2
        self._init_bias = np.array([s.gyro_bias_init_std_rad_s, s.accel_bias_init_std_mps2,
                                    s.accel_bias_init_std_mps2]) ** 2
        self.sensor_gate = Gate(s.gate_chi2, params.filter.gate_max_consecutive)
        self._accel_var_max = s.accel_max_velocity_std_mps**2
        self._radius = s.wheel_radius_m
        self._c_kappa = s.wheel_slip_stiffness_n
        self._max_slip = s.wheel_max_slip_ratio
        self._wheel_std_mps = s.wheel_noise_rad_s * s.wheel_radius_m
        self._q6 = np.diag(self.Q).copy()
        if self.imu_enabled:
            self._q6[[VX, VY, PSI]] = (s.imu_q_vx_m2_s2, s.imu_q_vy_m2_s2, s.imu_q_yaw_rad2)
        self._F6 = np.eye(NX)
        self.trapezoid = params.filter.trapezoid_kinematics or (
            self.imu_enabled and s.imu_trapezoid_kinematics)
        self.x = np.zeros(self.nx)
        self.P = np.eye(self.nx)
        self._identity = np.eye(self.nx)
        # the compiled sensor updates' H and innovation, written afresh by each
        self._imu_rows = np.empty((3, self.nx)), np.empty(3)
        self._wheel_row = np.empty((1, self.nx)), np.empty(1)
        self.wheel_kappa: float | None = None  # slip ratio from the wheel speeds, smoothed
        self._kappa_gain = s.slip_ratio_smoothing

    def initialize(self, z: np.ndarray, rates: Rates | None = None) -> None:
        super().initialize(z, rates)
        self.wheel_kappa = None
        if self.nx == NX:
            return
        x, P = np.zeros(self.nx), np.zeros((self.nx, self.nx))
        x[:NX], P[:NX, :NX] = self.x, self.P
        if self.imu_enabled:
            P[DAX, DAX] = P[DAY, DAY] = self._var_d
            P[BGZ:BAY + 1, BGZ:BAY + 1] = np.diag(self._init_bias)
        for _, i, var in self._dist:
            P[i, i] = var
        if self.wobble:
            w = self.nx - N_WOBBLE
            P[w:, w:] = self.wobble.stationary
        self.x, self.P = x, P

    def reset(self) -> None:
        super().reset()
        self.sensor_gate.in_a_row = 0

    # -- time update ---------------------------------------------------------------------------
    def predict(self, u: np.ndarray, dt: float) -> None:
        if self.nx == NX:
            super().predict(u, dt)
            return
        if dt <= 0.0:
            return
        n = substep_count(dt, self.ts_s, self.substeps)
        h = dt / n
        F, Q = self._augmented_step(h)
        if jit.COMPILED:
            m = self.model
            x, P = np.empty(self.nx), np.empty((self.nx, self.nx))
            compiled.predict_augmented(m.constants_record, m.kinematic, self.x, self.P,
                                       float(u[0]), float(u[1]), h, n, F, Q, self.trapezoid, x, P)
            self.x, self.P = x, P
            return
        Fe = F[NX:, NX:]  # the added states are linear: disturbance, biases, wobble
        u = np.asarray(u, float)
        F6, dist = self._F6, self._dist
        x, P = self.x, self.P
        for _ in range(n):
            x6 = self.model.step_jacobian_into(x[:NX], u, h, 1, F6, self.trapezoid)
            if self.imu_enabled:
                x6[VX] += h * x[DAX]  # Euler: the disturbance acts over the step
                x6[VY] += h * x[DAY]
            for row, i, _ in dist:
                x6[row] += h * x[i]
            x = np.concatenate([x6, Fe.dot(x[NX:])])
            F[:NX, :NX] = F6
            P = F.dot(P).dot(F.T)
            P += Q
        self.x, self.P = x, P

    def _one_piece(self, segments, u) -> tuple[float, float, float, int, np.ndarray,
                                               np.ndarray] | None:
        """(D, delta, h, n, F, Q) for the fused kernels: n steps of h with the input's one
        piece, and their (F, Q); or no step (a measurement at the time of the one before; u
        then). None where they do not take it: not compiled, no states beyond the six, or
        several pieces."""
        if not (jit.COMPILED and self.nx > NX and len(segments) <= 1):
            return None
        if not segments:
            return float(u[0]), float(u[1]), 0.0, 0, self._identity, self._identity
        (v, dt), = segments
        step = self._pieces.get(dt)  # a stream's pieces take a few lengths: looked up once
        if step is None:
            if not dt > 0.0:
                return None
            n = substep_count(dt, self.ts_s, self.substeps)
            step = (dt / n, n, *self._augmented_step(dt / n))
            if len(self._pieces) >= STEP_CACHE:
                self._pieces.clear()
            self._pieces[dt] = step
        return (float(v[0]), float(v[1]), *step)

    def advance_pose(self, segments, z: np.ndarray) -> Update:
        """predict_segments(segments), then update_pose(z): with the kernels, a pose at the CoG
        after one piece of input, or none, in one call (compiled.augmented_pose_fuse)."""
        if self.nx == NX:  # no states beyond the six: the thesis EKF's
            return super().advance_pose(segments, z)
        piece = (self._one_piece(segments, (0.0, 0.0)) if not self.wobble and self.marker.at_cog
                 else None)
        zx, zy, zpsi = float(z[0]), float(z[1]), float(z[2])
        if piece is None or not (math.isfinite(zx) and math.isfinite(zy)
                                 and math.isfinite(zpsi)):
            return super().advance_pose(segments, z)
        u0, u1, h, n, F, Q = piece
        m = self.model
        x, P, x1, P1 = self._kernel_outputs()
        eps = np.empty(3)
        nis = compiled.augmented_pose_fuse(m.constants_record, m.kinematic, self.x, self.P, u0,
                                           u1, h, n, F, Q, self.trapezoid, zx, zy, zpsi,
                                           self._R_diag, x, P, x1, P1, eps)
        self.x, self.P, nis, status = camera_gated(x, P, eps, self.R, self.camera_gate, nis,
                                                   x1, P1)
        return Update(status, nis, eps)

    def advance_sensor(self, segments, kind: str, z: tuple[float, ...], u: Sequence[float],
                       ) -> Update:
        """predict_segments(segments), then update_sensor(kind, z, u): with the kernels, an IMU
        sample or a wheel speed after one piece of input (whose input is u), or none, in one
        call (compiled.augmented_imu_fuse, augmented_wheel_fuse)."""
        fused = (kind == IMU and self.imu_enabled) or (kind == WHEEL and self.wheel_enabled)
        piece = self._one_piece(segments, u) if fused else None
        if piece is None:
            return super().advance_sensor(segments, kind, z, u)
        if kind == WHEEL:
            return self._advance_wheel(piece, segments, float(z[0]), u)
        gyro, accel_x, accel_y = z[0] / self._gyro_scale, float(z[1]), float(z[2])
        u0, u1, h, n, F, Q = piece
        if not (math.isfinite(gyro) and math.isfinite(accel_x) and math.isfinite(accel_y)
                and (u0, u1) == (float(u[0]), float(u[1]))):
            return super().advance_sensor(segments, kind, z, u)
        m = self.model
        x, P, x1, P1 = self._kernel_outputs()
        H, e = self._imu_rows  # the kernel's scratch: nothing keeps them
        nis, rows = compiled.augmented_imu_fuse(
            m.constants_record, m.kinematic, self.x, self.P, u0, u1, h, n, F, Q,
            self.trapezoid, gyro, accel_x, accel_y, self._accel_var_max, self._R_imu, x, P, x1,
            P1, H, e)
        R = self._R_imu if rows == 3 else self._R_gyro
        self.x, self.P, nis, status = dense_gated(x, P, e[:rows], R, H[:rows],
                                                  self.sensor_gate, nis, x1, P1)
        return Update(status, nis)

    def _advance_wheel(self, piece: tuple, segments, omega: float, u: Sequence[float],
                       ) -> Update:
        """advance_sensor for a wheel speed, by compiled.augmented_wheel_fuse."""
        u0, u1, h, n, F, Q = piece
        if not math.isfinite(omega) or u0 != float(u[0]):
            return super().advance_sensor(segments, WHEEL, (omega,), u)
        m = self.model
        x, P, x1, P1 = self._kernel_outputs()
        H, e = self._wheel_row
        nis = compiled.augmented_wheel_fuse(
            m.constants_record, m.kinematic, self.x, self.P, u0, u1, h, n, F, Q,
            self.trapezoid, omega, self._radius, self._c_kappa, self._R_wheel, x, P, x1, P1, H,
            e)
        if self._wheel_spins(float(e[0]), float(x[VX])):
            self.x, self.P = x, P  # predicted, not fused
            self._measure_slip(omega)
            return Update(UpdateStatus.GATED, float(nis))
        self.x, self.P, nis, status = dense_gated(x, P, e, self._R_wheel, H, self.sensor_gate,
                                                  nis, x1, P1)
        return self._wheel_slip(Update(status, nis), omega)

    def _wheel_spins(self, e: float, vx: float) -> bool:
        """Whether a wheel speed's innovation e [rad/s] says the wheel is not rolling on the
        ground: spinning, locked or its encoder dead (on real logs, slip ratios of 3 in a drift
        and encoders reading 0 at 3 m/s). The encoder then measures the wheel, not vx, and no
        noise value makes that a measurement of the car; the camera keeps the filter right."""
        limit = self._max_slip * max(abs(vx), self.model.vx_min) + 3.0 * self._wheel_std_mps
        return self._max_slip > 0.0 and abs(e) * self._radius > limit

    def _augmented_step(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(F, Q) over a step of h with every state; F's first NX square is the caller's to
        fill. Cached by h to 1e-12 s (stamps on a 10 ms grid give steps that differ in their last
        bits), up to STEP_CACHE lengths (dropouts and jitter add others)."""
        key = round(h, 12)
        cached = self._steps.get(key)
        if cached is not None:
            return cached
        F, Q = np.eye(self.nx), np.zeros((self.nx, self.nx))
        Q[:NX, :NX] = np.diag(self._q6 * (h / self.ts_s))
        if self.imu_enabled:
            phi = math.exp(-h / self._tau)
            F[VX, DAX] = F[VY, DAY] = h
            F[DAX, DAX] = F[DAY, DAY] = phi
            Q[DAX, DAX] = Q[DAY, DAY] = self._var_d * (1.0 - phi * phi)
            Q[BGZ:BAY + 1, BGZ:BAY + 1] = np.diag(self._walk * h)
        phi = math.exp(-h / self._tau_dist)
        for row, i, var in self._dist:
            F[row, i], F[i, i] = h, phi
            Q[i, i] = var * (1.0 - phi * phi)
        if self.wobble:
            w = self.nx - N_WOBBLE
            F[w:, w:], Q[w:, w:] = self.wobble.step(h)
        if len(self._steps) >= STEP_CACHE:
            self._steps.clear()
        self._steps[key] = (F, Q)
        return F, Q

    # -- the camera, with the marker's wobble --------------------------------------------------
    def update_pose(self, z: np.ndarray) -> Update:
        if not self.wobble:
            return super().update_pose(z)
        zz = np.asarray(z, float)
        if not np.all(np.isfinite(zz)):
            return NONFINITE
        e, H = self.camera_measurement(self.x, zz)
        self.x, self.P, nis, status = kalman_update(self.x, self.P, e, self.R, H,
                                                    self.camera_gate)
        return Update(status, nis, e)

    def camera_measurement(self, x: np.ndarray, z: np.ndarray,
                           ) -> tuple[np.ndarray, np.ndarray]:
        """(innovation, H) of a camera pose z at state x: the marker's pose plus its wobble."""
        e, H = marker_measurement(x, z, self.marker)
        if self.wobble:
            rows = self._wobble_rows
            e -= x[rows]
            H[(0, 1, 2), rows] = 1.0
        return e, H

    # -- measurement updates -------------------------------------------------------------------
    def update_sensor(self, kind: str, z: tuple[float, ...], u: Sequence[float]) -> Update:
        if kind == IMU and self.imu_enabled:
            return self.update_imu(z[0], z[1], z[2], u)
        if kind == WHEEL and self.wheel_enabled:
            return self.update_wheel(z[0], u)
        raise ValueError(f"{self.name} does not fuse {kind} (sensors: {sorted(self.sensors)})")

    def update_imu(self, gyro_z: float, accel_x: float, accel_y: float, u: Sequence[float],
                   ) -> Update:
        """One IMU sample: z = [psi_dot + b_gz, a_x + d_ax + b_ax, a_y + d_ay + b_ay]."""
        gyro = gyro_z / self._gyro_scale
        if not (math.isfinite(gyro) and math.isfinite(accel_x) and math.isfinite(accel_y)):
            return NONFINITE
        if jit.COMPILED:
            m = self.model
            H, e = np.empty((3, self.nx)), np.empty(3)
            rows = compiled.imu_measurement(m.constants_record, m.kinematic, self.x, self.P,
                                            gyro, float(accel_x), float(accel_y), float(u[0]),
                                            float(u[1]), self._accel_var_max, H, e)
            if rows == 3:
                return self._fuse(H, e, self._R_imu)
            return self._fuse(H[:1], e[:1], self._R_gyro)
        z = np.array((gyro, accel_x, accel_y), float)
        H, e, R = self.imu_measurement(z, np.asarray(u, float))
        return self._fuse(H, e, R)

    def imu_measurement(self, z: np.ndarray, u: np.ndarray,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(H, innovation, R) of an IMU sample at the current state."""
        x, P = self.x, self.P
        if P[VX, VX] > self._accel_var_max or P[VY, VY] > self._accel_var_max:
            # start-up: the velocity is not known well enough to linearise the tyre and motor
            # model at (from rest, at vx = 0, the accelerometer would "measure" vx through the
            # C0 ramp and collapse its variance). The gyro alone until the camera has settled.
            H = np.zeros((1, self.nx))
            H[0, PSI_DOT] = H[0, BGZ] = 1.0
            return H, np.array([z[0] - x[PSI_DOT] - x[BGZ]]), self._R_gyro
        (ax, ay), (jx, jy) = self.model.specific_force(x[:NX], u)
        H = np.zeros((3, self.nx))
        H[0, PSI_DOT] = H[0, BGZ] = 1.0
        if abs(x[VX]) > self.model.vx_min:
            # below vx_min the model is the low-speed stand-in (model.py): there the
            # accelerometer informs d and b, not the velocities
            H[1, [VX, VY, PSI_DOT]] = jx
            H[2, [VX, VY, PSI_DOT]] = jy
        H[1, DAX] = H[1, BAX] = H[2, DAY] = H[2, BAY] = 1.0
        pred = (x[PSI_DOT] + x[BGZ], ax + x[DAX] + x[BAX], ay + x[DAY] + x[BAY])
        return H, z - pred, self._R_imu

    def update_wheel(self, omega: float, u: Sequence[float]) -> Update:
        """Rear wheel speed [rad/s]: z = vx (1 + Frx / C_kappa) / R."""
        if not math.isfinite(omega):
            return NONFINITE
        H, e = self.wheel_measurement(omega, u)
        if self._wheel_spins(float(e[0]), float(self.x[VX])):
            S = H.dot(self.P).dot(H.T) + self._R_wheel
            self._measure_slip(omega)
            return Update(UpdateStatus.GATED, float(e[0] ** 2 / S[0, 0]))
        return self._wheel_slip(self._fuse(H, e, self._R_wheel), omega)

    def _wheel_slip(self, update: Update, omega: float) -> Update:
        """After a wheel speed's update: an accepted one refreshes the smoothed slip ratio."""
        if update.status is UpdateStatus.ACCEPTED or update.status is UpdateStatus.FORCED:
            self._measure_slip(omega)
        return update

    def _measure_slip(self, omega: float) -> None:
        """The smoothed slip ratio, from a wheel speed fused or refused as spinning (which
        measures the slip, not vx). One encoder sample resolves kappa to about +-0.1 (2 pi /
        32 counts in 10 ms): smoothed over a few samples, it is a measurement of the slip;
        thesis footnote 3."""
        vx = float(self.x[VX])
        kappa = (omega * self._radius - vx) / max(abs(vx), self.model.vx_min)
        k0 = self.wheel_kappa
        self.wheel_kappa = kappa if k0 is None else k0 + self._kappa_gain * (kappa - k0)

    def wheel_measurement(self, omega: float, u: Sequence[float],
                          ) -> tuple[np.ndarray, np.ndarray]:
        """(H, innovation) of a rear wheel speed at the current state."""
        m = self.model
        vx = float(self.x[VX])
        frx, frx_vx = m.rear_drive_force(float(u[0]), vx)
        ck, r = self._c_kappa, self._radius
        H = np.zeros((1, self.nx))
        H[0, VX] = (1.0 + frx / ck + vx * frx_vx / ck) / r
        return H, np.array([omega - vx * (1.0 + frx / ck) / r])

    def _fuse(self, H: np.ndarray, e: np.ndarray, R: np.ndarray) -> Update:
        self.x, self.P, nis, status = kalman_update(self.x, self.P, e, R, H, self.sensor_gate)
        return Update(status, nis)

    def forget(self, kind: str) -> None:
        if kind == WHEEL:
            self.wheel_kappa = None  # the wheel went quiet: the model's slip ratio

    # -- state ---------------------------------------------------------------------------------
    def get_state(self) -> FilterState:
        return FilterState(self.x.copy(), self.P.copy(), self.initialized,
                           (self.camera_gate.state(), self.sensor_gate.in_a_row,
                            self.wheel_kappa))

    def set_state(self, state: FilterState) -> None:
        super().set_state(state)
        memory = state.memory + (0, 0, None)[len(state.memory):]
        _, self.sensor_gate.in_a_row, self.wheel_kappa = memory[:3]

    # -- outputs -------------------------------------------------------------------------------
    def estimate(self, u: np.ndarray, update: Update) -> Estimate:
        x6, P6 = self.x[:NX].copy(), self.P[:NX, :NX].copy()
        tyres, finite = checked_tyre_forces(self.model, x6, P6, u)
        # thesis footnote 3's ratio (vx / R) / omega is 1 / (1 + kappa)
        kappa = tyres.Frx / self._c_kappa
        bias = None
        if self.imu_enabled:
            bias = (float(self.x[BGZ]), float(self.x[BAX]), float(self.x[BAY]))
        return Estimate(
            x=x6,
            P=P6,
            tyres=tyres,
            status=update.status,
            nis=update.nis,
            innovation=update.innovation,
            slip_ratio_rear=kappa,
            slip_ratio_rear_wheel=kappa if self.wheel_kappa is None else self.wheel_kappa,
            imu_bias=bias,
            finite=finite,
        )

    def disturbance(self) -> Disturbance:
        return self.disturbance_of(self.x)

    def disturbance_of(self, x: np.ndarray) -> Disturbance:
        """The disturbance states of a state x of this filter's layout."""
        d = [0.0, 0.0, 0.0]
        tau_xy = self._tau_dist
        if self.imu_enabled:
            d[0], d[1], tau_xy = float(x[DAX]), float(x[DAY]), self._tau
        for row, i, _ in self._dist:
            d[(VX, VY, PSI_DOT).index(row)] = float(x[i])
        return Disturbance(d[0], d[1], d[2], tau_xy, self._tau_dist)
