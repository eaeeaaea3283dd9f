"""Typed, validated parameters for the model and the filters (SI units throughout).

One YAML file serves the ROS node and the offline tools. It uses the ROS 2 parameter-file layout
(``/**: ros__parameters: {...}``) so that ``--ros-args --params-file`` accepts it unchanged; the
offline loader reads the same section. Every field carries its unit and valid range in its metadata,
which the node turns into parameter descriptors.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from orca_estimator.core.names import closest
from orca_estimator.core.tyres import LATERAL_FORCE_LAWS


def spec(default: float, lo: float, hi: float, doc: str) -> Any:
    """A numeric field with its valid range and its documentation (unit in the name or doc).
    The car's own figures range from a 1:43 model to a full-size car: the range refuses what
    no car has (a sign, a NaN), not a car bigger than the dNano."""
    return field(default=default, metadata={"min": lo, "max": hi, "doc": doc})




@dataclass(frozen=True)
class VehicleParams:
    """Kyosho dNano / ORCA car. Figures from orca_estimator/data/orca_mpcc/model.json
    (alexliniger/MPCC, Apache-2.0, (C) 2018 ETH Zurich, K. Kuchera, A. Liniger)."""

    mass_kg: float = spec(0.041, 1e-3, 5000.0, "vehicle mass m [kg]")
    inertia_z_kg_m2: float = spec(27.8e-6, 1e-8, 1e4, "yaw moment of inertia Iz [kg m^2]")
    lf_m: float = spec(0.029, 1e-3, 5.0, "CoG to front axle l1 [m]")
    lr_m: float = spec(0.033, 1e-3, 5.0, "CoG to rear axle l2 [m]")


@dataclass(frozen=True)
class TyreParams:
    """Linear-saturated lateral tyres (thesis eq. 3.6), or Fiala's brush law with the same two
    parameters (core/tyres.py); rear friction ellipse (eqs. 3.8-3.10).

    The dNano's: derived from the ORCA Pacejka fit (docs/parameters.md, tools/derive_params.py),
    the least-squares linear-saturated curve over the slip angles the car sees when driving.
    """

    cornering_stiffness_front_n_per_rad: float = spec(0.5071, 1e-3, 1e6, "front C_alpha [N/rad]")
    cornering_stiffness_rear_n_per_rad: float = spec(0.6368, 1e-3, 1e6, "rear C_alpha [N/rad]")
    saturation_force_front_n: float = spec(0.1564, 1e-3, 1e5, "front Ffy_max [N]")
    saturation_force_rear_n: float = spec(0.1513, 1e-3, 1e5, "rear Fry_max [N]")
    rear_force_degradation: bool = field(
        default=True, metadata={"doc": "friction-ellipse degradation of Fry by Frx (eq. 3.10)"}
    )
    lateral_force_law: str = field(default="linear_saturated", metadata={
        "choices": LATERAL_FORCE_LAWS, "doc": "linear_saturated (thesis eq. 3.6) or fiala: "
        "the same C_alpha and F_max, the grip falling off gradually towards F_max"})
    friction_ellipse_ratio_max: float = spec(
        0.99, 0.5, 0.9999, "guard: |Frx|/Fx_max is clipped here so eta stays > 0 and smooth"
    )


@dataclass(frozen=True)
class MotorParams:
    """Fx = (CM0 - CM1*vx)*D' - C0 - C1*vx (thesis eq. 3.4, with Liniger's back-EMF term CM1),
    saturated at +-frx_max (Appendix B). D' is the duty beyond a dead zone. The drive force is
    split between the axles: the front share along the steered wheel, the rest at the rear.
    The thesis' car: CM1 = 0, no dead zone, rear-wheel drive.

    Defaults: first-order expansion of the ORCA drivetrain about steady driving at 1.5 m/s
    (docs/parameters.md). The thesis' own table 3.1 (0.1298, 0.0096, 0.0193) belongs to a car
    of unknown mass; docs/parameters.md keeps it.
    """

    cm0_n: float = spec(0.2052, 0.0, 1e5, "motor force per unit duty CM0 [N]")
    c0_n: float = spec(0.0301, 0.0, 1e4, "constant driveline resistance C0 [N]")
    c1_n_s_per_m: float = spec(0.0150, 0.0, 1e4, "speed-proportional resistance C1 [N s/m]")
    frx_max_n: float = spec(
        0.1833, 1e-3, 1e5, "Fx_max: the drive force's saturation and the friction ellipse's "
        "limit [N]")
    c0_ramp_speed_mps: float = spec(
        0.05, 1e-4, 1.0, "C0 opposes motion: it ramps linearly to zero below this |vx| [m/s]"
    )
    cm1_n_s_per_m: float = spec(
        0.0, 0.0, 1e4, "back-EMF: the motor force per unit duty falls by CM1 per m/s [N s/m]")
    duty_deadzone: float = spec(
        0.0, 0.0, 0.9, "|D| below this drives nothing; D' = D -+ dead zone beyond it [-]")
    drive_share_front: float = spec(
        0.0, 0.0, 1.0, "share of the drive force at the front axle: 0 rear-wheel drive [-]")


@dataclass(frozen=True)
class MarkerParams:
    """Where the camera's (motion-capture) marker sits on the car. The camera measures the
    marker's position and a yaw; the filter estimates the CoG and the car's axis. Zeros: the
    camera measures the CoG and the car's yaw directly (the dNano rig)."""

    x_m: float = spec(0.0, -1.0, 1.0, "marker ahead of the CoG, along the car's x [m]")
    y_m: float = spec(0.0, -1.0, 1.0, "marker left of the CoG, along the car's y [m]")
    yaw_offset_rad: float = spec(
        0.0, -3.2, 3.2, "the car's yaw is the measured yaw plus this [rad]")
    # The marker's own oscillation about the body (a mast or a soft mount ringing): coloured
    # camera noise, modelled as a damped oscillator per axis (filters/marker_wobble.py).
    wobble_std_m: float = spec(
        0.0, 0.0, 0.1, "std of the marker's oscillation in x and in y [m]; 0 with "
        "wobble_std_rad 0: no wobble states")
    wobble_std_rad: float = spec(0.0, 0.0, 0.5, "std of the measured yaw's oscillation [rad]")
    wobble_frequency_hz: float = spec(15.0, 0.1, 1000.0, "the oscillation's natural frequency "
                                      "[Hz]; below the camera's Nyquist frequency")
    wobble_damping: float = spec(0.15, 0.01, 0.99, "the oscillation's damping ratio [-]")

    @property
    def at_cog(self) -> bool:
        return self.x_m == 0.0 and self.y_m == 0.0 and self.yaw_offset_rad == 0.0

    @property
    def wobbles(self) -> bool:
        return self.wobble_std_m > 0.0 or self.wobble_std_rad > 0.0


