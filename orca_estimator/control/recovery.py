"""Getting the car back into the MPC's envelope after a spin, a stall or a run off the track.

The MPCC linearises along its previous plan and keeps the tyres in their linear range. From a
car that spun, stands across the track or slides off it, that plan no longer exists, the
centre-line guess is far from any feasible path and the solves fail or creep (on the rig, a car
that spun in a hairpin stood there for 4 s, its solves failing every few periods). A lab's
controller hands over to something simple until the car can be planned for again; so does this.

While the car is lost, the track driver (control/track_driver.py: Stanley steering and a PI
speed loop) drives it slowly back onto the centre line; once it runs along the line, the MPC
starts again from the centre line (cold). Lost means: the heading is far from the track's, or
the car has been slow for a while although the MPC drives (a stall: its solves creep or fail,
and failures end in the neutral command, under which the car coasts to a stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from orca_estimator.control.track_driver import DriverConfig, TrackDriver
from orca_estimator.core.angles import wrap
from orca_estimator.core.params import EstimatorParams
from orca_estimator.track import Track


@dataclass(frozen=True)
class RecoveryConfig:
    """MpccConfig's recovery_<name> fields, by name (config/mpcc.yaml; MpccConfig.recovery)."""

    enabled: bool
    slow_mps: float  # slower than this for slow_for_s, while the MPC drives: a stall
    slow_for_s: float
    heading_rad: float  # heading this far from the track's: lost at once
    exit_speed_mps: float  # handed back once this fast,
    exit_heading_rad: float  # this close to the track's heading,
    exit_lateral_share: float  # and within this share of the half width of the line
    speed_mps: float  # the track driver's top speed while recovering


class Recovery:
    """Decides, per period, whether the car is lost, and drives it while it is."""

    def __init__(self, track: Track, params: EstimatorParams, config: RecoveryConfig) -> None:
        self.track, self.config = track, config
        m, v = params.motor, params.vehicle
        # the track driver's feed-forward from this car's motor (its cr2 v^2 term is left to
        # the speed loop, at recovery speeds)
        self._driver = TrackDriver(track, DriverConfig(
            a_lat_mps2=2.0, v_max_mps=config.speed_mps, cm1=m.cm0_n, cm2=m.cm1_n_s_per_m,
            cr0=m.c0_n, cr2=0.0, wheelbase_m=v.lf_m + v.lr_m, frx_traction_n=m.frx_max_n))
        self.active = False
        self.count = 0  # recoveries started
        self.reason = ""
        self._slow_since: float | None = None
        self._hint: int | None = None

    def update(self, t: float, x: np.ndarray) -> bool:
        """Whether the track driver drives now, from the state x (6) at time t."""
        c = self.config
        if not c.enabled:
            return False
        px, vx, py, _, psi, _ = (float(v) for v in x[:6])
        p = self.track.project(px, py, self._hint)
        self._hint = p.index
        heading_err = wrap(p.heading - psi)
        if self.active:
            back = (vx >= c.exit_speed_mps and abs(heading_err) <= c.exit_heading_rad
                    and abs(p.lateral) <= c.exit_lateral_share * self.track.half_width[p.index])
            if back:
                self.active, self._slow_since = False, None
            return self.active
        if vx < c.slow_mps:
            self._slow_since = t if self._slow_since is None else self._slow_since
        else:
            self._slow_since = None
        if abs(heading_err) > c.heading_rad:
            self._start(f"heading {math.degrees(heading_err):+.0f} deg from the track's")
        elif self._slow_since is not None and t - self._slow_since >= c.slow_for_s:
            self._start(f"slower than {c.slow_mps:g} m/s for {t - self._slow_since:.2f} s")
        return self.active

    def command(self, t: float, x: np.ndarray) -> tuple[float, float]:
        return self._driver.command(t, x)

    def _start(self, reason: str) -> None:
        self.active, self.reason = True, reason
        self.count += 1
        self._slow_since = None
        self._driver.reset()  # its speed loop from zero (building one costs 9 ms, a period's half)
