"""Interacting multiple models (IMM, Blom and Bar-Shalom 1988): the thesis' dynamic EKF and a
kinematic constant-velocity EKF, run side by side on the camera and blended by how well each
explains it.

Why: the single-track model's lateral modes are fast (tens to hundreds of 1/s), so within a
frame the dynamic filter's vy and yaw rate follow what the model makes of the inputs. Where the
model fits (the identified car, within its envelope), that is what makes it better than any
kinematic estimate. Where it does not (a spin, a slide, a car not yet identified), the model
drags the estimate away, the camera's innovations grow, and the kinematic mode takes over: the
estimate is never worse than a kinematic filter's, and returns to the model once it fits again.

Cycle per camera frame (Bar-Shalom, Li, Kirubarajan 2001, ch. 11.6):
    mixing      c_j = sum_i pi_ij mu_i,  mu_i|j = pi_ij mu_i / c_j,
                x0_j = sum_i mu_i|j x_i,  P0_j = sum_i mu_i|j (P_i + (x_i - x0_j)(.)^T)
    predict and update each mode with its own model
    mode update mu_j = c_j L_j / sum,  L_j = N(e_j; 0, S_j)
    output      x = sum_j mu_j x_j,  P = sum_j mu_j (P_j + (x_j - x)(.)^T)
Both modes are the fusion EKF (the same states, camera model, on-car sensors and gates); the
kinematic one runs KinematicModel, whose accelerations are white noise. The camera's frames
update the mode probabilities; IMU and wheel samples update each mode's state.

The kinematic mode's lateral and yaw-rate noise can follow its own innovations
(filter.imm_adaptive_tau_s; covariance matching, Mehra 1972): its camera NIS is averaged over
that time, each frame's counted up to the gate's threshold, and where the average is above 3
(the NIS's expectation for three measured values) the white-noise variances of vy and the yaw
rate are raised by that ratio. So the mode can be tight while the car corners steadily and
still follow a slide, in which, with fixed noise, both modes miss the frames until the filter
diverges (docs/real_data.md, "The kinematic mode's lateral noise").

A frame beyond the gate is admitted all the same where it moves on from the two frames admitted
just before it as a car can: their second difference within filter.gate_continue_accel_mps2
and gate_continue_yaw_accel_rad_s2 (plus three sigma of the camera's noise). Then it is the
car that moved and both modes that missed it, in a slide the tight mode could not follow
(docs/real_data.md, "Frames that continue the camera's track"); an outlier, a step of the
level or a flipped yaw jumps from the frames before it, and is refused as ever. Only the first
frame of a run: once one is refused, the gate's run decides.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.model import NX, PSI, PSI_DOT, VY, KinematicModel
from orca_estimator.core.params import EstimatorParams
from orca_estimator.filters.fusion_ekf import BAX, BAY, BGZ, FusionEKF
from orca_estimator.filters.kalman import (
    NONFINITE,
    CameraFilter,
    Disturbance,
    FilterState,
    Gate,
    Rates,
    Update,
    kalman_update,
    overflowed,
    positive_definite,
    shift_pose,
)
from orca_estimator.filters.thesis_ekf import checked_tyre_forces

DYNAMIC, KINEMATIC = 0, 1
MIN_PROBABILITY = 1e-4  # a mode never dies: it must be able to take over again
EXPECTED_NIS = 3.0  # of a consistent filter's 3-dof camera innovation
NIS_CAP_UNGATED = 100.0  # what one frame's NIS counts at most where the gate is off
_LOG_NORM = 1.5 * math.log(2.0 * math.pi)  # of a 3-d Gaussian
CONTINUE_MAX_GAP_S = 0.1  # frames further apart than this do not make a track


def _kinematic_q(params: EstimatorParams) -> np.ndarray:
    """Q per Ts step: white-noise accelerations (filter.imm_sigma_*) and the dynamic filter's
    position and yaw entries. Apart for vx and vy: in the car frame the throttle changes vx by
    metres per second squared, while a car turning at a steady speed keeps vy (its lateral
    acceleration is vx r, which the rotating frame carries)."""
    n, f = params.noise, params.filter
    ts = f.ts_s
    return np.array([n.q_px_m2, f.imm_sigma_accel_x_mps2**2 * ts, n.q_py_m2,
                     f.imm_sigma_accel_y_mps2**2 * ts, n.q_yaw_rad2,
                     f.imm_sigma_yaw_accel_rad_s2**2 * ts])


class KinematicMode(FusionEKF):
    """The fusion EKF (the same states, camera model, sensors and gates) over KinematicModel."""

    name = "kinematic_mode"

    def __init__(self, params: EstimatorParams) -> None:
        super().__init__(params)
        self.model = KinematicModel(params)
        q = _kinematic_q(params)
        self.Q = np.diag(q)
        self._q6 = q.copy()


class IMMFilter(CameraFilter):
    """The dynamic and the kinematic mode, blended (module docstring)."""

    name = "imm"

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self.modes = (FusionEKF(params), KinematicMode(params))
        dyn = self.modes[DYNAMIC]
        self.model, self.substeps, self.sensors, self.nx = (dyn.model, dyn.substeps,
                                                            dyn.sensors, dyn.nx)
        self.imu_enabled = dyn.imu_enabled
        f = params.filter
        p = f.imm_switch_probability
        self.PI = np.array([[1.0 - p, p], [p, 1.0 - p]])  # pi_ij: from mode i to mode j
        self.mu0 = np.array([f.imm_dynamic_prior, 1.0 - f.imm_dynamic_prior])
        self.mu = self.mu0.copy()
        self.camera_gate = Gate(f.gate_chi2, f.gate_max_consecutive, steps=True,
                                fault_max_consecutive=f.gate_fault_max_consecutive)
        self._adapt_tau = f.imm_adaptive_tau_s
        self._nis_cap = f.gate_chi2 if f.gate_chi2 > 0.0 else NIS_CAP_UNGATED
        self._q_lateral = (f.imm_sigma_accel_y_mps2**2, f.imm_sigma_yaw_accel_rad_s2**2)
        self._adapt = (EXPECTED_NIS, 0.0)  # the kinematic mode's mean NIS, time since a frame
        self._track = ((), 0.0)  # the last two admitted frames (z, time from the one before), since
        self._continue = (f.gate_continue_accel_mps2, f.gate_continue_yaw_accel_rad_s2)
        self.marker = params.marker
        self.R = dyn.R
        self.x = np.zeros(self.nx)
        self.P = np.eye(self.nx)

    # -- lifecycle -----------------------------------------------------------------------------
    def reset(self) -> None:
        self._initialized = False
        self.camera_gate.clear()
        self._adapt = (EXPECTED_NIS, 0.0)
        self._track = ((), 0.0)
        for m in self.modes:
            m.reset()

    def initialize(self, z: np.ndarray, rates: Rates | None = None) -> None:
        for m in self.modes:
            m.initialize(z, rates)
        self.mu = self.mu0.copy()
        self._adapt = (EXPECTED_NIS, 0.0)
        self._track = (((np.asarray(z, float), 0.0),), 0.0)
        self._combine()
        self._initialized = True

    # -- filter --------------------------------------------------------------------------------
    def predict(self, u: np.ndarray, dt: float) -> None:
        for m in self.modes:
            m.predict(u, dt)
        frames, since = self._track
        self._track = (frames, since + dt)
        if self._adapt_tau > 0.0:
            self._adapt_lateral_noise(dt)
        self._combine()

    def _adapt_lateral_noise(self, dt: float) -> None:
        """The kinematic mode's vy and yaw-rate variances grow by the excess of its mean NIS
        (module docstring) over this step."""
        mean_nis, since = self._adapt
        self._adapt = (mean_nis, since + dt)
        excess = mean_nis / EXPECTED_NIS - 1.0
        if excess > 0.0:  # in place: get_state copies P, so the history holds its own
            P = self.modes[KINEMATIC].P
            P[VY, VY] += excess * self._q_lateral[0] * dt
            P[PSI_DOT, PSI_DOT] += excess * self._q_lateral[1] * dt

    def add_input_noise(self, u: np.ndarray, u_alt: np.ndarray, dt: float) -> None:
        for m in self.modes:  # the kinematic mode's model has no input: nothing there
            m.add_input_noise(u, u_alt, dt)
        self._combine()

    def update_sensor(self, kind: str, z: tuple[float, ...], u: Sequence[float]) -> Update:
        """Each mode fuses the sample with its own model; the mode probabilities are the
        camera's to decide (its innovations are the ones both modes predict alike)."""
        updates = [m.update_sensor(kind, z, u) for m in self.modes]
        if any(up.status is UpdateStatus.DIVERGED for up in updates):
            return Update(UpdateStatus.DIVERGED, math.nan)
        self._combine()
        return updates[int(np.argmax(self.mu))]

    def forget(self, kind: str) -> None:
        for m in self.modes:
            m.forget(kind)

    def scale_camera_noise(self, scale: Sequence[float]) -> None:
        for m in self.modes:
            m.scale_camera_noise(scale)
        self.R = self.modes[DYNAMIC].R

    def disturbance(self) -> Disturbance:
        return self.modes[DYNAMIC].disturbance_of(self.x)

    def update_pose(self, z: np.ndarray) -> Update:
        zz = np.asarray(z, float)
        if not np.all(np.isfinite(zz)):
            return NONFINITE
        # one gate for the car: the frame is an outlier when even the best mode cannot explain it
        fused = []
        for m in self.modes:
            e, H = m.camera_measurement(m.x, zz)
            S = H.dot(m.P).dot(H.T) + self.R
            fused.append((e, H, S))
        nis = [float(e.dot(np.linalg.solve(S, e))) for e, _, S in fused]
        best = int(np.argmin(nis))
        if not all(math.isfinite(v) for v in nis):
            worst = math.inf if math.inf in nis else math.nan
            _, _, nis_out, status = overflowed(self.x, self.P, fused[0][0], worst,
                                               self.camera_gate)
            return Update(status, nis_out)
        if self._adapt_tau > 0.0:  # gated frames count too: a slide is a run of them
            mean_nis, since = self._adapt
            a = min(1.0, since / self._adapt_tau)
            self._adapt = (mean_nis + a * (min(nis[KINEMATIC], self._nis_cap) - mean_nis), 0.0)
        gate = self.camera_gate  # the track is looked at only for a frame beyond the gate
        continues = 0.0 < gate.chi2 < nis[best] and self._continues(zz)
        if not gate.admits(nis[best], continues):
            e, _, S = fused[best]
            if not self.camera_gate.is_step(e, S):
                return Update(self.camera_gate.refused(), nis[best], e)
            for m, (e_m, H_m, _) in zip(self.modes, fused):  # each mode to the new level
                m.x = shift_pose(m.x, e_m, H_m)
            self._combine()
            return Update(UpdateStatus.STEPPED, nis[best], e)
        frames, since = self._track
        self._track = (((zz, since), *frames[:1]), 0.0)
        log_l = np.empty(2)
        for j, (m, (e, H, S)) in enumerate(zip(self.modes, fused)):
            m.x, m.P, _, status = kalman_update(m.x, m.P, e, self.R, H)
            if status is UpdateStatus.DIVERGED:
                return Update(status, math.nan)
            log_l[j] = -0.5 * nis[j] - 0.5 * math.log(np.linalg.det(S)) - _LOG_NORM
        c = self.PI.T.dot(self.mu)  # predicted mode probabilities c_j
        w = np.log(np.maximum(c, 1e-300)) + log_l
        w = np.exp(w - w.max())
        self.mu = np.maximum(w / w.sum(), MIN_PROBABILITY)
        self.mu /= self.mu.sum()
        self._combine()
        self._mix()
        # the NIS reported (and averaged for divergence checks) is the blend's own
        if self.camera_gate.forced:  # the pipeline judges it by the NIS the gate saw
            return Update(UpdateStatus.FORCED, nis[best], fused[best][0])
        e, H = self.modes[DYNAMIC].camera_measurement(self.x, zz)
        S = H.dot(self.P).dot(H.T) + self.R
        return Update(UpdateStatus.ACCEPTED, float(e.dot(np.linalg.solve(S, e))), e)

    def _continues(self, z: np.ndarray) -> bool:
        """Whether z continues the last two admitted frames as a car can move (the module
        docstring): the three evenly spaced, their second difference within
        gate_continue_accel_mps2 and gate_continue_yaw_accel_rad_s2, plus the camera's noise."""
        frames, since = self._track
        accel, yaw_accel = self._continue
        if len(frames) < 2 or not (accel > 0.0 and yaw_accel > 0.0):
            return False
        (z1, dt1), (z2, _) = frames
        if not (0.0 < since <= CONTINUE_MAX_GAP_S and 0.0 < dt1
                and 0.67 * dt1 <= since <= 1.5 * dt1):
            return False
        d2 = (z - z1) / since - (z1 - z2) / dt1
        d2[2] = wrap(z[2] - z1[2]) / since - wrap(z1[2] - z2[2]) / dt1
        h = 0.5 * (since + dt1)
        noise = 3.0 * np.sqrt(np.diag(self.R)) * math.sqrt(6.0) / (since * h)
        return bool(math.hypot(d2[0], d2[1]) / h <= accel + noise[0]
                    and abs(d2[2]) / h <= yaw_accel + noise[2])

    def _mix(self) -> None:
        """Each mode starts the next cycle from its mixed prior (x0_j, P0_j)."""
        mu, PI = self.mu, self.PI
        c = PI.T.dot(mu)
        xs = [m.x for m in self.modes]  # read only: each mode is given new arrays below
        Ps = [m.P for m in self.modes]
        for j, mj in enumerate(self.modes):
            wts = PI[:, j] * mu / c[j]
            x0 = _mean(xs, wts)
            P0 = np.zeros((self.nx, self.nx))
            for w, x, P in zip(wts, xs, Ps):
                d = _diff(x, x0)
                P0 += w * (P + np.outer(d, d))
            mj.x, mj.P = x0, P0

    def _combine(self) -> None:
        xs = [m.x for m in self.modes]
        self.x = _mean(xs, self.mu)
        P = np.zeros((self.nx, self.nx))
        for w, m in zip(self.mu, self.modes):
            d = _diff(m.x, self.x)
            P += w * (m.P + np.outer(d, d))
        self.P = P

    # -- outputs and state ---------------------------------------------------------------------
    @property
    def dynamic_probability(self) -> float:
        return float(self.mu[DYNAMIC])

    def estimate(self, u: np.ndarray, update: Update) -> Estimate:
        dyn = self.modes[DYNAMIC].estimate(u, update)  # its slip ratios, with the blended state
        x6 = self.x[:NX].copy()
        bias = (float(self.x[BGZ]), float(self.x[BAX]), float(self.x[BAY])) \
            if self.imu_enabled else None
        P6 = self.P[:NX, :NX].copy()
        tyres, finite = checked_tyre_forces(self.model, x6, P6, u)
        return Estimate(x=x6, P=P6, tyres=tyres, status=update.status, nis=update.nis,
                        innovation=update.innovation, slip_ratio_rear=dyn.slip_ratio_rear,
                        slip_ratio_rear_wheel=dyn.slip_ratio_rear_wheel, imu_bias=bias,
                        model_probability=self.dynamic_probability, finite=finite)

    def get_state(self) -> FilterState:
        modes = tuple(m.get_state() for m in self.modes)
        return FilterState(self.x.copy(), self.P.copy(), self._initialized,
                           (self.camera_gate.state(), self.mu.copy(), modes, self._adapt,
                            self._track))

    def set_state(self, state: FilterState) -> None:
        self.x, self.P, self._initialized = state.x.copy(), state.P.copy(), state.initialized
        if len(state.memory) == 5:
            gate, mu, modes, self._adapt, self._track = state.memory
            self.camera_gate.restore(gate)
            self.mu = mu.copy()
            for m, s in zip(self.modes, modes):
                m.set_state(s)
        else:  # a bare state (parameters changed): both modes start from it
            for m in self.modes:
                m.set_state(FilterState(state.x, state.P, state.initialized))

    def healthy(self) -> bool:
        return positive_definite(self.x, self.P) and all(m.healthy() for m in self.modes)


def _diff(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    d = x - ref
    d[PSI] = wrap(float(d[PSI]))
    return d


def _mean(xs: list[np.ndarray], w: np.ndarray) -> np.ndarray:
    """Weighted mean of states, the yaw averaged as offsets from the first (no wrap jump)."""
    ref = xs[0]
    return sum(wi * _diff(x, ref) for wi, x in zip(w, xs)) + ref
