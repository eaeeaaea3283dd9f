"""The interface every filter offers the pipeline, and the one Kalman measurement update that the
filters share.

The update is the thesis' eqs. 2.1-2.5 (Riccati form, Joseph covariance update):
    S = H P H^T + R                                         (2.1, the printed text omits + R)
    K = P H^T S^-1                                          (2.2)
    x+ = x + K e                                            (2.3, 2.4)
    P+ = (I - K H) P (I - K H)^T + K R K^T                  (2.5 in Joseph form)
H is either a dense matrix or a selection of state rows (the camera measures Px, Py, psi
directly): then H P H^T is a slice of P and no H products are formed. A 3-row S is inverted by
cofactors: in floats, np.linalg.inv costs more than the rest of the update at that size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from orca_estimator.core import jit
from orca_estimator.core.estimate import Estimate, UpdateStatus
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.stability import STEP_SLACK, substep_count  # noqa: F401 (for the filters)

if jit.NUMBA:
    from orca_estimator.filters import compiled

CAMERA, IMU, WHEEL = "camera", "imu", "wheel"
CAMERA_ROWS = slice(0, 5, 2)  # Px, Py, psi: the camera's rows of the single-track state
POSE_STATES = (0, 2, 4)  # the same, as indices
STEP_MAX_M = 0.1  # the largest step of the camera's level taken as one (a marker re-fit: cm)
STEP_MAX_RAD = 0.2
STEP_FIRST_NIS = 4.0  # x chi2: the NIS at which a run of refused frames starts, for a step
STEP_BEFORE = 0.5  # x chi2: the NIS of the frame admitted before it, at most
STEP_AGREEMENT = 0.5  # x chi2: the NIS of the two refused innovations' difference, at most (it is
# two frames' noise, 2R, measured in S >= R: about the 99 % point of its chi-square)
_NO_INNOVATION = np.zeros(3)
_NO_INNOVATION.flags.writeable = False


class Update(NamedTuple):
    """What one measurement update did (a NamedTuple: made once per measurement, cheaply)."""

    status: UpdateStatus
    nis: float = math.nan  # normalised innovation squared (nan: no update was formed)
    innovation: np.ndarray = _NO_INNOVATION  # camera [dx, dy, dyaw]; else zeros (read-only)


class Disturbance(NamedTuple):
    """The model's acceleration error that a filter carries as states, and how fast it decays
    (its correlation times): the horizon carries it forward."""

    x: float = 0.0  # [m/s^2]
    y: float = 0.0  # [m/s^2]
    yaw: float = 0.0  # [rad/s^2]
    tau_xy_s: float = math.inf
    tau_yaw_s: float = math.inf


NO_DISTURBANCE = Disturbance()
PREDICTED = Update(UpdateStatus.PREDICTED)
INITIALISED = Update(UpdateStatus.INITIALISED)
NONFINITE = Update(UpdateStatus.REJECTED_NONFINITE)


Rates = tuple[float, float, float]  # car-frame vx [m/s], vy [m/s], yaw rate [rad/s]


class FilterState(NamedTuple):
    """Everything a filter needs to continue from a point in time (the pipeline's history; one
    per measurement, so a NamedTuple: immutable, and quick to build)."""

    x: np.ndarray
    P: np.ndarray
    initialized: bool
    memory: tuple = ()  # filter-specific: gate counters, smoothed sensor values


class Gate:
    """Mahalanobis gate on the NIS (chi2 <= 0: off). An outlier is refused; a run of more than
    `max_consecutive` means the filter, not the sensor, is off (after a long dropout, say): then
    the next measurement is fused anyway, as FORCED (admitted()), which the pipeline turns into
    a restart where it is far beyond the gate.

    steps (the camera's gate): a motion-capture system that re-fits its marker model moves the
    pose by a centimetre between two frames and keeps it there. Fusing that as motion turns it
    into a burst of velocity; refusing it until the forced update does the same, later. So when
    the second refused frame of a run sits where the first did, to within two frames' noise
    (the level jumped, the motion did not), the run began far beyond the gate, and the frame
    before it was well inside (a filter that is off drifts across the gate, or comes from a
    forced update), the caller moves the pose to the measurement and keeps the velocities
    (is_step). Once per run, which keeps counting, so a filter that is really off still reaches
    the forced update; and only up to STEP_MAX_M and STEP_MAX_RAD, beyond which the tracker has
    taken another object or the car was carried, and the filter rather restarts.

    A run that would be a step but for its yaw, beyond STEP_MAX_RAD with the position within
    STEP_MAX_M, is a fault of the tracker's fit (its yaw flipped, for a while: no car turns
    0.2 rad in a frame and keeps its path): it is refused up to fault_max_consecutive frames
    (fault), waited out on the model rather than restarted from after max_consecutive."""

    __slots__ = ("admitted_nis", "chi2", "fault", "fault_max_consecutive", "first_nis",
                 "forced", "in_a_row", "last_e", "max_consecutive", "nis_before", "stepped",
                 "steps")

    def __init__(self, chi2: float, max_consecutive: int, steps: bool = False,
                 fault_max_consecutive: int = 0) -> None:
        self.chi2, self.max_consecutive, self.in_a_row = chi2, max_consecutive, 0
        self.steps = steps
        self.fault_max_consecutive = fault_max_consecutive
        self.last_e: np.ndarray | None = None  # the refused innovation before this one
        self.stepped = False
        self.fault = False  # this run is the tracker's fault: refused up to fault_max_consecutive
        self.forced = False  # the last admitted was forced in (after a full run of refusals)
        self.admitted_nis = math.inf  # of the last frame admitted
        self.first_nis = self.nis_before = math.inf  # of the run's first, and of the one before

    def admits(self, nis: float, continues: bool = False) -> bool:
        forced = False
        if self.chi2 > 0.0 and nis > self.chi2 and not (continues and self.in_a_row == 0):
            self.in_a_row += 1
            if self.in_a_row == 1:
                self.first_nis, self.nis_before = nis, self.admitted_nis
            if self.in_a_row <= (self.fault_max_consecutive if self.fault
                                 else self.max_consecutive):
                return False
            forced = True
        self.clear()
        self.admitted_nis, self.forced = nis, forced
        return True

    def admitted(self) -> UpdateStatus:
        """The status of the measurement admits() just let in: ACCEPTED, or FORCED."""
        return UpdateStatus.FORCED if self.forced else UpdateStatus.ACCEPTED

    def refused(self) -> UpdateStatus:
        """The status of a measurement refused and not a step: FAULT on the frame that shows
        the tracker's fault (the run's second), else GATED."""
        return UpdateStatus.FAULT if self.fault and self.in_a_row == 2 else UpdateStatus.GATED

    def is_step(self, e: np.ndarray, S: np.ndarray) -> bool:
        """After admits() refused innovation e (covariance S): whether it is a step of the
        measurement's level (the class docstring)."""
        if not self.steps:
            return False
        prev, self.last_e = self.last_e, np.array(e, float)
        if prev is None or self.stepped or self.in_a_row != 2 or prev.shape != self.last_e.shape:
            return False
        if math.hypot(e[0], e[1]) > STEP_MAX_M:
            return False  # metres: another object, or the car carried; the filter restarts
        if not (self.first_nis >= STEP_FIRST_NIS * self.chi2
                and self.nis_before <= STEP_BEFORE * self.chi2):
            return False
        d = self.last_e - prev
        try:
            nis_d = float(d.dot(np.linalg.solve(S, d)))
        except np.linalg.LinAlgError:
            return False
        if not nis_d <= STEP_AGREEMENT * self.chi2:
            return False
        if abs(e[2]) > STEP_MAX_RAD:
            self.fault = self.fault_max_consecutive > self.max_consecutive
            return False
        self.stepped, self.last_e = True, None
        return True

    def clear(self, in_a_row: int = 0) -> None:
        self.in_a_row, self.last_e, self.stepped, self.fault = in_a_row, None, False, False

    def state(self) -> tuple:
        return (self.in_a_row, None if self.last_e is None else self.last_e.copy(), self.stepped,
                self.admitted_nis, self.first_nis, self.nis_before, self.fault)

    def restore(self, state) -> None:
        """From state() (or a bare count, as older states hold)."""
        if isinstance(state, tuple):
            (self.in_a_row, last_e, self.stepped, self.admitted_nis, self.first_nis,
             self.nis_before, self.fault) = state
            self.last_e = None if last_e is None else last_e.copy()
        else:
            self.clear(int(state))


