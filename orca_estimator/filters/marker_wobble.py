"""The marker's wobble: coloured camera noise, as states of the filter.

A motion-capture marker on a mast or a soft mount rings at a frequency of its own (the DART car:
about 15 Hz, 0.1 to 0.2 mm and 1 mrad; docs/real_data.md). White camera noise cannot describe
it: a filter that takes it as motion passes it into the velocities and the yaw rate. Modelled
as what it is, a coloured measurement noise, by state augmentation (Bryson and Henrikson 1968;
Simon, Optimal State Estimation, ch. 7.2): per axis (x, y in the track frame, yaw) a damped
oscillator driven by white noise,

    w'' + 2 zeta omega w' + omega^2 w = noise,      z = h(x) + w + v,

with the noise scaled so that w's stationary std is the parameter's. Its stationary covariance
is diag(sigma^2, (omega sigma)^2), so the discrete process noise over a step h is exactly
Sigma - Phi Sigma Phi^T with Phi the oscillator's transition matrix.
"""

from __future__ import annotations

import math

import numpy as np

from orca_estimator.core.params import MarkerParams

N_WOBBLE = 6  # [w_x, w_x', w_y, w_y', w_psi, w_psi']
MEASURED = (0, 2, 4)  # the rows of the wobble states that add to the camera's x, y, psi


def oscillator_transition(frequency_hz: float, damping: float, h: float) -> np.ndarray:
    """Phi = expm(A h) of w'' = -omega^2 w - 2 zeta omega w', underdamped (0 < zeta < 1)."""
    omega = 2.0 * math.pi * frequency_hz
    wd = omega * math.sqrt(1.0 - damping * damping)
    decay = math.exp(-damping * omega * h)
    c, s = math.cos(wd * h), math.sin(wd * h)
    k = damping * omega / wd
    return decay * np.array([[c + k * s, s / wd], [-omega * omega / wd * s, c - k * s]])


class MarkerWobble:
    """The wobble states' transition and process noise over a step, and their prior."""

    def __init__(self, marker: MarkerParams) -> None:
        self.frequency_hz, self.damping = marker.wobble_frequency_hz, marker.wobble_damping
        omega = 2.0 * math.pi * self.frequency_hz
        var = []
        for sigma in (marker.wobble_std_m, marker.wobble_std_m, marker.wobble_std_rad):
            var += [sigma * sigma, (omega * sigma) ** 2]
        self.stationary = np.diag(var)
        self._h: float | None = None
        self._F = self._Q = np.eye(N_WOBBLE)

    def step(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(F, Q), both N_WOBBLE square, over a step of h [s] (cached for the last h)."""
        if h != self._h:
            phi = oscillator_transition(self.frequency_hz, self.damping, h)
            F = np.zeros((N_WOBBLE, N_WOBBLE))
            for i in range(0, N_WOBBLE, 2):
                F[i:i + 2, i:i + 2] = phi
            Q = self.stationary - F.dot(self.stationary).dot(F.T)
            self._h, self._F, self._Q = h, F, 0.5 * (Q + Q.T)
        return self._F, self._Q
