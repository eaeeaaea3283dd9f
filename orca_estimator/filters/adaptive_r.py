"""The camera's white noise, tracked from its own frames: R raised where the camera is noisier
than the params file says.

Why: R comes from one day's recordings, and motion-capture noise is not a constant of the rig.
In DART's logs of July 2024 the Vicon's yaw noise is about twice that of September's, and in
places on the track (where fewer cameras see the marker) ten times (docs/real_data.md). With R
too small the filter follows the noise, and the IMM's mode likelihoods, which scale with R^-1,
swing between its modes on noise alone.

How, per axis (x, y, yaw of the marker): the third difference of four consecutive frames,
    d3 = z_k - 3 z_k-1 + 3 z_k-2 - z_k-3,
cancels the motion up to a constant acceleration and leaves 20 sigma^2 of white noise. What
motion leaves is its jerk times T^3: at 100 Hz 0.01 mm for 10 m/s^3 and 0.1 mrad for a yaw
jerk of 100 rad/s^3, against sqrt(20) x 0.1 mm and 4.5 mrad of noise. The marker's ringing
(filters/marker_wobble.py) adds a few per cent of its variance. The four frames must be evenly
spaced (a dropped frame starts a new chain: across it the velocity would not cancel) and at
most MAX_GAP_S apart (a camera of 40 Hz or more): slower, the motion no longer cancels, and R
stays as it is.
    var = exponential average over tau of min(d3^2, CLIP x 20 var) / 20
    scale = clip(var / R_file, 1, max_scale) in steps of 25 %,   R = R_file x scale.
The params file's R is the floor: the filter never trusts the camera more than the file says.
Unlike an estimate from the filter's innovations (Mehra 1970), this one does not take the
model's error for camera noise, so a model that fits badly does not make the filter lean on it
more. The steps keep R, and the filter's work on it, from changing at every frame for a
change that would not matter. The clip keeps single outliers and the tracker's steps from
raising R much; noise that really grows raises it within a few tenths of a second.
"""

from __future__ import annotations

import bisect
import collections
import math

from orca_estimator.core.params import NoiseParams

MAX_GAP_S = 0.025  # frames further apart: the third difference no longer cancels the motion
EVEN = 0.25  # a gap this much (relative) off the one before: not evenly spaced, a new chain
CLIP = 9.0  # a single d3^2 counts for at most this times the current variance
D3_VARIANCE = 20.0  # var(d3) / sigma^2 for white noise: 1 + 9 + 9 + 1
STEP = 1.25  # the scale moves in steps of this ratio
_LOG_STEP = math.log(STEP)