@dataclass(frozen=True)
class InputLimits:
    """Command bounds (ORCA bounds.json): commands outside are clamped and counted. And the
    actuators' first-order lags, applied to the commands before the model sees them."""

    duty_min: float = spec(-0.1, -1.0, 0.0, "lowest motor duty D [-]")
    duty_max: float = spec(1.0, 0.0, 1.0, "highest motor duty D [-]")
    steering_max_rad: float = spec(0.35, 0.01, 1.0, "steering bound |delta| [rad]")
    steering_offset_rad: float = spec(
        0.0, -0.2, 0.2, "servo trim: the wheels' angle is the command's plus this [rad] "
        "(orca_identify --fit-trim); the bound applies to the command")
    duty_time_constant_s: float = spec(
        0.0, 0.0, 2.0, "first-order lag of the duty the motor sees after a command [s]; 0: none")
    steering_time_constant_s: float = spec(
        0.0, 0.0, 2.0, "first-order lag of the steering servo [s]; 0: none")


@dataclass(frozen=True)
class NoiseParams:
    """Process noise Q (variances per Ts = 0.01 s step, scaled by dt/Ts for other steps) and
    camera noise R per thesis eqs. 3.12-3.14 (the yaw variance is cut off in the scan; see
    docs/parameters.md for the chosen value). Q is tuned from simulated truth
    (tools/tune_noise.py); the thesis' eq. 3.11 values are config/thesis.yaml."""

    q_px_m2: float = spec(7.251e-08, 0.0, 1.0, "Q Px [m^2]")
    q_vx_m2_s2: float = spec(1.564e-05, 0.0, 1.0, "Q vx [(m/s)^2]")
    q_py_m2: float = spec(7.537e-08, 0.0, 1.0, "Q Py [m^2]")
    q_vy_m2_s2: float = spec(4.332e-05, 0.0, 1.0, "Q vy [(m/s)^2]")
    q_yaw_rad2: float = spec(6.137e-06, 0.0, 1.0, "Q psi [rad^2]")
    q_yaw_rate_rad2_s2: float = spec(3.107e-02, 0.0, 10.0, "Q psi_dot [(rad/s)^2]")
    r_px_m2: float = spec(2.05e-8, 1e-14, 1.0, "R camera x [m^2] (eq. 3.12)")
    r_py_m2: float = spec(5.3e-8, 1e-14, 1.0, "R camera y [m^2] (eq. 3.13)")
    r_yaw_rad2: float = spec(4.1e-5, 1e-14, 1.0, "R camera yaw [rad^2] (eq. 3.14, value chosen)")
    camera_noise_tau_s: float = spec(
        1.0, 0.0, 100.0, "R raised where the camera is noisier than r_*: its white noise per "
        "axis from the third differences of its frames, averaged over this [s] "
        "(filters/adaptive_r.py); 0: R fixed")
    camera_noise_max_scale: float = spec(
        100.0, 1.0, 1e6, "the most R is raised: this times r_* [-]")
    baseline_sigma_accel_mps2: float = spec(
        3.0, 1e-6, 1e3, "Appendix A filter: white-noise acceleration std, x and y [m/s^2]"
    )
    baseline_sigma_yaw_accel_rad_s2: float = spec(
        30.0, 1e-6, 1e4, "Appendix A filter: white-noise yaw acceleration std [rad/s^2]"
    )
    # The model's own error as states (filters/fusion_ekf.py): coloured, where Q is white
    disturbance_accel_x_std_mps2: float = spec(
        0.0, 0.0, 1e3, "camera only: the model's longitudinal acceleration error d_x as a "
        "state (vx' = f + d_x), its stationary std [m/s^2]; 0: no such state. With the IMU: "
        "sensors.accel_disturbance_*")
    disturbance_accel_y_std_mps2: float = spec(
        0.0, 0.0, 1e3, "camera only: the lateral one d_y likewise (vy' = f + d_y) [m/s^2]")
    disturbance_yaw_accel_std_rad_s2: float = spec(
        0.0, 0.0, 1e4, "the yaw-acceleration error d_r (psi_dot' = f + d_r), with or without "
        "the IMU [rad/s^2]; 0: none")
    disturbance_tau_s: float = spec(
        0.5, 1e-3, 100.0, "correlation time of d_x, d_y, d_r (first-order Gauss-Markov) [s]")


