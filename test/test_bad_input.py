"""Bad input through the pipeline (no ROS): one glitch of any sensor is refused and counted,
never a reset; and a stream of every kind of bad input never raises, and never yields an
estimate that is not finite or beyond the physical bounds."""

import math

import numpy as np
import pytest

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import make_scenario

GLITCH_K = 150  # the frame at which the glitch comes


@pytest.fixture(scope="module")
def run():
    return make_scenario("limit", 2, duration_s=4.0).run(2)


def _sensors_on(params, imm: bool):
    return params.replace(**{"sensors.imu_enabled": True, "sensors.wheel_enabled": True,
                             "filter.imm_enabled": imm})


def _drive(car: CarEstimator, run, glitch: tuple[str, tuple] | None = None) -> np.ndarray:
    """The run's commands, IMU and wheel samples and frames, in time order, with `glitch`
    (which input, its values) in place of that input's sample just before frame GLITCH_K.
    Returns the published [vx, vy, yaw rate] per frame (NaN where none)."""
    out = np.full((len(run.cam_t), 3), np.nan)
    for k in range(len(run.cam_t)):
        if k > 0:
            car.on_command(run.cmd_t[k - 1], *run.cmd_u[k - 1])
        hit = glitch is not None and k == GLITCH_K
        for j in (2 * k - 1, 2 * k):
            if 0 < j < len(run.imu_t):
                values = glitch[1] if hit and glitch[0] == "imu" and j == 2 * k else run.imu[j]
                car.on_imu(run.imu_t[j], *values)
        if 0 < k <= len(run.wheel_t):
            omega = glitch[1][0] if hit and glitch[0] == "wheel" else run.wheel_omega[k - 1]
            car.on_wheel(run.wheel_t[k - 1], omega)
        z = np.asarray(glitch[1]) if hit and glitch[0] == "pose" else run.cam_z[k]
        r = car.on_pose(run.cam_t[k], z)
        if r.estimate is not None:
            out[k] = r.estimate.x[[1, 3, 5]]
    return out


@pytest.fixture(scope="module")
def clean(run) -> dict[bool, tuple[CarEstimator, np.ndarray]]:
    """The run without a glitch, per filter (False: the EKF, True: the IMM)."""
    out = {}
    for imm in (False, True):
        car = CarEstimator(_sensors_on(load_params(default_params_path()), imm))
        out[imm] = (car, _drive(car, run))
    return out


def _glitches(run) -> dict[str, tuple[str, tuple]]:
    g, ax, ay = run.imu[2 * GLITCH_K]
    x, y, yaw = run.cam_z[GLITCH_K]
    return {
        "gyro spike": ("imu", (g + 20.0, ax, ay)),
        "accelerometer knock": ("imu", (g, ax + 80.0, ay)),
        "IMU value 1e300": ("imu", (g, ax, 1e300)),
        "wheel speed 1e9": ("wheel", (1e9,)),
        "pose 1e300": ("pose", (1e300, y, yaw)),
        "yaw 1e9": ("pose", (x, y, 1e9)),
    }


@pytest.mark.parametrize("imm", [False, True], ids=["ekf", "imm"])
@pytest.mark.parametrize("name", ["gyro spike", "accelerometer knock", "IMU value 1e300",
                                  "wheel speed 1e9", "pose 1e300", "yaw 1e9"])
def test_a_single_glitch_of_any_sensor_is_refused_and_counted_never_a_reset(params, run, clean,
                                                                           imm, name):
    """One corrupted sample (a gyro spike of 20 rad/s, a knock of 80 m/s^2, a value of 1e300
    whose innovation would overflow, a pose far off the map) is refused and counted: no
    divergence, no reset, and the estimates after it are those of the clean run. Before the
    IMU's gate was on, the spike was fused, and 1e300 read as a divergence: a reset."""
    p = _sensors_on(params, imm)
    clean_car, clean_x = clean[imm]
    assert clean_car.counters.divergences == 0 and clean_car.counters.resets == 0
    car = CarEstimator(p)
    hit = _drive(car, run, _glitches(run)[name])
    c, c0 = car.counters, clean_car.counters
    assert c.divergences == 0 and c.resets == 0 and c.camera_timeouts == 0
    refused = {"imu": c.imu_rejected - c0.imu_rejected,
               "wheel": c.wheel_rejected - c0.wheel_rejected,
               "pose": (c.rejected_nonfinite + c.gated) - (c0.rejected_nonfinite + c0.gated)}
    assert refused[_glitches(run)[name][0]] == 1
    after = slice(GLITCH_K + 1, None)
    assert np.all(np.isfinite(hit[after]))
    assert np.max(np.abs(hit[after] - clean_x[after])) < 0.05  # [m/s, rad/s]