class CameraNoiseTracker:
    """The per-axis scale of the camera's R (module docstring); all ones until the camera is
    seen to be noisier than R. Plain floats: it runs once a frame, beside a filter step of a
    few tens of microseconds."""

    def __init__(self, noise: NoiseParams, ts_s: float) -> None:
        self.r_file = (noise.r_px_m2, noise.r_py_m2, noise.r_yaw_rad2)
        self.max_scale = noise.camera_noise_max_scale
        self.alpha = min(1.0, ts_s / noise.camera_noise_tau_s)
        self.ts_s = ts_s
        self.var = list(self.r_file)
        self.scale = (1.0, 1.0, 1.0)
        self._t = -math.inf  # the newest frame's stamp
        self._gap = 0.0  # the gap before it
        self._chain = 0  # consecutive frames so far (up to 3 kept)
        self._z1 = self._z2 = self._z3 = (0.0, 0.0, 0.0)  # the three before it, newest first

    @classmethod
    def configured(cls, noise: NoiseParams, ts_s: float) -> CameraNoiseTracker | None:
        """A tracker where noise.camera_noise_tau_s is set; None where R stays the file's."""
        return cls(noise, ts_s) if noise.camera_noise_tau_s > 0.0 else None

    def restart(self) -> None:
        """The frames stop being consecutive (a dropout, a time jump): a new chain of four.
        The variance is the camera's and is kept."""
        self._chain = 0

    def add(self, t: float, z: tuple[float, float, float]) -> tuple[float, float, float]:
        """A camera frame in order (stamp t [s], marker x, y, yaw): the scale now."""
        gap = t - self._t
        if not 0.0 < gap <= MAX_GAP_S or (self._chain >= 2
                                          and abs(gap - self._gap) > EVEN * self._gap):
            self._chain = 0
        self._t, self._gap = t, gap
        z1, z2, z3 = self._z1, self._z2, self._z3
        self._z1, self._z2, self._z3 = z, z1, z2
        if self._chain < 3:
            self._chain += 1
            return self.scale
        a, var = self.alpha, self.var
        dx = z[0] - 3.0 * (z1[0] - z2[0]) - z3[0]
        dy = z[1] - 3.0 * (z1[1] - z2[1]) - z3[1]
        dpsi = z[2] - 3.0 * (z1[2] - z2[2]) - z3[2]
        if abs(dpsi) > math.pi:  # the yaws wrapped
            dpsi = math.remainder(dpsi, 2.0 * math.pi)
        vx, vy, vpsi = var
        vx += a * (min(dx * dx / D3_VARIANCE, CLIP * vx) - vx)
        vy += a * (min(dy * dy / D3_VARIANCE, CLIP * vy) - vy)
        vpsi += a * (min(dpsi * dpsi / D3_VARIANCE, CLIP * vpsi) - vpsi)
        self.var = [vx, vy, vpsi]
        rx, ry, rpsi = self.r_file
        self.scale = (self._step(vx / rx), self._step(vy / ry), self._step(vpsi / rpsi))
        return self.scale

    def _step(self, q: float) -> float:
        """The ratio var / R_file as a scale: 1 at or below the file's, else in STEPs."""
        if q <= 1.0:
            return 1.0
        return min(self.max_scale, STEP ** round(math.log(q) / _LOG_STEP))


class CameraNoiseTimeline:
    """The tracker in time order, whatever order the frames arrive in: a frame at t is fused
    with the scale the frames before t - delay_s gave (delay_s: the pipeline's history_s, how
    late a frame may still be inserted; half a period more, so that frames on a grid never
    tie with the limit). So a late frame, inserted and re-run, meets the same R as in order,
    and a re-run frame the R it had the first time."""

    def __init__(self, tracker: CameraNoiseTracker, delay_s: float) -> None:
        self.tracker, self.delay_s = tracker, delay_s + 0.5 * tracker.ts_s
        self._pending: list[tuple[float, tuple[float, float, float]]] = []  # not yet fed
        self._scales: collections.deque[tuple[float, tuple[float, float, float]]] = \
            collections.deque()  # (frame time, scale after it), oldest first
        self._before = tracker.scale  # the scale before the oldest kept
        self._fed = -math.inf

    def add(self, t: float, z: tuple[float, float, float]) -> None:
        """A camera frame the filter will fuse, in any order."""
        pending = self._pending
        if t <= self._fed:  # before what the tracker has taken: too late to change it
            return
        if not pending or t > pending[-1][0]:  # in order: the usual case
            pending.append((t, z))
        else:
            bisect.insort(pending, (t, z))

    def scale_at(self, t: float) -> tuple[float, float, float]:
        """The scale for a frame at t: the tracker fed every frame before t - delay_s."""
        limit = t - self.delay_s
        pending, scales = self._pending, self._scales
        if pending and pending[0][0] <= limit:
            tracker = self.tracker
            while pending and pending[0][0] <= limit:
                tf, z = pending.pop(0)
                scales.append((tf, tracker.add(tf, z)))
            self._fed = tf
            old = tf - 2.0 * self.delay_s - MAX_GAP_S  # older than a re-run can ask for
            while scales[0][0] < old:
                self._before = scales.popleft()[1]
        if scales and scales[-1][0] <= limit:  # in order: the newest fed
            return scales[-1][1]
        for tf, scale in reversed(scales):
            if tf <= limit:
                return scale
        return self._before

    def clear(self) -> None:
        """Time went back (or the camera was lost): a new chain; the variance is kept."""
        self._pending.clear()
        self._scales.clear()
        self._before = self.tracker.scale
        self._fed = -math.inf
        self.tracker.restart()
