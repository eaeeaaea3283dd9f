"""The on-car sensors' scale against the camera (part of orca_identify).

The camera's side is a smoothing (non-causal) derivative of the CoG poses, not a filter's
estimate: a filter's yaw rate lags at the peaks, which would bias a scale fitted against it.
- Gyro: z = scale psi_dot (+ a bias, which drifts and the fusion EKF estimates online): a
  least-squares line through (yaw rate, gyro) over the samples where the car turns;
  `sensors.gyro_scale`.
- Encoder: omega R = vx (1 + kappa), kappa = Frx / C_kappa the model's slip ratio: the
  effective radius R is the line through (omega, vx (1 + kappa)) over the moving samples;
  `sensors.wheel_radius_m`.
A calibration is reported only with enough samples, and as not identified when its spread is
too large to mean anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msg_adapters import cdr, serialized
from orca_estimator.bag import BagReader
from orca_estimator.offline.pose_smoothing import smooth

MIN_SAMPLES = 50
MIN_YAW_RATE = 0.3  # rad/s: turning samples for the gyro's scale
MIN_SPEED = 0.5  # m/s: moving samples for the encoder's radius
MAX_RELATIVE_STD = 0.05


def camera_rates(t: np.ndarray, cog: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vx, yaw rate) at the frames from the smoothing derivative of the CoG poses [x, y, yaw
    (unwrapped)] (offline.pose_smoothing); NaN for a run too short to smooth."""
    s = smooth(t, cog)
    if s is None:
        return np.full(len(t), np.nan), np.full(len(t), np.nan)
    vx, _, r = s.car_frame()
    return vx, r


@dataclass
class Calibration:
    key: str  # params key it is written to
    value: float | None  # None: not identified
    std: float
    samples: int
    note: str


def _line_through_origin(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """y = k x: k and its standard deviation."""
    k = float(np.dot(x, y) / np.dot(x, x))
    resid = y - k * x
    dof = max(1, len(x) - 1)
    std = math.sqrt(float(resid @ resid) / dof / float(np.dot(x, x)))
    return k, std


def calibrate(bag: str | Path, prefix: str, t: np.ndarray, cog: np.ndarray,
              kappa: np.ndarray, wheel_joints: tuple[str, ...] = ()) -> list[Calibration]:
    """Gyro scale and encoder radius from a bag's imu/data_raw and wheel_speeds, against the
    camera's CoG poses cog (unwrapped yaw) and the model's rear slip ratio kappa at the frame
    stamps t."""
    vx_cam, r_cam = camera_rates(t, cog)
    reader = BagReader(bag)
    imu_topic, wheel_topic = f"{prefix}imu/data_raw", f"{prefix}wheel_speeds"
    gyro, wheel = [], []
    for m in reader.messages({imu_topic, wheel_topic}):
        try:
            if m.topic == imu_topic:
                s, gz, _, _ = serialized.imu(m.data)
                gyro.append((s, gz))
            else:
                wheel.append(serialized.wheel(m.data, wheel_joints))
        except cdr.CdrError:
            continue
    out = []
    if gyro:
        g = np.array(gyro)
        r = np.interp(g[:, 0], t, r_cam, left=np.nan, right=np.nan)
        ok = np.isfinite(r) & np.isfinite(g[:, 1]) & (np.abs(r) > MIN_YAW_RATE)
        out.append(_result("sensors.gyro_scale", r[ok], g[ok, 1], "gyro vs the camera's yaw rate"))
    if wheel:
        w = np.array(wheel)
        vx = np.interp(w[:, 0], t, vx_cam, left=np.nan, right=np.nan)
        k = np.interp(w[:, 0], t, kappa, left=np.nan, right=np.nan)
        ok = np.isfinite(vx) & np.isfinite(k) & np.isfinite(w[:, 1]) & (vx > MIN_SPEED)
        out.append(_result("sensors.wheel_radius_m", w[ok, 1], vx[ok] * (1.0 + k[ok]),
                           "the camera's vx (1 + kappa) vs the encoder's wheel speed"))
    return out


def _result(key: str, x: np.ndarray, y: np.ndarray, what: str) -> Calibration:
    if len(x) < MIN_SAMPLES:
        return Calibration(key, None, math.nan, len(x), f"{what}: {len(x)} usable samples, "
                           f"needs {MIN_SAMPLES}")
    k, std = _line_through_origin(x, y)
    if not k > 0 or std > MAX_RELATIVE_STD * k:
        return Calibration(key, None, std, len(x), f"{what}: {k:.4g} +- {std:.2g}, too uncertain")
    return Calibration(key, k, std, len(x), what)
