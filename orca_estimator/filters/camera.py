"""The camera's measurement model: the pose of a marker fixed on the car.

    h(x) = [Px + cos(psi) mx - sin(psi) my,  Py + sin(psi) mx + cos(psi) my,  psi - yaw_offset]

with (mx, my) the marker in the car frame relative to the CoG (params.marker). With the marker
at the CoG and no offset, H selects Px, Py and psi (the thesis' camera).
"""

from __future__ import annotations

import math

import numpy as np

from orca_estimator.core.angles import wrap
from orca_estimator.core.model import PSI, PX, PY
from orca_estimator.core.params import EstimatorParams, MarkerParams


def marker_measurement(x: np.ndarray, z: np.ndarray, marker: MarkerParams,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(innovation z - h(x), yaw wrapped; H, 3 x len(x)) for a measured marker pose z."""
    psi = float(x[PSI])
    c, s = math.cos(psi), math.sin(psi)
    mx, my = marker.x_m, marker.y_m
    h = (x[PX] + c * mx - s * my, x[PY] + s * mx + c * my, psi - marker.yaw_offset_rad)
    e = np.array((z[0] - h[0], z[1] - h[1], wrap(z[2] - h[2])))
    H = np.zeros((3, len(x)))
    H[0, PX] = H[1, PY] = H[2, PSI] = 1.0
    H[0, PSI] = -s * mx - c * my
    H[1, PSI] = c * mx - s * my
    return e, H


def cog_pose(z: np.ndarray, marker: MarkerParams) -> np.ndarray:
    """The CoG's pose [x, y, yaw] from a measured marker pose (the inverse of h at the
    measured yaw): to start a filter, and for filters with no measurement model of their own."""
    if marker.at_cog:
        return np.asarray(z, float)
    psi = float(z[2]) + marker.yaw_offset_rad
    c, s = math.cos(psi), math.sin(psi)
    mx, my = marker.x_m, marker.y_m
    return np.array((z[0] - (c * mx - s * my), z[1] - (s * mx + c * my), psi))


def camera_r(params: EstimatorParams, wobble_states: bool) -> np.ndarray:
    """The camera's R (x, y, yaw): its white noise. A filter without the marker's wobble states
    (filters/marker_wobble.py) takes the ringing as white noise too, adding its variance."""
    n, m = params.noise, params.marker
    r = np.array([n.r_px_m2, n.r_py_m2, n.r_yaw_rad2])
    if not wobble_states:
        r += (m.wobble_std_m**2, m.wobble_std_m**2, m.wobble_std_rad**2)
    return np.diag(r)


def two_point_rates(z0: np.ndarray, z1: np.ndarray, dt: float, marker: MarkerParams,
                    ) -> tuple[float, float, float]:
    """The CoG's car-frame vx, vy [m/s] and yaw rate [rad/s] from two marker poses dt apart:
    the chord rotated into the car frame at its mean yaw, as causal differencing does. A
    restart's velocity prior (two-point initialisation): the car is rarely at rest then."""
    a, b = cog_pose(z0, marker), cog_pose(z1, marker)
    dpsi = wrap(float(b[2] - a[2]))
    psi = float(a[2]) + 0.5 * dpsi
    c, s = math.cos(psi), math.sin(psi)
    gx, gy = (b[0] - a[0]) / dt, (b[1] - a[1]) / dt
    return float(c * gx + s * gy), float(-s * gx + c * gy), dpsi / dt
