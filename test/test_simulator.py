"""The simulator's plant and sensors against physics and their configuration."""

import math

import numpy as np
import pytest

from orca_estimator.control.track_driver import DriverConfig, TrackDriver
from orca_estimator.sim.plant import OrcaPlant, PlantParams
from orca_estimator.sim.simulator import CameraConfig, ImuConfig, SimConfig, WheelConfig, simulate
from orca_estimator.track import Track


def _energy(p: PlantParams, x) -> float:
    return 0.5 * p.m * (x[1] ** 2 + x[3] ** 2) + 0.5 * p.Iz * x[5] ** 2


def test_zero_input_without_resistance_conserves_momentum():
    plant = OrcaPlant(PlantParams.orca(Cr0=0.0, Cr2=0.0))
    x = [0.0, 1.5, 0.0, 0.0, 0.4, 0.0]
    for _ in range(2000):
        x = plant.step(x, (0.0, 0.0), 0.001)
    assert x[1] == pytest.approx(1.5, abs=1e-12)
    assert x[0] == pytest.approx(2 * 1.5 * math.cos(0.4), rel=1e-9)
    assert x[2] == pytest.approx(2 * 1.5 * math.sin(0.4), rel=1e-9)


def test_zero_input_tyres_only_dissipate_energy():
    p = PlantParams.orca(Cr0=0.0, Cr2=0.0)
    plant = OrcaPlant(p)
    x = [0.0, 1.5, 0.0, 0.4, 0.0, 6.0]  # sliding and spinning
    e = [_energy(p, x)]
    for _ in range(3000):
        x = plant.step(x, (0.0, 0.0), 0.001)
        e.append(_energy(p, x))
    e = np.array(e)
    assert np.all(np.diff(e) <= 1e-12 * e[0])  # never gains energy
    lateral = 0.5 * p.m * x[3] ** 2 + 0.5 * p.Iz * x[5] ** 2
    assert lateral < 0.01 * (0.5 * p.m * 0.4**2 + 0.5 * p.Iz * 36.0)  # the slide dies out
    assert x[1] > 1.0  # while the forward motion stays


def test_steady_state_circle_matches_the_analytic_yaw_rate():
    p = PlantParams.orca()
    plant = OrcaPlant(p)
    delta, v_ref = 0.03, 1.0
    x, integ = [0.0, v_ref, 0.0, 0.0, 0.0, 0.0], 0.0
    for _ in range(6000):
        integ += 0.001 * (v_ref - x[1])
        duty = 0.2 + 1.0 * (v_ref - x[1]) + 2.0 * integ
        x = plant.step(x, (duty, delta), 0.001)
    cf, cr = p.Bf * p.Cf * p.Df, p.Br * p.Cr * p.Dr
    L = p.lf + p.lr
    k_us = p.m / L * (p.lr / cf - p.lf / cr)
    r_expected = x[1] * delta / (L + k_us * x[1] ** 2)
    assert x[1] == pytest.approx(v_ref, abs=0.01)
    assert x[5] == pytest.approx(r_expected, rel=0.02)


def test_tyre_forces_saturate_at_the_pacejka_peak():
    p = PlantParams.orca(Cr0=0.0, Cr2=0.0)  # no rolling resistance: Frx = 0 at D = 0
    plant = OrcaPlant(p)
    slips = np.linspace(0, 1.5, 301)
    ffy = [plant.forces([0, 1.0, 0, 0, 0, 0], (0.0, a)).Ffy for a in slips]
    assert max(ffy) == pytest.approx(p.Df, rel=1e-3)
    assert np.all(np.abs(ffy) <= p.Df + 1e-12)
    # rear: slip from the lateral velocity, and the friction ellipse under throttle
    fry = [abs(plant.forces([0, 1.0, 0, -math.tan(a), 0, 0], (0.0, 0.0)).Fry) for a in slips]
    assert max(fry) == pytest.approx(p.Dr, rel=1e-2)
    coast = plant.forces([0, 1.0, 0, -0.1, 0, 0], (0.0, 0.0))
    full = plant.forces([0, 1.0, 0, -0.1, 0, 0], (1.0, 0.0))
    assert full.Frx == pytest.approx(p.frx_traction_max)  # traction-limited
    assert abs(full.Fry) < 0.3 * abs(coast.Fry)


def test_truth_log_matches_the_plant():
    track = Track.orca()
    x0, y0, h0 = track.point_at(3.0)
    cfg = SimConfig(duration_s=2.0, x0=(x0, 1.0, y0, 0.0, h0, 0.0))
    run = simulate(cfg, TrackDriver(track).command, seed=3)
    plant = OrcaPlant()
    for k in (100, 555, 1999):
        # tyre truth at t_k is the left limit: the input of the step before
        f = plant.forces(run.x[k], run.u_applied[k - 1])
        assert run.slip_angle_rear[k] == pytest.approx(f.slip_angle_rear)
        assert run.Fry[k] == pytest.approx(f.Fry)
        assert run.Ffy[k] == pytest.approx(f.Ffy)