def shift_pose(x: np.ndarray, e: np.ndarray, H: np.ndarray | slice) -> np.ndarray:
    """x with its pose (Px, Py, psi) moved so that the camera would measure e more: the
    velocities, and the marker's ringing states, as they were."""
    x = x.copy()
    if isinstance(H, slice):
        x[H] += e
    else:
        x[list(POSE_STATES)] += np.linalg.solve(H[:, list(POSE_STATES)], e)
    return x


def inv_sym3_and_nis(S: np.ndarray, e0: float, e1: float, e2: float) -> tuple[np.ndarray, float]:
    """Inverse of a symmetric positive-definite 3x3 (upper triangle read) by cofactors, and
    e^T S^-1 e."""
    (a, b, c), (_, d, e), (_, _, f) = S.tolist()
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * B + c * C
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    if not det > 0.0 or not math.isfinite(det):
        raise np.linalg.LinAlgError(f"innovation covariance not positive definite (det {det})")
    i = 1.0 / det
    A, B, C, D, E, F = A * i, B * i, C * i, D * i, E * i, F * i
    nis = A * e0 * e0 + D * e1 * e1 + F * e2 * e2 + 2.0 * (B * e0 * e1 + C * e0 * e2 + E * e1 * e2)
    return np.array(((A, B, C), (B, D, E), (C, E, F))), nis


