"""The accuracy benchmark's scenarios, each reproducible from a seed."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from orca_estimator.control.track_driver import DriverConfig, TrackDriver
from orca_estimator.sim.simulator import (
    CameraConfig,
    ImuConfig,
    SimConfig,
    SimRun,
    WheelConfig,
    simulate,
)
from orca_estimator.track import Track

SCENARIOS = ("nominal", "limit", "drift", "stop_and_go", "dropouts")
EXTRA = ("identification", "envelope")  # not in the accuracy benchmark


@dataclass
class Scenario:
    name: str
    config: SimConfig
    driver: TrackDriver

    override: EnvelopeExit | None = None

    def run(self, seed: int, plant=None) -> SimRun:
        command = self.override.wrap(self.driver) if self.override else self.driver.command
        return simulate(self.config, command, seed=seed, plant=plant)


class PowerOversteer:
    """Duty override for the drift scenario: in a corner (|curvature| > kappa_min) above
    v_min, hold a high duty for `hold_s`, which spins up the rear and, by the friction ellipse,
    takes its lateral grip; the steering loop counter-steers. Then wait `rest_s`."""

    def __init__(self, duty: float = 0.65, hold_s: float = 0.4, rest_s: float = 0.8,
                 kappa_min: float = 2.0, v_min: float = 1.0) -> None:
        self.duty, self.hold_s, self.rest_s = duty, hold_s, rest_s
        self.kappa_min, self.v_min = kappa_min, v_min
        self._t0: float | None = None
        self._rest_until = -1.0

    def __call__(self, t: float, kappa: float, vx: float) -> float | None:
        if self._t0 is not None:
            if t - self._t0 < self.hold_s:
                return self.duty
            self._t0, self._rest_until = None, t + self.rest_s
        if t > self._rest_until and abs(kappa) > self.kappa_min and vx > self.v_min:
            self._t0 = t
            return self.duty
        return None


class EnvelopeExit:
    """Commands that take the car out of the model's envelope, then hand back to the driver: a
    flick (steer in, then full throttle at opposite lock: the rear breaks away and the car
    spins, up to ~27 rad/s and 90 deg of slip), then neutral: it slides sideways and rolls
    backwards (vx down to about -1 m/s) until it stops; then the track driver again. Phases
    as (start [s], end [s], (D, delta))."""

    def __init__(self, t0: float = 3.0) -> None:
        self.phases = ((t0, t0 + 0.3, (0.6, 0.35)), (t0 + 0.3, t0 + 1.3, (1.0, -0.35)),
                       (t0 + 1.3, t0 + 2.5, (0.0, 0.0)))
        self.end_s = t0 + 2.5

    def wrap(self, driver: TrackDriver) -> Callable:
        def command(t: float, x, slip_rear: float | None = None) -> tuple[float, float]:
            for a, b, u in self.phases:
                if a <= t < b:
                    return u
            return driver.command(t, x, slip_rear)
        return command


def stop_and_go(period_s: float = 4.0, stop_s: float = 1.5) -> Callable[[float, float], float]:
    """Speed override: drive the profile, then stop and stand for stop_s, every period_s."""

    def override(t: float, v_profile: float) -> float | None:
        return 0.0 if (t % period_s) > period_s - stop_s else None

    return override


def make_scenario(name: str, seed: int, duration_s: float = 20.0,
                  track: Track | None = None) -> Scenario:
    """Build scenario `name`; the seed picks the start point, the driver's aggressiveness
    (+-5 %) and the sensor noise and faults."""
    if name not in SCENARIOS + EXTRA:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS + EXTRA)}")
    rng = np.random.default_rng(10_000 + seed)
    track = track or Track.orca()
    s0 = float(rng.uniform(0, track.length))
    jitter = float(rng.uniform(0.95, 1.05))
    x0, y0, h0 = track.point_at(s0)
    cam = CameraConfig()
    speed_override = duty_override = None
    v0 = 1.0
    if name == "nominal":
        dcfg = DriverConfig(a_lat_mps2=3.0 * jitter, v_max_mps=2.5)
    elif name == "limit":
        dcfg = DriverConfig(a_lat_mps2=6.5 * jitter, v_max_mps=3.0, traction_share=0.9)
    elif name == "drift":
        dcfg = DriverConfig(a_lat_mps2=4.0 * jitter, v_max_mps=3.0)
        duty_override = PowerOversteer(duty=0.65 * jitter)
    elif name == "identification":
        # an excitation run for orca_identify: laps near the limit (the tyres saturate) with a
        # braking phase every 3 s (D < 0 separates the driveline terms from the motor gain)
        dcfg = DriverConfig(a_lat_mps2=6.5 * jitter, v_max_mps=3.0, traction_share=0.9)
        speed_override = lambda t, v: 0.4 if (t % 3.0) > 2.4 else None  # noqa: E731
    elif name == "envelope":  # a spin, a sideways slide and reversing, then driving again
        dcfg = DriverConfig(a_lat_mps2=3.0 * jitter, v_max_mps=2.5)
    elif name == "stop_and_go":
        dcfg = DriverConfig(a_lat_mps2=2.0, v_max_mps=0.8 * jitter, a_accel_mps2=1.0)
        speed_override = stop_and_go()
        v0 = 0.0
    else:  # dropouts
        dcfg = DriverConfig(a_lat_mps2=3.0 * jitter, v_max_mps=2.5)
        starts = np.sort(rng.uniform(0.1 * duration_s, 0.8 * duration_s, 3))
        durs = (0.5, 0.8, 1.2)
        bursts = []
        for st, du in zip(starts, durs):
            if bursts and st < bursts[-1][0] + bursts[-1][1] + 1.0:
                st = bursts[-1][0] + bursts[-1][1] + 1.0
            if st + du < duration_s:
                bursts.append((float(st), du))
        cam = CameraConfig(drop_prob=0.02, bursts=bursts, outlier_prob=0.01)
    # IMU (200 Hz) with a bias the estimator does not know, drifting; rear wheel encoder.
    # Drawn after everything above, so the camera and driver are those of camera-only runs.
    imu = ImuConfig(rate_hz=200.0, gyro_bias_rad_s=float(rng.uniform(-0.05, 0.05)),
                    accel_bias_mps2=(float(rng.uniform(-0.4, 0.4)), float(rng.uniform(-0.4, 0.4))),
                    bias_walk_gyro=5e-4, bias_walk_accel=5e-3)
    cfg = SimConfig(duration_s=duration_s, camera=cam, imu=imu, wheel=WheelConfig(),
                    x0=(x0, v0, y0, 0.0, h0, 0.0))
    driver = TrackDriver(track, dcfg, speed_override=speed_override,
                         duty_override=duty_override)
    return Scenario(name, cfg, driver, EnvelopeExit() if name == "envelope" else None)
