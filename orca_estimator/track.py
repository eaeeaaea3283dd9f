"""The ORCA track (data/orca_mpcc/track.json, alexliniger/MPCC, Apache-2.0): a closed centreline
with inner and outer edges, arc length, curvature, projection and an on-track test."""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

PROJECT_BEHIND, PROJECT_AHEAD = 20, 40  # project()'s window about its hint [segments]


def _load_json(name: str) -> dict:
    path = resources.files("orca_estimator").joinpath(f"data/orca_mpcc/{name}")
    return json.loads(path.read_text())


def orca_model() -> dict:
    """model.json of the ORCA car (the simulator's plant)."""
    return _load_json("model.json")


def orca_bounds() -> dict:
    return _load_json("bounds.json")


@dataclass
class Projection:
    s: float  # arc length of the nearest centreline point [m]
    lateral: float  # signed distance from the centreline, + left of the driving direction [m]
    heading: float  # centreline heading there [rad]
    index: int  # segment index


class Track:
    def __init__(self, xy: np.ndarray, inner: np.ndarray, outer: np.ndarray) -> None:
        self.xy = np.asarray(xy, float)
        self.inner = np.asarray(inner, float)
        self.outer = np.asarray(outer, float)
        nxt = np.roll(self.xy, -1, axis=0)
        seg = nxt - self.xy
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.s = np.concatenate([[0.0], np.cumsum(self.seg_len)[:-1]])
        self.length = float(self.seg_len.sum())
        self.heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        self.tangent = seg / self.seg_len[:, None]
        # Curvature from the heading change per metre, lightly smoothed (the centreline is a
        # polyline of arcs and straights).
        dpsi = np.diff(np.concatenate([self.heading, [self.heading[0] + self._turn()]]))
        k = dpsi / self.seg_len
        kernel = np.ones(5) / 5
        self.curvature = np.convolve(np.concatenate([k[-2:], k, k[:2]]), kernel, "valid")
        # Half widths from the edge data, signed: left edge positive.
        self.half_width = 0.5 * np.hypot(*(self.outer - self.inner).T)

    def _turn(self) -> float:
        """Heading gained over one lap, +-2 pi: closes the unwrapped heading for the curvature."""
        return float(2 * np.pi * np.round((self.heading[-1] - self.heading[0]) / (2 * np.pi)))

    @classmethod
    def orca(cls) -> Track:
        d = _load_json("track.json")
        return cls(
            np.c_[d["X"], d["Y"]], np.c_[d["X_i"], d["Y_i"]], np.c_[d["X_o"], d["Y_o"]]
        )

    def point_at(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) of the centreline at arc length s (wrapped)."""
        s = s % self.length
        i = int(np.searchsorted(self.s, s, side="right") - 1)
        t = (s - self.s[i]) / self.seg_len[i]
        p = self.xy[i] + t * (np.roll(self.xy, -1, axis=0)[i] - self.xy[i])
        return float(p[0]), float(p[1]), float(self.heading[i])

    def curvature_at(self, s: float) -> float:
        i = int(np.searchsorted(self.s, s % self.length, side="right") - 1)
        return float(self.curvature[i])

    def project(self, x: float, y: float, hint: int | None = None) -> Projection:
        """Nearest point on the centreline; `hint` (last segment) limits the search window."""
        n = len(self.xy)
        if hint is None:
            idx = slice(0, n)
        elif PROJECT_BEHIND <= hint <= n - PROJECT_AHEAD:  # a view: no copies (the MPC, 100 Hz)
            idx = slice(hint - PROJECT_BEHIND, hint + PROJECT_AHEAD)
        else:  # the window wraps past the start line
            idx = np.arange(hint - PROJECT_BEHIND, hint + PROJECT_AHEAD) % n
        xy, tangent, seg_len = self.xy[idx], self.tangent[idx], self.seg_len[idx]
        p = np.array([x, y])
        d = p - xy
        t = np.clip(np.einsum("ij,ij->i", d, tangent) / seg_len, 0.0, 1.0)
        foot = xy + (t * seg_len)[:, None] * tangent
        rel = p - foot
        j = int(np.argmin(np.einsum("ij,ij->i", rel, rel)))
        i = j + idx.start if isinstance(idx, slice) else int(idx[j])
        tx, ty = self.tangent[i]
        lateral = float(tx * rel[j, 1] - ty * rel[j, 0])
        return Projection(
            s=float(self.s[i] + t[j] * self.seg_len[i]),
            lateral=lateral,
            heading=float(self.heading[i]),
            index=i,
        )

    def on_track(self, x: float, y: float, margin: float = 0.0, hint: int | None = None) -> bool:
        """True while the point is within the edges (less `margin`, e.g. half the car width)."""
        p = self.project(x, y, hint)
        return abs(p.lateral) <= self.half_width[p.index] - margin