def kalman_update(x: np.ndarray, P: np.ndarray, e: np.ndarray, R: np.ndarray,
                  H: np.ndarray | slice, gate: Gate | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, float, UpdateStatus]:
    """Fuse innovation e = z - h(x) with measurement covariance R (eqs. 2.1-2.5).

    H: the measurement Jacobian, or a slice of state rows (then R must be diagonal).
    Returns (x+, P+, NIS, status): ACCEPTED; GATED (x, P unchanged); DIVERGED (S not positive
    definite, or the NIS not finite from a state that is not: the caller must reset). A NIS
    that overflows from a finite state is the measurement's (overflowed())."""
    rows = H if isinstance(H, slice) else None
    if jit.COMPILED and rows == CAMERA_ROWS:
        return _camera_update_compiled(x, P, e, R, gate)
    if jit.COMPILED and rows is None and len(e) in (1, 3):
        return _dense_update_compiled(x, P, e, R, H, gate)
    if rows is not None:
        PHt = P[:, rows]
        S = PHt[rows] + R
    else:
        PHt = P.dot(H.T)
        S = H.dot(PHt) + R
        S = 0.5 * (S + S.T)
    try:
        if len(e) == 3:
            Sinv, nis = inv_sym3_and_nis(S, *e.tolist())
        else:
            Sinv = np.linalg.inv(S)
            nis = float(e.dot(Sinv).dot(e))
    except np.linalg.LinAlgError:
        return x, P, math.nan, UpdateStatus.DIVERGED
    if not math.isfinite(nis):
        return overflowed(x, P, e, nis, gate)
    if gate is not None and not gate.admits(nis):
        return _refused(x, P, e, R, H, nis, gate, S)
    K = PHt.dot(Sinv)
    x = x + K.dot(e)
    if rows is not None:
        # Joseph form with H a row selection and R diagonal: AP = P - K H P,
        # AP A^T = AP - (AP H^T) K^T, so P+ = AP + (K R - AP H^T) K^T.
        AP = P - K.dot(PHt.T)
        M = K * R.diagonal()
        M -= AP[:, rows]
        AP += M.dot(K.T)
        AP += AP.T.copy()  # remove rounding asymmetry
        AP *= 0.5
        return x, AP, nis, _admitted(gate)
    A = np.eye(len(x)) - K.dot(H)
    P = A.dot(P).dot(A.T) + K.dot(R).dot(K.T)
    return x, 0.5 * (P + P.T), nis, _admitted(gate)


