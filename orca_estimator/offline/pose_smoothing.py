"""A smoothing (non-causal) derivative of the CoG poses: what real-data scoring and the sensor
calibration measure against, since motion-capture runs have no other truth. Savitzky-Golay,
cubic, over WINDOW_S of the uniform frame grid (15 frames at 100 Hz; at least MIN_WINDOW
frames, so a 20 Hz log is smoothed over 0.25 s, not 0.75); missing frames are interpolated on
the grid first, so the window always spans the same time.

The tracker's faults are not motion, so they are kept out of the smoothing:
- a glitch (a frame far from the median of its neighbours, as when the yaw jumps 0.5 rad for one
  frame) is dropped, and its slot interpolated like a missing frame;
- a break (a step no car makes between two frames: the tracker lost the car, took another
  object, or the car was carried) ends one segment and starts another. Each segment is smoothed
  on its own; a segment shorter than the window has no smoothed values (NaN);
- a dropout (the tracker lost the car for more than DROPOUT_SLOTS frames) splits the segments
  too: a straight line across it would cut the car's arc (at 3 m/s and 2.5 rad/s, a 0.1 s
  chord points 0.12 rad off the car's heading at either end, 0.37 m/s of vy);
- a step of the level (the tracker re-fitted its marker: every pose a centimetre off from one
  frame on) splits the segments too. It shows as two second differences of the poses, one frame
  apart, as large as each other and opposite (a car's acceleration makes one, and smaller);
- a flip of the yaw (a jump beyond GLITCH_RAD, and a jump back as large some frames later,
  the position within a re-fit's centimetres: the tracker's fit, not a re-fit) drops the
  frames between, as glitches or, over more than DROPOUT_SLOTS, as a dropout: their yaw is
  not the car's, nor any velocity in its frame.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import savgol_filter

WINDOW_S = 0.15
WINDOW_FRAMES = 15  # WINDOW_S at 100 Hz
MIN_WINDOW = 5  # a cubic needs more points than four
POLY_ORDER = 3
GLITCH_FRAMES = 5  # the median's width: a fault of up to 2 frames is a glitch
GLITCH_M = 0.05  # a frame this far from the median of its neighbours is a glitch
GLITCH_RAD = 0.2
FLIP_MAX_FRAMES = 100  # a yaw flipped for longer (1 s at 100 Hz) is not taken for one
FLIP_MAX_M = 0.1  # a flip moves the position by a re-fit's centimetres at most (kalman.STEP_MAX_M)
BREAK_SPEED_MPS = 30.0  # faster than this between two frames: a break, not motion
BREAK_YAW_RATE_RAD_S = 100.0
DROPOUT_SLOTS = 5  # frames further apart than this (4 or more missing) are not interpolated
STEP_M = 0.005  # second differences beyond these (a car at 10 m/s^2 makes 1 mm, 50 rad/s^2 5 mrad)
STEP_RAD = 0.03


@dataclass(frozen=True)
class SmoothedPoses:
    grid: np.ndarray  # [K] each frame's slot on the uniform grid
    pose: np.ndarray  # [N, 3] smoothed x, y, yaw on the whole grid (NaN outside segments)
    rate: np.ndarray  # [N, 3] their time derivatives
    segment: np.ndarray  # [N] each slot's segment (0, 1, ... after each break; -1: none)
    glitches: np.ndarray  # the frames dropped as glitches
    breaks: np.ndarray  # the slots where a segment after a break starts
    steps: np.ndarray  # the slots where one after a step of the level starts
    window: int = WINDOW_FRAMES  # the smoothing's width [frames]
    dt: float = 0.01  # the grid's period [s]

    def car_frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vx, vy, yaw rate) at the frames: the smoothed velocity in the car frame."""
        pose, rate = self.pose[self.grid], self.rate[self.grid]
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        return (c * rate[:, 0] + s * rate[:, 1], -s * rate[:, 0] + c * rate[:, 1],
                rate[:, 2])


def glitch_frames(cog: np.ndarray) -> np.ndarray:
    """Whether each frame [x, y, unwrapped yaw] is far from the median of its neighbours."""
    if len(cog) < GLITCH_FRAMES:
        return np.zeros(len(cog), bool)
    dev = np.abs(cog - median_filter(cog, size=(GLITCH_FRAMES, 1), mode="nearest"))
    return (np.hypot(dev[:, 0], dev[:, 1]) > GLITCH_M) | (dev[:, 2] > GLITCH_RAD)


