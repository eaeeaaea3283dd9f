"""Fit the filter model's parameters to a recorded run (the `orca_identify` tool).

Method: multi-step prediction error over short windows (thesis eq. 4.2 model, Euler at the
frame period). Each window starts from the EKF's estimate at its first frame and runs the model
open loop with the recorded commands for `window_s` seconds; the residuals are the predicted
minus measured camera poses, scaled by their noise. scipy's least_squares (trust region, bounds)
fits front and rear cornering stiffness and saturation forces and CM0, C0, C1 (optionally the
inertia and the friction-ellipse limit); the EKF is re-run with the new values and the fit
repeated. One window in HELD_BACK_EVERY is held back and scored only. Uncertainties: the
Gauss-Newton covariance s^2 (J^T J)^-1 at the solution.

A parameter the run cannot identify (the tyres never saturate, speed and throttle move together
so the motor terms trade off, ...) is not fitted: it keeps its prior and the report says which
and why.

Several runs (bags) fit as one: each is estimated by its own EKF, its windows stay inside it,
and every fifth window of each is held back. The sensor calibrations are made per run and
combined (inverse-variance weighted where they have a std).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import least_squares

from msg_adapters import cdr, serialized
from orca_estimator.bag import BagReader
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import (
    EstimatorParams,
    field_specs,
    from_flat,
    to_flat,
)
from orca_estimator.core.stability import stable_substeps
from orca_estimator.core.tyres import lateral_force_many
from orca_estimator.filters.camera import cog_pose
from orca_estimator.filters.kalman import substep_counts
from orca_estimator.offline.camera_noise import fit_wobble
from orca_estimator.offline.replay import check_topics, topic_prefix
from orca_estimator.offline.sensor_calibration import Calibration, calibrate
from orca_estimator.pipeline import CarEstimator, PipelineConfig

# name -> params key. Bounds come from the prior (any car): a factor BOUND_FACTOR either way,
# and for a term whose prior is zero, [0, ZERO_PRIOR_SCALE x the motor gain CM0].
PARAMETERS = {
    "Cf": "tyres.cornering_stiffness_front_n_per_rad",
    "Cr": "tyres.cornering_stiffness_rear_n_per_rad",
    "Ff_max": "tyres.saturation_force_front_n",
    "Fr_max": "tyres.saturation_force_rear_n",
    "CM0": "motor.cm0_n",
    "C0": "motor.c0_n",
    "C1": "motor.c1_n_s_per_m",
    "Iz": "vehicle.inertia_z_kg_m2",
    "Fx_max": "motor.frx_max_n",
    "delta0": "limits.steering_offset_rad",
}
OFFSETS = {"delta0"}  # additive: bounds and certainty on the steering's scale, not the prior's
OFFSET_BOUND_SHARE = 0.2  # of limits.steering_max_rad, either way
BOUND_FACTOR = 10.0
ZERO_PRIOR_SCALE = 0.5
AT_BOUND = 1e-3  # relative distance to a bound at which a value is "at its bound"
ROBUST_SCALE = 3.0  # soft-L1 loss: residuals beyond ~3 noise scales count linearly (outliers)
DELAYS_S = tuple(0.02 * k for k in range(11))  # actuation delays tried: 0 to 0.2 s
STEERING_LAGS_S = tuple(0.02 * k for k in range(6))  # steering time constants tried: 0 to 0.1 s
THROTTLE_LAGS_S = tuple(0.02 * k for k in range(7))  # throttle time constants tried: 0 to 0.12 s
POS_SIGMA_M = 1e-3  # residual scales: about the model's 10-frame prediction error
YAW_SIGMA_RAD = 0.01
MIN_RUN_S = 2.0  # shortest run worth fitting
MIN_FRAMES = 50  # and at least this many camera frames, whatever the rate
MOVING_SPEED_MPS = 0.3  # frames slower than this say nothing about the slip angles
COAST_DUTY = 0.02  # at or below: braking or coasting, where the driveline resistance shows
MIN_EXCITATION_SHARE = 0.02  # of the moving frames, for a parameter to be identifiable
MAX_RELATIVE_STD = 0.3  # a fitted value less certain than this is not reported
HELD_BACK_EVERY = 5  # one window in this many is held back and only scored
# bounds of each window's fitted initial correction (vx [m/s], vy [m/s], yaw rate [rad/s])
INITIAL_CORRECTION_MAX = (1.0, 0.5, 5.0)
BLOWN_UP = 1e6  # residual of a window whose prediction is not finite
MAX_EVALUATIONS = 100  # of the residuals, per least-squares pass


class IdentificationError(RuntimeError):
    pass


@dataclass
class Run:
    t: np.ndarray  # frame stamps [s]
    z: np.ndarray  # [K, 3] measured x, y, yaw (unwrapped)
    u: np.ndarray  # [K, 2] input over [t_k, t_{k+1})
    x_est: np.ndarray  # [K, 6] EKF estimate at each frame (updated per pass)
    last: np.ndarray | None = None  # [K] index of the last frame of each frame's recording


@dataclass(frozen=True)
class Recording:
    """One bag's camera frames (the CoG poses, yaw unwrapped) and commands."""

    bag: Path
    t: np.ndarray
    z: np.ndarray
    cmds: np.ndarray