def _camera_update_compiled(x: np.ndarray, P: np.ndarray, e: np.ndarray, R: np.ndarray,
                            gate: Gate | None) -> tuple[np.ndarray, np.ndarray, float,
                                                        UpdateStatus]:
    """kalman_update for the camera's rows, by filters/compiled.py's kernels."""
    x1, P1 = np.empty_like(x), np.empty_like(P)
    nis = compiled.camera_fuse(x, P, e, R.diagonal().copy(), x1, P1)
    return camera_gated(x, P, e, R, gate, nis, x1, P1)


def camera_gated(x: np.ndarray, P: np.ndarray, e: np.ndarray, R: np.ndarray, gate: Gate | None,
                 nis: float, x1: np.ndarray, P1: np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray, float, UpdateStatus]:
    """kalman_update for the camera's rows, from the compiled update (x1, P1) of innovation e
    at (x, P): what the NIS and the gate make of it."""
    if not math.isfinite(nis):
        return overflowed(x, P, e, nis, gate)
    if gate is not None and not gate.admits(nis):
        return _refused(x, P, e, R, CAMERA_ROWS, nis, gate)
    return x1, P1, nis, _admitted(gate)


def _dense_update_compiled(x: np.ndarray, P: np.ndarray, e: np.ndarray, R: np.ndarray,
                           H: np.ndarray, gate: Gate | None) -> tuple[np.ndarray, np.ndarray,
                                                                      float, UpdateStatus]:
    """kalman_update with a dense H of one or three rows, by filters/compiled.py's kernels
    (contiguous float arrays: one compiled signature)."""
    c = np.ascontiguousarray
    x, P, e, R, H = c(x, float), c(P, float), c(e, float), c(R, float), c(H, float)
    x1, P1 = np.empty_like(x), np.empty_like(P)
    nis = compiled.dense_fuse(x, P, H, e, R, x1, P1)
    return dense_gated(x, P, e, R, H, gate, nis, x1, P1)


def dense_gated(x: np.ndarray, P: np.ndarray, e: np.ndarray, R: np.ndarray, H: np.ndarray,
                gate: Gate | None, nis: float, x1: np.ndarray, P1: np.ndarray,
                ) -> tuple[np.ndarray, np.ndarray, float, UpdateStatus]:
    """kalman_update with a dense H, from the compiled update (x1, P1) of innovation e at
    (x, P): what the NIS and the gate make of it."""
    nis = float(nis)
    if not math.isfinite(nis):
        return overflowed(x, P, e, nis, gate)
    if gate is not None and not gate.admits(nis):
        return _refused(x, P, e, R, H, nis, gate)
    return x1, P1, nis, _admitted(gate)