@dataclass(frozen=True)
class FilterParams:
    """Discretisation, initialisation, low-speed treatment and gating."""

    ts_s: float = spec(0.01, 1e-4, 1.0, "nominal sample time Ts [s] (thesis: 100 Hz)")
    substeps: int = field(
        default=1, metadata={"min": 1, "max": 50, "doc": "Euler sub-steps per predict (1 = thesis)"}
    )
    trapezoid_kinematics: bool = field(
        default=False, metadata={"doc": "Px, Py, psi by the trapezoid rule over each step "
                                 "(false: Euler, thesis eq. 4.2)"},
    )
    low_speed_vx_min_mps: float = spec(
        0.3, 0.01, 2.0, "slip angles use max(|vx|, this) as speed (ORCA vx_zero) [m/s]"
    )
    init_std_vx_mps: float = spec(1.0, 1e-3, 10.0, "initial std of vx [m/s]")
    init_std_vy_mps: float = spec(0.3, 1e-3, 10.0, "initial std of vy [m/s]")
    init_std_yaw_rate_rad_s: float = spec(2.0, 1e-3, 20.0, "initial std of yaw rate [rad/s]")
    gate_chi2: float = spec(
        40.0, 0.0, 1e9, "Mahalanobis gate on the camera's 3-dof NIS; 0 disables (chi2(3) "
        "99.99 % = 21.1; clean frames stay below 26 in every simulated scenario)"
    )
    max_speed_mps: float = spec(
        15.0, 0.1, 200.0, "sanity bound on |vx| and |vy|: beyond it the filter has diverged [m/s]")
    max_yaw_rate_rad_s: float = spec(
        40.0, 0.1, 1000.0, "sanity bound on |yaw rate|: beyond it the filter has diverged [rad/s]")
    imm_enabled: bool = field(
        default=False, metadata={"doc": "camera only: blend the dynamic EKF with a kinematic one "
                                 "by how well each explains the camera (filters/imm.py)"})
    imm_switch_probability: float = spec(
        0.02, 1e-6, 0.5, "IMM: probability per frame that the other mode takes over [-]")
    imm_dynamic_prior: float = spec(
        0.5, 0.01, 0.99, "IMM: the dynamic mode's probability at start-up [-]")
    imm_sigma_accel_x_mps2: float = spec(
        3.0, 1e-6, 1e3, "IMM kinematic mode: white-noise longitudinal acceleration std (the "
        "throttle's) [m/s^2]")
    imm_sigma_accel_y_mps2: float = spec(
        3.0, 1e-6, 1e3, "IMM kinematic mode: white-noise std of d(vy)/dt in the car frame, "
        "which turning at a steady speed leaves at zero [m/s^2]")
    imm_sigma_yaw_accel_rad_s2: float = spec(
        30.0, 1e-6, 1e4, "IMM kinematic mode: white-noise yaw acceleration std [rad/s^2]")
    imm_adaptive_tau_s: float = spec(
        0.0, 0.0, 10.0, "IMM kinematic mode: its camera NIS averaged over this time raises its "
        "vy and yaw-rate noise where above 3, to follow a slide (filters/imm.py); 0: fixed [s]")
    gate_max_consecutive: int = field(
        default=5, metadata={"min": 0, "max": 1000,
                             "doc": "after this many gated measurements in a row (per sensor), "
                                    "fuse the next"},
    )
    gate_continue_accel_mps2: float = spec(
        20.0, 0.0, 1e4, "IMM: a camera frame beyond the gate that moves on from the two frames "
        "admitted before it within this acceleration (and the next bound, and the camera's "
        "noise) is the car's motion, not an outlier: admitted (filters/imm.py); 0: off [m/s^2]")
    gate_continue_yaw_accel_rad_s2: float = spec(
        200.0, 0.0, 1e5, "IMM: the same bound on the yaw's second difference [rad/s^2]")
    gate_fault_max_consecutive: int = field(
        default=20, metadata={"min": 0, "max": 1000,
                              "doc": "camera frames refused in a row where the tracker's yaw "
                                     "flipped and its position did not (kalman.Gate), before "
                                     "the next is fused; at most gate_max_consecutive: none"},
    )


