"""The thesis' lap-time test (chapter 7.2) in closed loop: the same controller, fed in turn by
each estimator (or the truth), on the simulated car, with the speed profile raised step by step.

Per 10 ms: a camera frame of the true pose (thesis noise), the estimator's step with the input
of the last interval, the controller's command from the estimate; the plant runs RK4 at 1 kHz.
Laps are timed flying, from the first crossing of the start line after half a lap; a lap is
clean when the car's whole width stayed within the track edges (track.json) throughout it.
Several laps per run and a start point per seed give the spread a chaotic closed loop has.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from orca_estimator.control.track_driver import DriverConfig, TrackDriver
from orca_estimator.core.angles import wrap
from orca_estimator.sim.plant import OrcaPlant, specific_force
from orca_estimator.track import Track

CAR_HALF_WIDTH_M = 0.015  # model.json car_w / 2


@dataclass
class Lap:
    time_s: float
    clean: bool
    max_offset_m: float  # largest distance of the car's edge beyond the track's edge
    max_rear_slip_deg: float


@dataclass
class LapResult:
    """A run's first flying lap (the fields) and all of them (`laps`)."""

    estimator: str
    a_lat: float
    lap_time_s: float  # nan when no flying lap was completed
    clean: bool
    max_offset_m: float  # largest distance of the car's edge beyond the centreline half width
    max_rear_slip_deg: float
    spun: bool  # the run ended early: the car stopped or spun
    solve_ms: tuple[float, float, float] | None = None  # the MPC's p50, p99, max
    laps: list[Lap] = field(default_factory=list)


CONTROLLER = {"k_yaw_rate": 0.04, "slip_limit_deg": 8.0, "k_slip": 4.0}


def controller_config(a_lat: float) -> DriverConfig:
    """The stand-in for the lab's MPC: the track driver with yaw-rate feedback in the steering
    and a rear-slip limiter on the throttle, which need what a dynamic estimator provides."""
    return DriverConfig(a_lat_mps2=a_lat, v_max_mps=3.5, traction_share=0.8, **CONTROLLER)


IMU_NOISE = np.array([0.02, 0.3, 0.3])  # as the accuracy benchmark's IMU
IMU_BIAS = (0.02, 0.2, -0.2)  # unknown to the filter


def run_lap(make_estimator: Callable[[], object] | None, a_lat: float, seed: int = 0,
            track: Track | None = None, laps: int = 2, timeout_s: float = 40.0,
            name: str = "", make_driver: Callable[[], object] | None = None,
            start_s: float = 0.0, latency_s: float = 0.0) -> LapResult:
    """make_estimator None: the controller sees the true state. make_driver: another
    controller with the track driver's interface (command(t, x, slip), progress s), such as
    control.mpcc.MpccDriver; a_lat then only labels the result. laps: laps driven, the first
    (from start_s, at 1 m/s) not timed. latency_s: a command acts this long after the frame
    it answers (a controller on a busy machine); 0: at once."""
    track = track or Track.orca()
    rng = np.random.default_rng(seed)
    plant = OrcaPlant()
    driver = make_driver() if make_driver else TrackDriver(track, controller_config(a_lat))
    est = make_estimator() if make_estimator else None
    x0, y0, h0 = track.point_at(start_s)
    x = [x0, 1.0, y0, 0.0, h0, 0.0]
    std = np.sqrt([2.05e-8, 5.3e-8, 4.1e-5])
    u = (0.0, 0.0)
    h, every = 0.001, 10
    done: list[Lap] = []
    lap_start: float | None = None
    lap_at: int | None = None
    s0 = None
    clean, worst, slip_max, spun = True, -math.inf, 0.0, False
    hint = None
    pending: deque[tuple[float, tuple[float, float]]] = deque()  # (time it acts, command)
    n_steps = int(timeout_s / h)
    pipeline = hasattr(est, "on_imu")  # a CarEstimator: commands, frames and a 200 Hz IMU
    for k in range(n_steps):
        t = k * h
        if pipeline and k % 5 == 0:
            xdot, _ = plant.derivatives(x, u)
            n = rng.standard_normal(3) * IMU_NOISE
            ax, ay = specific_force(x, xdot)
            est.on_imu(t, x[5] + IMU_BIAS[0] + n[0], ax + IMU_BIAS[1] + n[1],
                       ay + IMU_BIAS[2] + n[2])
        if k % every == 0:
            if est is None:
                seen, slip = np.array(x), plant.forces(x, u).slip_angle_rear
            else:
                z = np.array([x[0], x[2], x[4]]) + rng.standard_normal(3) * std
                z[2] = wrap(z[2])
                if pipeline:
                    e = est.on_pose(t, z).estimate or est.last_estimate
                else:
                    e = est.step(z, np.array(u), 0.0 if k == 0 else every * h)
                seen, slip = e.x, e.tyres.slip_angle_rear
            u_new = driver.command(t, seen, slip)
            if latency_s > 0.0:
                pending.append((t + latency_s, u_new))
            else:
                u = u_new
                if pipeline:
                    est.on_command(t, *u)
            if s0 is None:
                s0 = driver.s
            line = math.floor(driver.s / track.length)  # start-line crossings so far
            if lap_at is None:
                if driver.s - s0 >= 0.5 * track.length:
                    lap_at = line + 1  # the next crossing starts the first flying lap
            elif lap_start is None:
                if line >= lap_at:
                    lap_start, clean, worst, slip_max = t, True, -math.inf, 0.0
            else:
                p = track.project(x[0], x[2], hint)
                hint = p.index
                over = abs(p.lateral) + CAR_HALF_WIDTH_M - track.half_width[p.index]
                worst = max(worst, over)
                clean = clean and over <= 0
                slip_max = max(slip_max, abs(plant.forces(x, u).slip_angle_rear))
                if line > lap_at:
                    done.append(Lap(t - lap_start, clean, max(worst, 0.0),
                                    math.degrees(slip_max)))
                    if len(done) >= laps - 1:
                        break
                    lap_start, lap_at = t, lap_at + 1
                    clean, worst, slip_max = True, -math.inf, 0.0
            if (abs(x[1]) < 0.05 and t > 3.0) or abs(x[5]) > 15.0:
                spun = True  # stopped or spinning: give up
                break
        while pending and pending[0][0] <= t + 1e-9:
            u = pending.popleft()[1]
            if pipeline:
                est.on_command(t, *u)
        x = plant.step(x, u, h)
    times = getattr(driver, "solve_times", None)
    solve = (tuple(float(np.percentile(times, q)) * 1e3 for q in (50, 99, 100))
             if times else None)
    first = done[0] if done else Lap(math.nan, False, max(worst, 0.0), math.degrees(slip_max))
    return LapResult(name, a_lat, first.time_s, first.clean, first.max_offset_m,
                     first.max_rear_slip_deg, spun, solve, done)


def sweep(estimators: dict[str, Callable[[], object] | None], a_lats, seed: int = 0
          ) -> list[LapResult]:
    out = []
    for name, make in estimators.items():
        for a in a_lats:
            out.append(run_lap(make, a, seed, name=name))
    return out


def fastest_clean(results: list[LapResult]) -> dict[str, LapResult | None]:
    best: dict[str, LapResult | None] = {}
    for r in results:
        cur = best.get(r.estimator)
        best.setdefault(r.estimator, None)
        if r.clean and (cur is None or r.lap_time_s < cur.lap_time_s):
            best[r.estimator] = r
    return best