def load_recordings(bags: list[Path], pose_topic: str, command_topic: str,
                    params: EstimatorParams) -> list[Recording]:
    out = []
    for bag in bags:
        t, z, cmds = load_run(bag, pose_topic, command_topic)
        z = np.array([cog_pose(zz, params.marker) for zz in z])  # the model's poses: the CoG's
        z[:, 2] = np.unwrap(z[:, 2])
        out.append(Recording(Path(bag), t, z, cmds))
    return out


def estimate_all(recs: list[Recording], params: EstimatorParams, config: PipelineConfig,
                 ) -> tuple[np.ndarray, np.ndarray]:
    """estimate_states of each recording, one EKF each, end to end."""
    parts = [estimate_states(r.t, r.z, r.cmds, params, config) for r in recs]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def make_run(recs: list[Recording], params: EstimatorParams, config: PipelineConfig) -> Run:
    x_est, u = estimate_all(recs, params, config)
    ends = np.cumsum([len(r.t) for r in recs])
    last = np.concatenate([np.full(len(r.t), e - 1) for r, e in zip(recs, ends)])
    return Run(np.concatenate([r.t for r in recs]), np.concatenate([r.z for r in recs]), u,
               x_est, last)


def load_run(bag: str | Path, pose_topic: str, command_topic: str) -> tuple[np.ndarray, ...]:
    """Camera frames (stamps, poses) and commands (t, D, delta) of a bag, decoded as the node
    decodes them (msg_adapters.serialized)."""
    reader = BagReader(bag)
    check_topics(reader.topics(), pose_topic, command_topic)
    t, z, cmds = [], [], []
    for m in reader.messages({pose_topic, command_topic}):
        try:
            if m.topic == pose_topic:
                stamp, pose = serialized.pose(m.data, m.log_time_ns * 1e-9)
                t.append(stamp)
                z.append(pose)
            else:
                cmds.append(serialized.command(m.data, m.log_time_ns * 1e-9))
        except cdr.CdrError:
            continue
    span = t[-1] - t[0] if t else 0.0
    if len(t) < MIN_FRAMES or span < MIN_RUN_S:
        raise IdentificationError(f"{bag}: {len(t)} camera frames over {span:.1f} s; need a "
                                  f"run of {MIN_RUN_S:g} s or more")
    return np.array(t), np.array(z), np.array(cmds).reshape(-1, 3)