def level_steps(g: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Of frames on slots g with poses p [x, y, yaw]: the indices i where the level steps
    between frame i - 1 and frame i (module docstring)."""
    if len(p) < 4:
        return np.zeros(0, int)
    d2 = p[2:] - 2.0 * p[1:-1] + p[:-2]  # at frames 1 .. K-2
    valid = (np.diff(g[1:]) == 1) & (np.diff(g[:-1]) == 1)
    a, b, ok = d2[:-1], d2[1:], valid[:-1] & valid[1:]  # at frames j and j + 1
    na, nb = np.hypot(a[:, 0], a[:, 1]), np.hypot(b[:, 0], b[:, 1])
    pos = ((na > STEP_M) & (nb > STEP_M) & (np.minimum(na, nb) > 0.5 * np.maximum(na, nb))
           & (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] < -0.5 * na * nb))
    ya, yb = np.abs(a[:, 2]), np.abs(b[:, 2])
    yaw = ((ya > STEP_RAD) & (yb > STEP_RAD) & (np.minimum(ya, yb) > 0.5 * np.maximum(ya, yb))
           & (a[:, 2] * b[:, 2] < 0.0))
    return np.flatnonzero(ok & (pos | yaw)) + 2


def yaw_flips(grid: np.ndarray, cog: np.ndarray) -> np.ndarray:
    """Whether each frame's yaw is flipped: between a jump of the yaw beyond GLITCH_RAD (its
    step from the frame before, against the median step of its neighbours) and the next jump,
    where that one is opposite and as large, within FLIP_MAX_FRAMES, and the position jumps
    by FLIP_MAX_M at most at both (more is a break: the tracker took another object)."""
    flipped = np.zeros(len(cog), bool)
    if len(cog) < GLITCH_FRAMES + 1:
        return flipped
    d = np.diff(cog, axis=0) / np.maximum(np.diff(grid), 1)[:, None]  # per slot
    jump = d - median_filter(d, size=(GLITCH_FRAMES, 1), mode="nearest")
    moved = np.hypot(jump[:, 0], jump[:, 1])
    at = np.flatnonzero(np.abs(jump[:, 2]) > GLITCH_RAD) + 1  # the first frame after each jump
    i = 0
    while i + 1 < len(at):
        a, b = at[i], at[i + 1]
        ja, jb = jump[a - 1, 2], jump[b - 1, 2]
        if (grid[b] - grid[a] <= FLIP_MAX_FRAMES and max(moved[a - 1], moved[b - 1]) <= FLIP_MAX_M
                and abs(ja + jb) < 0.5 * min(abs(ja), abs(jb))):
            flipped[a:b] = True
            i += 2  # the jump back ends this flip and starts none
        else:
            i += 1
    return flipped


def window_frames(dt: float) -> int:
    """The odd number of frames nearest WINDOW_S on a grid of period dt, at least MIN_WINDOW."""
    n = int(round(WINDOW_S / dt))
    return max(MIN_WINDOW, n + 1 - n % 2)


def smooth(t: np.ndarray, cog: np.ndarray, window: int | None = None) -> SmoothedPoses | None:
    """Smooth the CoG poses [K, 3] (x, y, unwrapped yaw) at stamps t over `window` frames
    (window_frames of the grid by default); None when there are fewer grid slots than the
    window."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if len(t) < 2 or not dt > 0.0:
        return None
    window = window or window_frames(dt)
    grid = np.round((t - t[0]) / dt).astype(int)
    n = int(grid[-1]) + 1
    if n < window:
        return None
    glitch = glitch_frames(cog) | yaw_flips(grid, cog)
    kept = np.flatnonzero(~glitch)
    g, p = grid[kept], cog[kept]
    step_s = np.maximum(np.diff(g), 1) * dt
    jump = ((np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1])) > BREAK_SPEED_MPS * step_s)
            | (np.abs(np.diff(p[:, 2])) > BREAK_YAW_RATE_RAD_S * step_s))
    step = level_steps(g, p)
    dropout = np.flatnonzero(np.diff(g) > DROPOUT_SLOTS) + 1
    starts = np.unique(np.concatenate([[0], np.flatnonzero(jump) + 1, dropout, step,
                                       [len(kept)]]))
    pose, rate = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    segment = np.full(n, -1)
    for i, (a, b) in enumerate(itertools.pairwise(starts)):
        slots = np.arange(g[a], g[b - 1] + 1)
        segment[slots] = i  # a dropout's slots stay -1: in no segment
        if len(slots) < window:
            continue
        full = np.stack([np.interp(slots, g[a:b], p[a:b, j]) for j in range(3)], axis=1)
        pose[slots] = savgol_filter(full, window, POLY_ORDER, axis=0)
        rate[slots] = savgol_filter(full, window, POLY_ORDER, deriv=1, delta=dt, axis=0)
    breaks = np.flatnonzero(jump) + 1
    return SmoothedPoses(grid, pose, rate, segment, np.flatnonzero(glitch), g[breaks],
                         g[np.setdiff1d(step, breaks)], window, dt)
