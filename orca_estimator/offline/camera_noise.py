"""The marker's wobble from a recording (part of orca_identify): the `marker.wobble_*` keys.

The residuals of the CoG poses about their smoothing (offline.pose_smoothing, which passes
almost nothing above 10 Hz at 100 Hz) hold the camera's white noise and whatever rings above
the car's own motion. Their spectrum (Welch) is flat for white noise; a marker on a mast adds a
resonance. Read off it:
- frequency: the peak of the excess over the white floor (the floor: a low percentile of the
  spectrum over the band);
- damping ratio: half the half-power bandwidth over the frequency, (f2 - f1) / (2 f0);
- std per axis: the square root of the excess's integral over the band.
Reported as not identified where the peak does not stand clear of the floor.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import welch

from orca_estimator.offline.pose_smoothing import smooth
from orca_estimator.offline.sensor_calibration import Calibration

BAND_LOW_HZ = 5.0  # below: the car's motion, which the smoothing keeps
FLOOR_PERCENTILE = 20.0
MIN_PEAK_OVER_FLOOR = 4.0  # the excess's peak, in units of the floor
MIN_FRAMES = 1024
KEYS = ("marker.wobble_frequency_hz", "marker.wobble_damping", "marker.wobble_std_m",
        "marker.wobble_std_rad")


def fit_wobble(t: np.ndarray, cog: np.ndarray) -> list[Calibration]:
    """The four marker.wobble_* values from the CoG poses [x, y, yaw (unwrapped)] at stamps t;
    all four not identified (value None) where there is no clear resonance."""
    s = smooth(t, cog)
    if s is None or len(t) < MIN_FRAMES:
        return _none(f"{len(t)} frames, needs {MIN_FRAMES}")
    dt = float(np.median(np.diff(t)))
    res = cog - s.pose[s.grid]
    res[s.glitches] = 0.0  # the tracker's faults are not the marker's noise
    res[~np.all(np.isfinite(res), axis=1)] = 0.0
    f, psd = welch(res, fs=1.0 / dt, nperseg=256, axis=0)
    band = (f >= BAND_LOW_HZ) & (f < 0.95 * f[-1])
    f, psd = f[band], psd[band]
    excess = np.maximum(psd - np.percentile(psd, FLOOR_PERCENTILE, axis=0), 0.0)
    pos = 0.5 * (excess[:, 0] + excess[:, 1])  # x and y share one std
    floor = 0.5 * float(np.percentile(psd[:, 0] + psd[:, 1], FLOOR_PERCENTILE))
    k = int(np.argmax(pos))
    if not pos[k] > MIN_PEAK_OVER_FLOOR * floor:
        return _none(f"no resonance: the spectrum's peak is {pos[k] / floor:.1f}x its floor "
                     f"(needs {MIN_PEAK_OVER_FLOOR:g}x)")
    f0 = float(f[k])
    half = pos >= 0.5 * pos[k]
    lo, hi = k, k  # the contiguous half-power band around the peak
    while lo > 0 and half[lo - 1]:
        lo -= 1
    while hi < len(f) - 1 and half[hi + 1]:
        hi += 1
    df = float(f[1] - f[0])
    damping = min(0.9, max(0.02, float(f[hi] - f[lo] + df) / (2.0 * f0)))
    std_m = math.sqrt(float(np.sum(pos)) * df)
    std_rad = math.sqrt(float(np.sum(excess[:, 2])) * df)
    note = (f"marker pose residuals: resonance {pos[k] / floor:.0f}x the white floor, "
            f"{len(t)} frames")
    return [Calibration(key, value, math.nan, len(t), note)
            for key, value in zip(KEYS, (f0, damping, std_m, std_rad))]


def _none(why: str) -> list[Calibration]:
    return [Calibration(key, None, math.nan, 0, why) for key in KEYS]