def overflowed(x: np.ndarray, P: np.ndarray, e: np.ndarray, nis: float, gate: Gate | None,
               ) -> tuple[np.ndarray, np.ndarray, float, UpdateStatus]:
    """kalman_update's answer to a NIS that is not finite. From a finite state, with the NIS
    +inf or the innovation's square beyond float range, it is the measurement's: a value so far
    off that its innovation overflowed. That is refused as beyond any gate (GATED, outside the
    gate's run: no forced update can take it) or, with no gate, REJECTED_NONFINITE; never a
    divergence, which would reset the filter for one bad value. Otherwise (a state that is not
    finite, an S not positive definite): DIVERGED."""
    with np.errstate(over="ignore", invalid="ignore"):
        measurement = nis == math.inf or not np.all(np.isfinite(np.square(e)))
    if not measurement or not math.isfinite(finite_sum(x, P)):
        return x, P, math.nan, UpdateStatus.DIVERGED
    if gate is None or gate.chi2 <= 0.0:
        return x, P, math.inf, UpdateStatus.REJECTED_NONFINITE
    return x, P, math.inf, UpdateStatus.GATED


def _admitted(gate: Gate | None) -> UpdateStatus:
    return UpdateStatus.ACCEPTED if gate is None else gate.admitted()


def _refused(x, P, e, R, H, nis: float, gate: Gate, S: np.ndarray | None = None):
    """A measurement the gate refused: GATED, or STEPPED with the pose moved to it (S, the
    innovation covariance, is formed here only for a gate that steps)."""
    if gate.steps and len(e) == 3:
        if S is None:
            S = P[H, H] + R if isinstance(H, slice) else H.dot(P).dot(H.T) + R
        if gate.is_step(e, S):
            return shift_pose(x, e, H), P, nis, UpdateStatus.STEPPED
    return x, P, nis, gate.refused()


def kernels_take(x: np.ndarray, P: np.ndarray) -> bool:
    """Whether the compiled kernels run for a state and covariance: float vector and matrix."""
    return jit.COMPILED and x.ndim == 1 and P.ndim == 2 and x.dtype == P.dtype == np.float64


def finite_sum(x: np.ndarray, P: np.ndarray) -> float:
    """sum(x) + sum(P): NaN or Inf where any entry is."""
    if kernels_take(x, P):
        return compiled.finite_sum(x, P)
    return float(x.sum()) + float(P.sum())


def positive_definite(x: np.ndarray, P: np.ndarray) -> bool:
    """Finite state, and a covariance that is finite, symmetric and positive definite."""
    if kernels_take(x, P):
        return compiled.positive_definite(x, P)  # numpy's cholesky sets up an errstate
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        return False
    try:
        np.linalg.cholesky(0.5 * (P + P.T))
    except np.linalg.LinAlgError:
        return False
    return True


@runtime_checkable
class Filter(Protocol):
    """What pipeline.CarEstimator asks of a filter, and all it asks.

    State x and covariance P are the filter's own (their layout is its business); estimate()
    turns them into the car-frame Estimate every filter reports."""

    name: str
    model: SingleTrackModel
    sensors: frozenset[str]  # measurement kinds besides the camera that it fuses (IMU, WHEEL)

    @property
    def initialized(self) -> bool: ...

    def reset(self) -> None:
        """Forget the state: the next camera pose initialises."""

    def initialize(self, z: np.ndarray, rates: Rates | None = None) -> None:
        """Start at the camera pose z = [Px, Py, psi], at rest or at the car-frame rates (a
        restart's two-point prior, camera.two_point_rates), with the broad prior either way."""

    def predict(self, u: np.ndarray, dt: float) -> None:
        """Time update over dt [s] with the input u = [D, delta] held."""

    def predict_segments(self, segments) -> None:
        """predict() over each (u, dt) of a sequence in turn (the input's pieces between two
        measurements)."""

    def advance_pose(self, segments, z: np.ndarray) -> Update:
        """predict_segments(segments), then update_pose(z): a camera frame's filter work."""

    def add_input_noise(self, u: np.ndarray, u_alt: np.ndarray, dt: float) -> None:
        """The input over the dt just predicted was u or, as likely, u_alt (a change of command
        whose time is not known exactly): grow P by what that does to the state."""

    def update_pose(self, z: np.ndarray) -> Update:
        """Fuse a camera pose z = [Px, Py, psi]."""

    def update_sensor(self, kind: str, z: tuple[float, ...], u: Sequence[float]) -> Update:
        """Fuse one sample of an on-car sensor (a kind in `sensors`), with the input acting
        (D, delta: a tuple or an array)."""

    def advance_sensor(self, segments, kind: str, z: tuple[float, ...], u: Sequence[float],
                       ) -> Update:
        """predict_segments(segments), then update_sensor(kind, z, u): a sample's filter
        work."""

    def forget(self, kind: str) -> None:
        """The sensor `kind` went quiet: drop what was derived from it."""

    def estimate(self, u: np.ndarray, update: Update) -> Estimate:
        """The current state as an Estimate, with the tyre forces at input u."""

    def get_state(self) -> FilterState: ...

    def set_state(self, state: FilterState) -> None: ...

    def healthy(self) -> bool:
        """Finite state and a positive-definite covariance."""

    def disturbance(self) -> Disturbance:
        """The model's current acceleration error (NO_DISTURBANCE where it has no such
        states)."""

    def scale_camera_noise(self, scale: Sequence[float]) -> None:
        """R = the params file's R times scale, per axis x, y, yaw (filters/adaptive_r.py)."""