@dataclass(frozen=True)
class SensorParams:
    """On-car sensors beyond the camera (thesis chapter 6.2): the IMU (gyro z, accelerometer x, y
    in the car frame at the CoG, REP-145 imu/data_raw) and the rear wheel speed. Both off by
    default: then the filter is the thesis' 6-state EKF unchanged. docs/fusion.md has the model."""

    imu_enabled: bool = field(
        default=False, metadata={"doc": "fuse gyro z and accelerometer x, y (adds 5 states)"}
    )
    gyro_noise_rad_s: float = spec(0.02, 1e-5, 10.0, "gyro z white-noise std per sample [rad/s]")
    gyro_scale: float = spec(1.0, 0.5, 2.0, "gyro scale factor: it reads this x the yaw rate "
                             "(orca_identify fits it) [-]")
    accel_noise_mps2: float = spec(1.0, 1e-4, 100.0, "accelerometer std per sample [m/s^2]: "
                                 "its white noise (0.3) plus the force model's linearisation error")
    accel_disturbance_std_mps2: float = spec(
        0.5, 1e-4, 100.0, "std of the model's acceleration error d (a Gauss-Markov state) [m/s^2]"
    )
    accel_disturbance_tau_s: float = spec(0.5, 1e-3, 100.0, "correlation time of d [s]")
    # With the IMU on, d takes over the model's acceleration error and the gyro the yaw rate:
    # these replace noise.q_vx, q_vy, q_yaw (per Ts step; bench/accuracy.py chose them).
    accel_max_velocity_std_mps: float = spec(
        0.2, 1e-3, 10.0, "the accelerometer is fused once the std of vx and vy is below this "
        "(after start-up: its model linearisation needs a velocity to linearise at) [m/s]"
    )
    imu_trapezoid_kinematics: bool = field(
        default=True, metadata={"doc": "with the IMU on, Px, Py, psi by the trapezoid rule (as "
                                "filter.trapezoid_kinematics)"},
    )
    imu_q_vx_m2_s2: float = spec(5e-6, 0.0, 1.0, "Q vx with the IMU on [(m/s)^2]")
    imu_q_vy_m2_s2: float = spec(1.5e-5, 0.0, 1.0, "Q vy with the IMU on [(m/s)^2]")
    imu_q_yaw_rad2: float = spec(1e-6, 0.0, 1.0, "Q psi with the IMU on [rad^2]")
    gyro_bias_init_std_rad_s: float = spec(0.1, 1e-6, 10.0, "initial std of the gyro bias [rad/s]")
    accel_bias_init_std_mps2: float = spec(0.5, 1e-6, 100.0, "initial std of the accelerometer "
                                         "biases [m/s^2]")
    gyro_bias_walk_rad_s_sqrt_s: float = spec(1e-3, 0.0, 1.0, "gyro bias random walk "
                                            "[rad/s/sqrt(s)]")
    accel_bias_walk_mps2_sqrt_s: float = spec(1e-2, 0.0, 10.0, "accelerometer bias random walk "
                                            "[m/s^2/sqrt(s)]")
    wheel_enabled: bool = field(
        default=False, metadata={"doc": "fuse the rear wheel speed (sensor_msgs/JointState)"}
    )
    wheel_radius_m: float = spec(0.0105, 1e-3, 1.0, "rear wheel radius [m]")
    wheel_slip_stiffness_n: float = spec(
        1.0, 1e-3, 1e3, "longitudinal slip stiffness C_kappa: Frx = C_kappa * kappa [N]"
    )
    wheel_noise_rad_s: float = spec(10.0, 1e-3, 1e4, "wheel speed std per sample [rad/s] "
                                  "(32-count encoder at 100 Hz: about 8)")
    slip_ratio_smoothing: float = spec(
        0.3, 0.01, 1.0, "gain of the exponential smoothing of the wheel's slip ratio per sample"
    )
    wheel_max_slip_ratio: float = spec(
        0.3, 0.0, 100.0, "a wheel speed further than this slip ratio (of max(|vx|, "
        "low_speed_vx_min_mps), plus 3 noise stds) from the model's is wheelspin, a locked "
        "wheel or a dead encoder: refused, counted, not fused; 0 disables"
    )
    gate_chi2: float = spec(
        1000.0, 0.0, 1e9, "per-sample gate on the IMU and wheel NIS: a sample beyond it is a "
        "glitch of the sensor (a spike, a corrupted value), refused and counted; clean samples "
        "stay below 100 on the simulator and 260 on the DART car's runs; 0 disables")