def test_camera_noise_drops_bursts_latency_and_outliers():
    track = Track.orca()
    x0, y0, h0 = track.point_at(0.0)
    cam = CameraConfig(latency_s=0.015, drop_prob=0.1, bursts=[(2.0, 0.5)], outlier_prob=0.02)
    cfg = SimConfig(duration_s=10.0, camera=cam, x0=(x0, 1.0, y0, 0.0, h0, 0.0))
    run = simulate(cfg, TrackDriver(track).command, seed=5)
    assert len(run.cam_t) == 1001 and np.allclose(np.diff(run.cam_t), 0.01)
    np.testing.assert_allclose(run.cam_arrival - run.cam_t, 0.015)
    burst = (run.cam_t >= 2.0) & (run.cam_t < 2.5)
    assert not run.cam_valid[burst].any()
    assert np.isnan(run.cam_z[~run.cam_valid]).all()
    assert 0.05 < 1 - run.cam_valid[~burst].mean() < 0.15
    clean = run.cam_valid & ~run.cam_outlier
    err = run.cam_z[clean] - run.x[run.truth_index(run.cam_t[clean])][:, [0, 2, 4]]
    err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(err.std(axis=0), np.sqrt([2.05e-8, 5.3e-8, 4.1e-5]), rtol=0.1)
    bad = run.cam_outlier
    out = run.cam_z[bad] - run.x[run.truth_index(run.cam_t[bad])][:, [0, 2, 4]]
    assert run.cam_outlier.sum() > 5
    assert np.all(np.hypot(out[:, 0], out[:, 1]) > 0.015)


def test_actuation_delay_shifts_the_applied_input():
    track = Track.orca()
    x0, y0, h0 = track.point_at(0.0)
    cfg = SimConfig(duration_s=2.0, actuation_delay_s=0.03, x0=(x0, 1.0, y0, 0.0, h0, 0.0))
    run = simulate(cfg, TrackDriver(track).command, seed=0)
    for i in (20, 77, 150):
        k = int(round((run.cmd_t[i] + 0.03) / run.dt))
        np.testing.assert_array_equal(run.u_applied[k], run.cmd_u[i])


def test_imu_bias_and_wheel_quantisation():
    track = Track.orca()
    x0, y0, h0 = track.point_at(0.0)
    imu = ImuConfig(rate_hz=200.0, gyro_bias_rad_s=0.05, accel_bias_mps2=(0.3, -0.2))
    wheel = WheelConfig(rate_hz=100.0, counts_per_rev=32)
    cfg = SimConfig(duration_s=5.0, imu=imu, wheel=wheel, x0=(x0, 1.0, y0, 0.0, h0, 0.0))
    run = simulate(cfg, TrackDriver(track).command, seed=2)
    assert len(run.imu_t) == 1001
    idx = run.truth_index(run.imu_t)
    gyro_err = run.imu[:, 0] - run.x[idx, 5]
    assert gyro_err.mean() == pytest.approx(0.05, abs=0.005)
    assert (run.imu[:, 1] - run.accel[idx, 0]).mean() == pytest.approx(0.3, abs=0.05)
    quantum = 2 * np.pi / 32 / 0.01
    np.testing.assert_allclose(run.wheel_omega / quantum, np.round(run.wheel_omega / quantum))
    speed = run.wheel_omega * wheel.radius_m
    assert abs(np.mean(speed) - np.mean(run.x[run.truth_index(run.wheel_t), 1])) < 0.1


def test_runs_are_reproducible_from_the_seed():
    from orca_estimator.sim.scenarios import make_scenario

    a = make_scenario("dropouts", 7, duration_s=3.0).run(7)
    b = make_scenario("dropouts", 7, duration_s=3.0).run(7)
    c = make_scenario("dropouts", 8, duration_s=3.0).run(8)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.cam_z, b.cam_z)
    assert not np.array_equal(a.x, c.x)


def test_track_projection_and_edges():
    track = Track.orca()
    assert track.length == pytest.approx(17.84, abs=0.05)
    x, y, h = track.point_at(5.0)
    p = track.project(x, y)
    assert p.s == pytest.approx(5.0, abs=1e-6) and abs(p.lateral) < 1e-9
    left = (x - 0.1 * math.sin(h), y + 0.1 * math.cos(h))
    assert track.project(*left).lateral == pytest.approx(0.1, abs=1e-3)
    assert track.on_track(*left)
    far = (x - 0.3 * math.sin(h), y + 0.3 * math.cos(h))
    assert not track.on_track(*far, hint=p.index)


def test_the_windowed_projection_is_the_full_search_near_its_hint(rng):
    """project() with a hint searches a window (a view where it does not wrap past the start
    line): near the hint it finds what the search over every segment finds."""
    track = Track.orca()
    n = len(track.xy)
    for hint in (0, 5, 19, 20, 100, n - 41, n - 40, n - 39, n - 1):
        for _ in range(20):
            s = track.s[(hint + int(rng.integers(-5, 15))) % n] + float(rng.uniform(0, 0.01))
            x, y, h = track.point_at(s % track.length)
            off = float(rng.uniform(-0.2, 0.2))
            x, y = x - off * math.sin(h), y + off * math.cos(h)
            full, near = track.project(x, y), track.project(x, y, hint)
            assert near.index == full.index
            assert (near.s, near.lateral, near.heading) == pytest.approx(
                (full.s, full.lateral, full.heading), abs=1e-12)


def test_driver_laps_the_track_on_track():
    track = Track.orca()
    x0, y0, h0 = track.point_at(0.0)
    driver = TrackDriver(track, DriverConfig(a_lat_mps2=3.0))
    run = simulate(SimConfig(duration_s=16.0, x0=(x0, 1.0, y0, 0.0, h0, 0.0)), driver.command)
    assert driver.s > track.length  # a full lap
    hint = None
    for px, py in run.x[::100][:, [0, 2]]:
        p = track.project(px, py, hint)
        hint = p.index
        assert abs(p.lateral) < track.half_width[p.index] - 0.015