def _faulty_stream(run, rng: np.random.Generator):
    """The run's messages with every kind of bad input mixed in at random: NaN and Inf,
    values of 1e300, outliers, duplicates, frames from the past, jumps back in time, dropouts,
    a flipped yaw, a step of the marker, out-of-range, late and future commands, IMU samples
    ahead of and behind the camera, spikes, reset requests and shed and lost frames."""
    z_all = np.array(run.cam_z, float)
    t_off, flip, k = 0.0, 0, 1
    while k < len(run.cam_t):
        t, u = run.cam_t[k] + t_off, run.cmd_u[k - 1]
        q = rng.random()
        if q < 0.03:
            yield "command", (t, math.nan, 0.1)
        elif q < 0.05:
            yield "command", (t, 5.0, -3.0)
        elif q < 0.07:
            yield "command", (t - rng.uniform(0.01, 0.5), *u)
        elif q < 0.08:
            yield "command", (t + 100.0, *u)
        elif q > 0.1:
            yield "command", (run.cmd_t[k - 1] + t_off, *u)
        for j in (2 * k - 1, 2 * k):
            if j < len(run.imu_t):
                ti, (g, ax, ay), r = run.imu_t[j] + t_off, run.imu[j], rng.random()
                yield "imu", ((ti, math.nan, ax, ay) if r < 0.01
                              else (ti + rng.uniform(0.1, 2.0), g, ax, ay) if r < 0.02
                              else (ti - rng.uniform(0.05, 2.0), g, ax, ay) if r < 0.03
                              else (ti, 1e6, -1e6, 1e300) if r < 0.035
                              else (ti, g + 20.0, ax, ay) if r < 0.04
                              else (ti, g, ax, ay))
        if k - 1 < len(run.wheel_t):
            r = rng.random()
            omega = math.nan if r < 0.01 else 1e9 if r < 0.02 else run.wheel_omega[k - 1]
            yield "wheel", (run.wheel_t[k - 1] + t_off, omega)
        z, p = z_all[k].copy(), rng.random()
        if flip > 0:
            z[2], flip = z[2] + 0.5, flip - 1
        if p < 0.02:
            z[0] = math.nan
        elif p < 0.03:
            z[2] = math.inf
        elif p < 0.05:
            z[:2] += rng.normal(0.0, 0.1, 2)
        elif p < 0.055:
            z[:2] += 1e300
        elif p < 0.065:
            flip = int(rng.integers(1, 25))
        elif p < 0.07:
            yield "pose", (t, z)  # and again below: a duplicate
        elif p < 0.075:
            yield "pose", (t - rng.uniform(0.0, 0.3), z)
        elif p < 0.078:
            t_off -= rng.uniform(0.5, 3.0)
        elif p < 0.081:
            k += int(rng.integers(20, 90))
            continue
        elif p < 0.083:
            yield "shed", (t,)
            k += 1
            continue
        elif p < 0.084:
            yield "reset", ()
        elif p < 0.085:
            yield "lost", (t,)
        elif p < 0.087:
            z_all[k:, :2] += 0.01  # the tracker re-fitted its marker
        yield "pose", (t, z)
        if rng.random() < 0.02:
            yield "horizon", (10,)
        k += 1


def _finite(est) -> bool:
    return (bool(np.all(np.isfinite(est.x)) and np.all(np.isfinite(est.P)))
            and all(math.isfinite(v) for v in est.tyres))


@pytest.mark.parametrize("config", ["dnano", "dart_jetracer", "thesis"])
@pytest.mark.parametrize("sensors", [False, True], ids=["camera", "imu+wheel"])
def test_a_stream_of_every_bad_input_never_raises_nor_publishes_what_is_not_finite(
        config, sensors):
    path = f"config/{config}.yaml"
    params = load_params(path)
    if sensors:
        params = params.replace(**{"sensors.imu_enabled": True, "sensors.wheel_enabled": True})
    car = CarEstimator(params, PipelineConfig.from_params_file(path))
    run = make_scenario("limit", 5, duration_s=10.0).run(5)
    f = params.filter
    published = 0
    calls = {"command": car.on_command, "imu": car.on_imu, "wheel": car.on_wheel,
             "shed": car.on_shed_frame, "reset": car.request_reset}
    for kind, args in _faulty_stream(run, np.random.default_rng(5)):
        if kind in calls:
            calls[kind](*args)
        elif kind == "lost":
            out = car.on_lost_frame(*args)
            assert out is None or _finite(out[0])
        elif kind == "horizon":
            h = car.horizon(*args)
            assert h is None or np.all(np.isfinite(h.x))
        else:
            r = car.on_pose(*args)
            if r.estimate is not None:
                published += 1
                assert _finite(r.estimate), (args, r.event)
                vx, vy, yaw_rate = r.estimate.x[[1, 3, 5]]
                assert max(abs(vx), abs(vy)) <= f.max_speed_mps
                assert abs(yaw_rate) <= f.max_yaw_rate_rad_s
    c = car.counters
    assert published > 0.7 * len(run.cam_t)
    assert c.rejected_nonfinite > 0 and c.rejected_duplicate > 0 and c.time_jumps > 0
    assert c.commands_rejected > 0 and c.commands_clamped > 0 and c.camera_timeouts > 0
