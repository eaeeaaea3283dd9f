"""A smoothing (non-causal) derivative of the CoG poses: what real-data scoring and the sensor
calibration measure against, since motion-capture runs have no other truth. Savitzky-Golay,
cubic, over WINDOW_FRAMES of the uniform frame grid; missing frames are interpolated on the
grid first, so the window always spans the same time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

WINDOW_FRAMES = 15  # 0.15 s at 100 Hz
POLY_ORDER = 3


@dataclass(frozen=True)
class SmoothedPoses:
    grid: np.ndarray  # [K] each frame's slot on the uniform grid
    pose: np.ndarray  # [N, 3] smoothed x, y, yaw on the whole grid
    rate: np.ndarray  # [N, 3] their time derivatives

    def car_frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vx, vy, yaw rate) at the frames: the smoothed velocity in the car frame."""
        pose, rate = self.pose[self.grid], self.rate[self.grid]
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        return (c * rate[:, 0] + s * rate[:, 1], -s * rate[:, 0] + c * rate[:, 1],
                rate[:, 2])


def smooth(t: np.ndarray, cog: np.ndarray, window: int = WINDOW_FRAMES) -> SmoothedPoses | None:
    """Smooth the CoG poses [K, 3] (x, y, unwrapped yaw) at stamps t; None when there are fewer
    grid slots than the window."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if len(t) < 2 or not dt > 0.0:
        return None
    grid = np.round((t - t[0]) / dt).astype(int)
    slots = np.arange(grid[-1] + 1)
    if len(slots) < window:
        return None
    full = np.stack([np.interp(slots, grid, cog[:, i]) for i in range(3)], axis=1)
    return SmoothedPoses(grid, savgol_filter(full, window, POLY_ORDER, axis=0),
                         savgol_filter(full, window, POLY_ORDER, deriv=1, delta=dt, axis=0))