def bounds_from_prior(prior: dict[str, float], names: list[str], steering_max_rad: float = 1.0,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Each parameter within BOUND_FACTOR of its prior (module constants): the car's scale,
    whatever the car. An offset (the steering trim): within OFFSET_BOUND_SHARE of the steering
    range either side of its prior. Never beyond the range the params file accepts, so that
    a fit that runs away is a value at its bound (not identified), not a file that fails to
    load."""
    lo, hi = [], []
    for n in names:
        v = prior[n]
        if n in OFFSETS:
            lo.append(v - OFFSET_BOUND_SHARE * steering_max_rad)
            hi.append(v + OFFSET_BOUND_SHARE * steering_max_rad)
        elif v > 0.0:
            lo.append(v / BOUND_FACTOR)
            hi.append(v * BOUND_FACTOR)
        else:
            lo.append(0.0)
            hi.append(ZERO_PRIOR_SCALE * prior["CM0"])
    specs = field_specs()
    valid = [specs[PARAMETERS[n]].metadata for n in names]
    return (np.array([max(a, m["min"]) for a, m in zip(lo, valid)]),
            np.array([min(b, m["max"]) for b, m in zip(hi, valid)]))


def estimate_states(t, z, cmds, params: EstimatorParams, config: PipelineConfig | None = None,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """EKF estimates at every frame and the input over each frame interval, as the node uses
    (its actuation delay and the actuators' lags included)."""
    car = CarEstimator(params, config or PipelineConfig())
    x = np.zeros((len(t), 6))
    u = np.zeros((len(t), 2))
    ci = 0
    for k in range(len(t)):
        # commands stamped before the frame act up to it (the EKF's predict into t_k) ...
        while ci < len(cmds) and cmds[ci][0] < t[k] - 1e-6:
            car.on_command(*cmds[ci])
            ci += 1
        res = car.on_pose(t[k], z[k])
        if res.estimate is not None:
            x[k] = res.estimate.x
        # ... and one stamped at the frame acts over [t_k, t_k+1): the open-loop windows' input
        while ci < len(cmds) and cmds[ci][0] <= t[k] + 1e-6:
            car.on_command(*cmds[ci])
            ci += 1
        u[k] = car.command_at(t[k])[0]
    return x, u


class BatchModel:
    """The filter's model (model.py) over many windows at once, as numpy arrays."""

    def __init__(self, params: EstimatorParams) -> None:
        v, ty, mo, f = params.vehicle, params.tyres, params.motor, params.filter
        self.m, self.lf, self.lr = v.mass_kg, v.lf_m, v.lr_m
        self.base = {"Cf": ty.cornering_stiffness_front_n_per_rad,
                     "Cr": ty.cornering_stiffness_rear_n_per_rad,
                     "Ff_max": ty.saturation_force_front_n, "Fr_max": ty.saturation_force_rear_n,
                     "CM0": mo.cm0_n, "C0": mo.c0_n, "C1": mo.c1_n_s_per_m,
                     "Iz": v.inertia_z_kg_m2, "Fx_max": mo.frx_max_n,
                     "delta0": params.limits.steering_offset_rad}
        self.steering_max = params.limits.steering_max_rad
        self.degradation = ty.rear_force_degradation
        self.fiala_law = ty.lateral_force_law == "fiala"
        self.ratio_max = ty.friction_ellipse_ratio_max
        self.c0_ramp = mo.c0_ramp_speed_mps
        self.cm1, self.deadzone = mo.cm1_n_s_per_m, mo.duty_deadzone
        self.drive_front = mo.drive_share_front
        self.vx_min = f.low_speed_vx_min_mps
        self.ts, self.substeps = f.ts_s, stable_substeps(params)  # the filter's integrator

    def forces(self, x, u, p):
        """model.py's forces at the commands u (the trim p["delta0"] added here)."""
        return self._forces(x, u[:, 0], u[:, 1] + p["delta0"], p)

    def _forces(self, x, duty, delta, p):
        """At the wheels' steering angle delta."""
        vx, vy, r = x[:, 1], x[:, 3], x[:, 5]
        s = np.maximum(np.abs(vx), self.vx_min)
        alpha_f = delta - np.arctan2(vy + self.lf * r, s)
        alpha_r = np.arctan2(self.lr * r - vy, s)
        ramp = _clip(vx / self.c0_ramp, 1.0)
        dz = self.deadzone
        d_eff = np.where(duty > dz, duty - dz, np.where(duty < -dz, duty + dz, 0.0))
        fx = _clip((p["CM0"] - self.cm1 * vx) * d_eff - p["C0"] * ramp - p["C1"] * vx,
                   p["Fx_max"])
        ffy = lateral_force_many(alpha_f, p["Cf"], p["Ff_max"], self.fiala_law)
        fry = lateral_force_many(alpha_r, p["Cr"], p["Fr_max"], self.fiala_law)
        if self.degradation:
            rho = np.minimum(np.abs(fx) / p["Fx_max"], self.ratio_max)
            fry = fry * np.sqrt(1.0 - rho * rho)
        k = self.drive_front
        return alpha_f, alpha_r, ffy, fry, (1.0 - k) * fx, k * fx

    def step(self, x, u, dt, p):
        """The filter's integrator over dt (per row): substep_count Euler steps, so a dropped
        frame's longer interval is cut as the filter cuts it."""
        n = substep_counts(dt, self.ts, self.substeps)
        h = (dt / n)[:, None]
        n_max = int(n.max())
        if n_max == int(n.min()):  # the usual case: no dropped frame among the rows
            for _ in range(n_max):
                x = x + h * self.derivatives(x, u, p)
            return x
        for j in range(n_max):
            active = (j < n)[:, None]
            x = np.where(active, x + h * self.derivatives(x, u, p), x)
        return x

    def derivatives(self, x, u, p):
        wheel = u[:, 1] + p["delta0"]
        _, _, ffy, fry, frx, ffx = self._forces(x, u[:, 0], wheel, p)
        vx, vy, psi, r = x[:, 1], x[:, 3], x[:, 4], x[:, 5]
        c, s = np.cos(psi), np.sin(psi)
        cd, sd = np.cos(wheel), np.sin(wheel)
        return np.stack([vx * c - vy * s, (frx + ffx * cd - ffy * sd) / self.m + vy * r,
                         vx * s + vy * c, (fry + ffx * sd + ffy * cd) / self.m - vx * r, r,
                         (self.lf * ffy * cd + self.lf * ffx * sd - self.lr * fry) / p["Iz"]],
                        axis=1)


def _clip(a: np.ndarray, limit: float) -> np.ndarray:
    """a within +-limit (np.clip's dispatch costs more than the two ufuncs at this size)."""
    return np.minimum(np.maximum(a, -limit), limit)


@dataclass
class Fit:
    names: list[str]
    values: dict[str, float]
    std: dict[str, float]
    prior: dict[str, float]
    not_identified: dict[str, str]
    rms_fit: float
    rms_held: float
    rms_held_prior: float
    windows: int
    delay_s: float  # the actuation delay chosen (the prior's when not fitted)
    delay_rms: dict[float, float]  # delay tried -> residual RMS with the prior parameters
    # (with fit_lag: at the best steering lag for that delay)
    kept_prior: bool  # the quality gate: the fit (its timing included) predicted held-back
    # data worse than the prior (the params file's parameters, delay and lags)
    seconds: float
    paths: list  # (measured [N,2], predicted [N,2], prior-predicted [N,2]) on held-back windows
    sensors: list = field(default_factory=list)  # sensor_calibration.Calibration
    steering_lag_s: float = 0.0  # limits.steering_time_constant_s chosen (or the prior's)
    lag_rms: dict[float, float] = field(default_factory=dict)  # lag tried -> RMS, best delay
    duty_lag_s: float = 0.0  # limits.duty_time_constant_s chosen (or the prior's)
    duty_lag_rms: dict[float, float] = field(default_factory=dict)  # throttle lag -> RMS
    runs: list[str] = field(default_factory=list)  # the bags fitted


def windows(n: int, length: int, every: int) -> np.ndarray:
    starts = np.arange(1, n - length - 1, every)
    return starts


def residuals(theta, names, model: BatchModel, run: Run, starts, length, base,
              free_initial: bool = False) -> np.ndarray:
    """Scaled pose errors of every window. With free_initial, theta ends with a correction
    (vx, vy, yaw rate) to each window's initial state: multiple shooting, so that the EKF's
    own errors at the window starts do not bias the parameters."""
    k = len(names)
    p = dict(base)
    p.update(zip(names, theta[:k]))
    x = run.x_est[starts].copy()
    x[:, 0], x[:, 2], x[:, 4] = run.z[starts, 0], run.z[starts, 1], run.z[starts, 2]
    if free_initial:
        x[:, [1, 3, 5]] += np.asarray(theta[k:]).reshape(-1, 3)
    out = []
    for j in range(length):
        k = starts + j
        dt = run.t[k + 1] - run.t[k]
        x = model.step(x, run.u[k], dt, p)
        zk = run.z[k + 1]
        out.append(np.stack([(x[:, 0] - zk[:, 0]) / POS_SIGMA_M, (x[:, 2] - zk[:, 1]) / POS_SIGMA_M,
                             (x[:, 4] - zk[:, 2]) / YAW_SIGMA_RAD], axis=1))
    r = np.concatenate(out, axis=0).ravel()
    # a window the model blows up in (an unstable trial parameter): a large, finite residual
    return np.nan_to_num(r, nan=BLOWN_UP, posinf=BLOWN_UP, neginf=-BLOWN_UP)


def _sparsity(n_windows: int, length: int, k: int):
    """Which residual depends on which unknown: every one on the k model parameters, window
    w's on its own three initial corrections only."""
    from scipy.sparse import lil_matrix

    rows = n_windows * length * 3
    S = lil_matrix((rows, k + 3 * n_windows), dtype=np.int8)
    S[:, :k] = 1
    for j in range(length):
        for w in range(n_windows):
            r0 = (j * n_windows + w) * 3
            S[r0:r0 + 3, k + 3 * w:k + 3 * w + 3] = 1
    return S


def identifiability(model: BatchModel, run: Run, p: dict[str, float], names: list[str],
                    min_share: float = MIN_EXCITATION_SHARE) -> dict[str, str]:
    """Parameters the run cannot identify, each with the reason."""
    af, ar, _, _, frx, ffx = model.forces(run.x_est, run.u, p)
    frx = frx + ffx
    moving = np.abs(run.x_est[:, 1]) > MOVING_SPEED_MPS
    why = {}
    for name, alpha, stiff, fmax, axle in (("Ff_max", af, p["Cf"], p["Ff_max"], "front"),
                                           ("Fr_max", ar, p["Cr"], p["Fr_max"], "rear")):
        if name not in names:
            continue
        share = float(np.mean(np.abs(stiff * alpha[moving]) > fmax)) if moving.any() else 0.0
        if share < min_share:
            top = math.degrees(float(np.max(np.abs(alpha[moving])))) if moving.any() else 0.0
            sat = math.degrees(fmax / stiff)
            why[name] = (f"the run never saturates the {axle} tyre: {100 * share:.1f} % of the "
                         f"moving frames beyond the saturation slip ({sat:.1f} deg; the largest "
                         f"slip seen is {top:.1f} deg); needs {100 * min_share:.0f} % or more")
    if "Fx_max" in names and float(np.mean(np.abs(frx) >= 0.95 * p["Fx_max"])) < min_share:
        why["Fx_max"] = "the rear never reaches its longitudinal limit (no full throttle or brake)"
    duty = run.u[:, 0]
    if {"C0", "C1", "CM0"} & set(names):
        coast = COAST_DUTY + model.deadzone  # inside the motor's dead zone it drives nothing
        if float(np.mean(duty[moving] <= coast)) < min_share:
            for name in ("C0", "C1"):
                if name in names:
                    why[name] = (f"no braking or coasting (D <= {coast:g} in under "
                                 f"{100 * min_share:.0f} % of the moving frames): the driveline "
                                 "resistance cannot be told apart from the motor gain CM0")
    return why


def fit(bag: str | Path | list[str | Path], params: EstimatorParams,
        pose_topic: str = "/camera/pose",
        command_topic: str = "/command", window_s: float = 0.5, every_s: float = 0.25,
        fit_inertia: bool = False, fit_ellipse: bool = False, passes: int = 2,
        config: PipelineConfig | None = None, fit_delay: bool = False,
        fit_trim: bool = False, fit_lag: bool = False) -> Fit:
    """Identify the model parameters of a bag's run (the module docstring has the method).
    fit_delay, fit_lag: first choose the actuation delay (DELAYS_S) and the steering's
    first-order lag (STEERING_LAGS_S), on a grid, by the prior's residual on the training
    windows, then (fit_lag) the throttle's lag (THROTTLE_LAGS_S) at them; the fit then runs
    with them."""
    t0 = time.perf_counter()
    config = config or PipelineConfig()
    bags = [Path(bag)] if isinstance(bag, (str, Path)) else [Path(b) for b in bag]
    if not bags:
        raise IdentificationError("no bag to identify from")
    recs = load_recordings(bags, pose_topic, command_topic, params)
    names = ["Cf", "Cr", "Ff_max", "Fr_max", "CM0", "C0", "C1"]
    names += ["Iz"] * fit_inertia + ["Fx_max"] * fit_ellipse + ["delta0"] * fit_trim
    ts = float(np.median(np.diff(recs[0].t)))
    length, every = max(5, int(round(window_s / ts))), max(1, int(round(every_s / ts)))
    model = BatchModel(params)
    prior = model.base
    offsets = np.cumsum([0] + [len(r.t) for r in recs[:-1]])
    per_run = [windows(len(r.t), length, every) + o for r, o in zip(recs, offsets)]
    starts = np.concatenate(per_run)
    held = np.concatenate([w[::HELD_BACK_EVERY] for w in per_run])
    train = np.setdiff1d(starts, held)
    if len(train) == 0 or len(held) == 0:
        raise IdentificationError(f"too few {window_s:g} s windows to fit and to hold back")
    delay_rms: dict[float, float] = {}
    lag_rms: dict[float, float] = {}
    duty_lag_rms: dict[float, float] = {}
    params_file, config_file = params, config  # the prior's timing, for the quality gate

    def timing_rms(delay: float, p: EstimatorParams) -> float:
        """The prior's residual on the training windows with this delay and these lags."""
        cfg = dataclasses.replace(config, actuation_delay_s=delay)
        run_d = make_run(recs, p, cfg)
        r = residuals([prior[n] for n in names], names, model, run_d, train, length, prior)
        return float(np.sqrt(np.mean(r**2)))

    if fit_delay or fit_lag:  # the timing that lets the prior predict the training windows best
        grid: dict[tuple[float, float], float] = {}
        lag_key = "limits.steering_time_constant_s"
        for d in DELAYS_S if fit_delay else (config.actuation_delay_s,):
            for lag in STEERING_LAGS_S if fit_lag else (params.limits.steering_time_constant_s,):
                grid[(d, lag)] = timing_rms(d, params.replace(**{lag_key: lag}))
        for (d, lag), r in grid.items():  # each value tried: its best residual over the other
            if fit_delay:
                delay_rms[d] = min(r, delay_rms.get(d, math.inf))
            if fit_lag:
                lag_rms[lag] = min(r, lag_rms.get(lag, math.inf))
        d, lag = min(grid, key=grid.get)
        params = params.replace(**{lag_key: lag})
        if fit_lag:  # then the throttle's lag, at that delay and steering lag
            duty_key = "limits.duty_time_constant_s"
            for lag_d in THROTTLE_LAGS_S:
                duty_lag_rms[lag_d] = timing_rms(d, params.replace(**{duty_key: lag_d}))
            params = params.replace(**{duty_key: min(duty_lag_rms, key=duty_lag_rms.get)})
        config = dataclasses.replace(config, actuation_delay_s=d)
    run = make_run(recs, params, config)
    not_identified = identifiability(model, run, prior, names)
    free = [n for n in names if n not in not_identified]
    if not free:
        raise IdentificationError("nothing can be identified from this run: " + "; ".join(
            f"{k}: {v}" for k, v in not_identified.items()))
    sol = _solve(model, run, (recs, config), params, free, prior, train, length, passes)
    theta, std = sol.x[:len(free)], _std(sol, len(free))
    values = {**prior, **dict(zip(free, theta))}
    lo, hi = bounds_from_prior(prior, free, model.steering_max)
    for n, v, sd, a, b in zip(free, theta, std, lo, hi):
        scale = max(abs(v), 0.01 * model.steering_max) if n in OFFSETS else max(abs(v), 1e-9)
        if v - a <= AT_BOUND * (b - a) or b - v <= AT_BOUND * (b - a):
            not_identified[n] = (f"the fit ran to its bound ({v:.4g}, bounds {a:.4g} to "
                                 f"{b:.4g} from the prior): the data do not determine it")
            values[n] = prior[n]
        elif not np.isfinite(sd) or sd > MAX_RELATIVE_STD * scale:
            # weakly determined although excited: no number
            not_identified[n] = (f"determined only to +-{100 * sd / scale:.0f} % by "
                                 "this run (it trades off against the others)")
            values[n] = prior[n]
    good = [n for n in free if n not in not_identified]
    fitted_p = {**prior, **{n: values[n] for n in good}}

    def rms(p_dict, starts_, run_=run):
        r = residuals([p_dict[n] for n in names], names, model, run_, starts_, length, p_dict)
        return float(np.sqrt(np.mean(r**2)))

    paths = [_paths(model, run, s, length * 4, fitted_p, prior)
             for s in held[:: max(1, len(held) // 4)][:4]]
    track = SingleTrackModel(params)
    kappa = np.array([track.rear_drive_force(d, v)[0] for d, v in zip(run.u[:, 0],
                                                                      run.x_est[:, 1])])
    kappa /= params.sensors.wheel_slip_stiffness_n
    per_rec = []
    for r, o in zip(recs, offsets):  # the calibrations differentiate the (unwrapped) yaw
        k = kappa[o:o + len(r.t)]
        per_rec.append(calibrate(r.bag, topic_prefix(pose_topic), r.t, r.z, k)
                       + fit_wobble(r.t, r.z))
    sensors = combine_calibrations(per_rec)
    run_prior = run  # the prior is the params file: its parameters at its own timing
    if (config.actuation_delay_s != config_file.actuation_delay_s
            or params.limits != params_file.limits):
        run_prior = make_run(recs, params_file, config_file)
    rms_held, rms_prior = rms(fitted_p, held), rms(prior, held, run_prior)
    kept_prior = not rms_held < rms_prior  # the quality gate
    if kept_prior:
        good, values = [], dict(prior)
    return Fit(good, values, dict(zip(free, std)), prior, not_identified,
               rms(fitted_p, train), rms_held, rms_prior, len(starts),
               config.actuation_delay_s, delay_rms, kept_prior, time.perf_counter() - t0,
               paths, sensors, params.limits.steering_time_constant_s, lag_rms,
               params.limits.duty_time_constant_s, duty_lag_rms, [b.name for b in bags])


def _solve(model: BatchModel, run: Run, data, params: EstimatorParams, free: list[str],
           prior: dict[str, float], train: np.ndarray, length: int, passes: int):
    """Multiple-shooting least squares over the training windows; between passes the EKF
    re-estimates the window starts with the parameters found."""
    theta = np.array([prior[n] for n in free])
    lo, hi = bounds_from_prior(prior, free, model.steering_max)
    nw, k = len(train), len(free)
    sparsity = _sparsity(nw, length, k)
    corr = np.tile(INITIAL_CORRECTION_MAX, nw)
    bounds = (np.concatenate([lo, -corr]), np.concatenate([hi, corr]))
    current, sol = params, None
    for _ in range(passes):
        x0 = np.concatenate([np.clip(theta, lo, hi), np.zeros(3 * nw)])
        sol = least_squares(residuals, x0, bounds=bounds,
                            args=(free, model, run, train, length, prior, True),
                            jac_sparsity=sparsity, x_scale="jac", method="trf",
                            loss="soft_l1", f_scale=ROBUST_SCALE, max_nfev=MAX_EVALUATIONS)
        theta = sol.x[:k]
        current = current.replace(**{PARAMETERS[n]: float(v) for n, v in zip(free, theta)})
        recs, config = data
        run.x_est, run.u = estimate_all(recs, current, config)
    return sol


def combine_calibrations(per_run: list[list[Calibration]]) -> list[Calibration]:
    """One calibration per key from each run's: the identified values weighted by 1/std^2
    (by samples where there is no std); not identified where no run identified it."""
    if len(per_run) == 1:
        return per_run[0]
    out = []
    for key in dict.fromkeys(c.key for cals in per_run for c in cals):
        cals = [c for cals in per_run for c in cals if c.key == key]
        ok = [c for c in cals if c.value is not None]
        if not ok:
            out.append(dataclasses.replace(cals[0], note=f"{cals[0].note} ({len(cals)} runs)"))
            continue
        with_std = all(math.isfinite(c.std) and c.std > 0.0 for c in ok)
        w = np.array([1.0 / c.std**2 if with_std else float(c.samples) for c in ok])
        w = w / w.sum() if w.sum() > 0 else np.full(len(ok), 1.0 / len(ok))
        value = float(np.dot(w, [c.value for c in ok]))
        std = float(1.0 / math.sqrt(sum(1.0 / c.std**2 for c in ok))) if with_std else math.nan
        out.append(Calibration(key, value, std, sum(c.samples for c in ok),
                               f"{ok[0].note} ({len(ok)} of {len(cals)} runs)"))
    return out


def _std(sol, k: int) -> np.ndarray:
    """Gauss-Newton standard deviations s^2 (J^T J)^-1 of the first k unknowns."""
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else sol.jac
    dof = max(1, len(sol.fun) - len(sol.x))
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = np.linalg.pinv(J.T @ J) * s2  # all unknowns, initial corrections included
        return np.sqrt(np.maximum(np.diag(cov)[:k], 0.0))
    except np.linalg.LinAlgError:
        return np.full(k, np.inf)


def _paths(model, run, s, length, fitted, prior):
    end = len(run.t) - 1 if run.last is None else int(run.last[s])
    length = min(length, end - s - 1)  # inside its recording
    out = []
    for p in (fitted, prior):
        x = run.x_est[[s]].copy()
        x[:, 0], x[:, 2], x[:, 4] = run.z[s, 0], run.z[s, 1], run.z[s, 2]
        pts = [x[0, [0, 2]].copy()]
        for j in range(length):
            k = np.array([s + j])
            x = model.step(x, run.u[k], run.t[k + 1] - run.t[k], p)
            pts.append(x[0, [0, 2]].copy())
        out.append(np.array(pts))
    return run.z[s:s + length + 1, :2], out[0], out[1]


def write_params(fit_: Fit, base_path: Path, out: Path, params: EstimatorParams) -> EstimatorParams:
    flat = to_flat(params)
    for n in fit_.names:
        flat[PARAMETERS[n]] = float(fit_.values[n])
    section_extra = {"actuation_delay_s": float(fit_.delay_s)} if fit_.delay_rms else {}
    if fit_.lag_rms:
        flat["limits.steering_time_constant_s"] = float(fit_.steering_lag_s)
    if fit_.duty_lag_rms:
        flat["limits.duty_time_constant_s"] = float(fit_.duty_lag_s)
    for cal in fit_.sensors:
        if cal.value is not None:
            flat[cal.key] = float(cal.value)
    new = from_flat(flat)
    doc = yaml.safe_load(base_path.read_text())
    section = doc["/**"]["ros__parameters"] if "/**" in doc else doc
    for key, value in to_flat(new).items():
        sec, name = key.split(".", 1)
        section.setdefault(sec, {})[name] = value
    section.update(section_extra)
    out.parent.mkdir(parents=True, exist_ok=True)
    header = ["# Identified by orca_identify from "
              + (", ".join(fit_.runs) if fit_.runs else "a recorded run")
              + "; unchanged keys come from", f"# {base_path}. Fitted: "
              f"{', '.join(fit_.names) or 'none'}."]
    for n, why in fit_.not_identified.items():
        header.append(f"# not identified, prior kept: {n}: {why}")
    out.write_text("\n".join(header) + "\n" + yaml.safe_dump(doc, sort_keys=False))
    return new


def report(fit_: Fit, out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = ["# Identification report", "",
             *([f"Runs: {', '.join(fit_.runs)}.", ""] if fit_.runs else []),
             f"{fit_.windows} windows; fitted in {fit_.seconds:.1f} s. Residual RMS in units of "
             f"the noise scales ({POS_SIGMA_M * 1e3:g} mm, {YAW_SIGMA_RAD:g} rad): fit windows "
             f"{fit_.rms_fit:.3f}; held-back windows {fit_.rms_held:.3f} (the prior: the params "
             f"file's parameters at its own delay and lags: {fit_.rms_held_prior:.3f}).", "",
             f"Actuation delay: {fit_.delay_s:.3f} s" + (
                 " (fitted: " + ", ".join(f"{d:.2f} s {r:.2f}" for d, r in
                                           fit_.delay_rms.items()) + ")"
                 if fit_.delay_rms else " (the params file's; not fitted)."), "",
             f"Steering lag: {fit_.steering_lag_s:.3f} s" + (
                 " (fitted: " + ", ".join(f"{d:.2f} s {r:.2f}" for d, r in
                                           fit_.lag_rms.items()) + ")"
                 if fit_.lag_rms else " (the params file's; not fitted)."), "",
             f"Throttle lag: {fit_.duty_lag_s:.3f} s" + (
                 " (fitted at that delay and steering lag: " + ", ".join(
                     f"{d:.2f} s {r:.2f}" for d, r in fit_.duty_lag_rms.items()) + ")"
                 if fit_.duty_lag_rms else " (the params file's; not fitted)."), "",
             *(["**Quality gate: the identified parameters predict the held-back windows worse "
                "than the prior does. The prior is kept; nothing was written.**", ""]
               if fit_.kept_prior else []),
             "| parameter | key | prior | identified | std | |", "|---|---|---:|---:|---:|---|"]
    for n in fit_.prior:
        if n not in fit_.std and n not in fit_.not_identified:
            continue
        key = PARAMETERS[n]
        if n in fit_.not_identified:
            lines.append(f"| {n} | {key} | {fit_.prior[n]:.5g} | - | - | not identified: "
                         f"{fit_.not_identified[n]} |")
        else:
            lines.append(f"| {n} | {key} | {fit_.prior[n]:.5g} | {fit_.values[n]:.5g} | "
                         f"{fit_.std[n]:.2g} | |")
    if fit_.sensors:
        lines += ["", "| calibration | key | identified | std | samples | from |",
                  "|---|---|---:|---:|---:|---|"]
        for c in fit_.sensors:
            val = "not identified" if c.value is None else f"{c.value:.5g}"
            std = "-" if math.isnan(c.std) else f"{c.std:.2g}"
            lines.append(f"| {c.key.split('.')[1]} | {c.key} | {val} | {std} | {c.samples} | "
                         f"{c.note} |")
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
    if fit_.paths:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(fit_.paths), figsize=(4 * len(fit_.paths), 4))
        for ax, (meas, pred, prior) in zip(np.atleast_1d(axes), fit_.paths):
            ax.plot(meas[:, 0], meas[:, 1], "k-", label="measured")
            ax.plot(pred[:, 0], pred[:, 1], "b--", label="identified model")
            ax.plot(prior[:, 0], prior[:, 1], "r:", label="prior model")
            ax.set_aspect("equal")
            ax.set_title("held-back segment, open loop")
        np.atleast_1d(axes)[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out_dir / "held_back_paths.png", dpi=100)
        plt.close(fig)
    return out_dir / "report.md"