@dataclass(frozen=True)
class EstimatorParams:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    tyres: TyreParams = field(default_factory=TyreParams)
    motor: MotorParams = field(default_factory=MotorParams)
    limits: InputLimits = field(default_factory=InputLimits)
    marker: MarkerParams = field(default_factory=MarkerParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    filter: FilterParams = field(default_factory=FilterParams)
    sensors: SensorParams = field(default_factory=SensorParams)

    def validate(self) -> EstimatorParams:
        """Every field in its range, then the checks that involve several fields."""
        for section in dataclasses.fields(self):
            validate_fields(section.name, getattr(self, section.name))
        lim = self.limits
        if not lim.duty_min < lim.duty_max:
            raise ParameterError(f"limits.duty_min ({lim.duty_min}) must be below "
                                 f"limits.duty_max ({lim.duty_max})")
        nyquist = 0.5 / self.filter.ts_s
        if self.marker.wobbles and not self.marker.wobble_frequency_hz < nyquist:
            raise ParameterError(f"marker.wobble_frequency_hz ({self.marker.wobble_frequency_hz})"
                                 f" must be below the camera's Nyquist frequency ({nyquist:g} Hz"
                                 f" at filter.ts_s {self.filter.ts_s})")
        return self

    def replace(self, **flat: Any) -> EstimatorParams:
        """Copy with dotted overrides, e.g. replace(**{"tyres.saturation_force_rear_n": 0.1})."""
        return from_flat({**to_flat(self), **flat})


class ParameterError(ValueError):
    """A parameter is unknown, of the wrong type, or out of its range."""


def validate_fields(name: str, obj: Any) -> None:
    """Type and range of every field of a dataclass built with spec() fields."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{name}.{f.name}" if name else f.name
        if isinstance(f.default, str):
            choices = f.metadata.get("choices")
            if not isinstance(value, str) or (choices and value not in choices):
                raise ParameterError(f"{key} must be one of {choices}, got {value!r}")
            continue
        if isinstance(f.default, bool):
            if not isinstance(value, bool):
                raise ParameterError(f"{key} must be a bool, got {value!r}")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{key} must be a number, got {value!r}")
        if isinstance(f.default, int) and not isinstance(value, int):
            raise ParameterError(f"{key} must be an integer, got {value!r}")
        if not math.isfinite(value):
            raise ParameterError(f"{key} must be finite, got {value!r}")
        lo, hi = f.metadata.get("min"), f.metadata.get("max")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ParameterError(f"{key} = {value!r} is outside [{lo}, {hi}]")


def field_specs() -> dict[str, dataclasses.Field]:
    """Every parameter as 'section.name' -> dataclass field (for ROS descriptors)."""
    out: dict[str, dataclasses.Field] = {}
    root = EstimatorParams()
    for section in dataclasses.fields(root):
        for f in dataclasses.fields(getattr(root, section.name)):
            out[f"{section.name}.{f.name}"] = f
    return out


def to_flat(p: EstimatorParams) -> dict[str, Any]:
    return {
        f"{s.name}.{f.name}": getattr(getattr(p, s.name), f.name)
        for s in dataclasses.fields(p)
        for f in dataclasses.fields(getattr(p, s.name))
    }


# Keys that were renamed: loading an old file names the new keys.
RENAMED = {"filter.imm_sigma_accel_mps2":
           "filter.imm_sigma_accel_x_mps2 and filter.imm_sigma_accel_y_mps2"}


def from_flat(flat: dict[str, Any]) -> EstimatorParams:
    """Build and validate from 'section.name' keys; unknown keys are an error."""
    specs = field_specs()
    unknown = sorted(set(flat) - set(specs))
    if unknown:
        hints = [f" ({k} is now {RENAMED[k]})" for k in unknown if k in RENAMED]
        raise ParameterError(f"unknown parameter(s): {', '.join(unknown)}{''.join(hints)}")
    sections: dict[str, dict[str, Any]] = {}
    for key, value in flat.items():
        sec, name = key.split(".", 1)
        sections.setdefault(sec, {})[name] = coerce_number(specs[key].default, value)
    root = EstimatorParams()
    kwargs = {
        s.name: dataclasses.replace(getattr(root, s.name), **sections.get(s.name, {}))
        for s in dataclasses.fields(root)
    }
    return EstimatorParams(**kwargs).validate()


def coerce_number(default: Any, value: Any) -> Any:
    """A YAML value as the field's type where it is unambiguous: 1 for a float field, and the
    numbers YAML 1.1 reads as strings ('1e-7': ROS's parser takes it as a double)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return value
    if isinstance(default, float):
        if isinstance(value, int):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                return value
    if isinstance(default, int) and isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            return value
    return value


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def ros_parameters_section(doc: Any, node_name: str | None = None) -> dict[str, Any]:
    """The ros__parameters mapping of a ROS 2 params file ('/**' or the node's own section)."""
    if not isinstance(doc, dict):
        raise ParameterError("params file must be a mapping")
    for key in ([node_name, f"/{node_name}"] if node_name else []) + ["/**"]:
        if key in doc and isinstance(doc[key], dict) and "ros__parameters" in doc[key]:
            return doc[key]["ros__parameters"] or {}
    if "ros__parameters" in doc:
        return doc["ros__parameters"] or {}
    raise ParameterError("params file has no '/**: ros__parameters:' section")


def default_params_path(name: str = "dnano.yaml") -> Path:
    """config/<name> of the source tree when running from one, else the installed
    share/orca_estimator/config/<name> (the venv's, then each AMENT_PREFIX_PATH entry's)."""
    import os
    import sys

    source = Path(__file__).resolve().parents[2]
    if (source / "package.xml").is_file() and (source / "config" / name).is_file():
        return source / "config" / name
    prefixes = [sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    for prefix in filter(None, prefixes):
        candidate = Path(prefix) / "share" / "orca_estimator" / "config" / name
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"no config/{name} in the source tree or installed")


def yaml_problem(exc: yaml.YAMLError) -> str:
    """What a YAML parser found wrong, and on which line where it says."""
    mark = getattr(exc, "problem_mark", None)
    what = getattr(exc, "problem", None) or type(exc).__name__
    return f"{what}, line {mark.line + 1}" if mark is not None else what


def load_section(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """The flattened ros__parameters of a params file ('section.name' keys)."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
    return _flatten(ros_parameters_section(doc, node_name))


def load_params(path: str | Path, node_name: str | None = None) -> EstimatorParams:
    """Load the estimator parameters of a params file; keys of other parts of the node (topics,
    cars, ...) are ignored, keys inside the estimator's sections must be known."""
    flat = load_section(path, node_name)
    sections = {s.name for s in dataclasses.fields(EstimatorParams)}
    theirs = {k.split(".", 1)[0] for k in flat if "." in k} - sections
    misspelt = [f"{k} (did you mean {near}?)" for k in sorted(theirs)
                if (near := closest(k, sections))]
    if misspelt:  # another node's section is left alone; one that is nearly ours is a typo
        raise ParameterError(f"{path}: unknown section(s): {', '.join(misspelt)}")
    ours = {k: v for k, v in flat.items() if k.split(".", 1)[0] in sections}
    try:
        return from_flat(ours)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