class CameraFilter:
    """What a filter that fuses the camera alone has in common: no sensors, no disturbance, the
    start-up and step of step(). FusionEKF overrides the sensor parts."""

    name = "camera_filter"
    sensors: frozenset[str] = frozenset()
    _initialized = False

    @property
    def initialized(self) -> bool:
        return self._initialized

    def update_sensor(self, kind: str, z: tuple[float, ...], u: Sequence[float]) -> Update:
        raise ValueError(f"{self.name} fuses no {kind} measurements")

    def predict_segments(self, segments) -> None:
        """predict() over each (u, dt) in turn."""
        for u, dt in segments:
            self.predict(np.asarray(u, float), dt)

    def advance_pose(self, segments, z: np.ndarray) -> Update:
        """predict_segments(segments), then update_pose(z)."""
        self.predict_segments(segments)
        return self.update_pose(z)

    def advance_sensor(self, segments, kind: str, z: tuple[float, ...], u: Sequence[float],
                       ) -> Update:
        """predict_segments(segments), then update_sensor(kind, z, u)."""
        self.predict_segments(segments)
        return self.update_sensor(kind, z, u)

    def add_input_noise(self, u: np.ndarray, u_alt: np.ndarray, dt: float) -> None:
        """No input model (a kinematic filter): the input's uncertainty adds nothing."""

    def forget(self, kind: str) -> None:
        """Nothing is derived from other sensors here."""

    def disturbance(self) -> Disturbance:
        return NO_DISTURBANCE

    def scale_camera_noise(self, scale: Sequence[float]) -> None:
        """R fixed: the baselines (Appendix A as the thesis has it, the kinematic CV EKF)."""

    def step(self, z: np.ndarray | None, u: np.ndarray, dt: float) -> Estimate:
        """Predict over dt with input u, then fuse z if given. z None means a dropped frame."""
        return step(self, z, u, dt)


def step(f: Filter, z: np.ndarray | None, u: np.ndarray, dt: float) -> Estimate:
    """One camera frame: initialise from the first usable pose, else predict over dt with u and
    fuse z (None: a dropped frame, prediction only)."""
    if not f.initialized:
        if z is None or not np.all(np.isfinite(z)):
            return f.estimate(u, PREDICTED if z is None else NONFINITE)
        f.initialize(z)
        return f.estimate(u, INITIALISED)
    f.predict(u, dt)
    return f.estimate(u, PREDICTED if z is None else f.update_pose(z))


def substep_counts(dt: np.ndarray, ts: float, substeps: int) -> np.ndarray:
    """substep_count for every element of dt at once (the identification's batch model)."""
    return substeps * np.maximum(1, np.ceil(dt / ts - STEP_SLACK)).astype(int)
