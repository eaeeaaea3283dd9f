"""Every measurement Jacobian H against central finite differences of its measurement function
h(x): the camera pose, the gyro, the accelerometer and the rear wheel speed."""

import numpy as np
import pytest

from orca_estimator.core.model import NX, PSI, PX, PY, VX
from orca_estimator.filters.fusion_ekf import BAX, BAY, BGZ, DAX, DAY, FusionEKF
from orca_estimator.filters.thesis_ekf import CAM, ThesisEKF

SENSORS = {"sensors.imu_enabled": True, "sensors.wheel_enabled": True}
H_STEP = 1e-6


def _fd(h, x: np.ndarray) -> np.ndarray:
    """d h / d x by central differences."""
    cols = []
    for i in range(len(x)):
        d = np.zeros(len(x))
        d[i] = H_STEP * max(1.0, abs(x[i]))
        cols.append((h(x + d) - h(x - d)) / (2 * d[i]))
    return np.array(cols).T


def _states(rng, n: int) -> list[np.ndarray]:
    """Moving states (above the low-speed bound) with biases and disturbances set: the tyres
    in their linear range and saturated, forward and braking."""
    out = []
    for _ in range(n):
        x = np.zeros(NX + 5)
        x[PX], x[PY], x[PSI] = rng.uniform(-2, 2, 3)
        x[VX] = rng.uniform(0.5, 3.0)
        x[3] = rng.uniform(-0.3, 0.3)  # vy
        x[5] = rng.uniform(-4.0, 4.0)  # yaw rate
        x[DAX:] = rng.normal(0, 0.2, 5)
        out.append(x)
    return out


@pytest.fixture
def fusion(params) -> FusionEKF:
    ekf = FusionEKF(params.replace(**SENSORS))
    ekf.initialize(np.zeros(3))
    ekf.P = np.eye(ekf.nx) * 1e-4  # settled: the accelerometer's full model is used
    return ekf


def _h(ekf: FusionEKF, measure, z):
    """h(x) = z - innovation(x), with the filter's state set to x."""
    def h(x):
        ekf.x = x.copy()
        return z - measure()[1]
    return h


def test_camera_rows_select_px_py_psi(params, rng):
    ekf = ThesisEKF(params)
    x = rng.normal(size=NX)
    H = np.eye(NX)[CAM]
    np.testing.assert_allclose(_fd(lambda s: s[CAM], x), H, atol=1e-9)
    assert [int(np.argmax(r)) for r in H] == [PX, PY, PSI]
    ekf.initialize(np.zeros(3))
    ekf.x = x.copy()
    z = x[CAM] + np.array([0.01, -0.02, 0.03])
    np.testing.assert_allclose(ekf.update_pose(z).innovation, [0.01, -0.02, 0.03], atol=1e-12)


@pytest.mark.parametrize("duty,delta", [(0.3, 0.0), (0.8, 0.2), (-0.1, -0.3), (1.0, 0.35)])
def test_imu_jacobian(fusion, rng, duty, delta):
    u = np.array([duty, delta])
    z = np.array([0.1, 0.5, -0.3])
    for x in _states(rng, 8):
        fusion.x = x.copy()
        H, _, _ = fusion.imu_measurement(z, u)
        assert H.shape == (3, fusion.nx)
        fd = _fd(_h(fusion, lambda: fusion.imu_measurement(z, u), z), x)
        np.testing.assert_allclose(H, fd, rtol=1e-4, atol=1e-4)
        assert H[0, BGZ] == H[1, BAX] == H[2, BAY] == H[1, DAX] == H[2, DAY] == 1.0


def test_imu_at_start_up_is_the_gyro_alone(fusion):
    fusion.P[VX, VX] = 1.0  # velocity not yet known
    x = fusion.x.copy()
    x[5], x[BGZ] = 0.7, 0.05
    fusion.x = x
    H, e, R = fusion.imu_measurement(np.array([1.0, 9.0, 9.0]), np.zeros(2))
    assert H.shape == (1, fusion.nx) and R.shape == (1, 1)
    np.testing.assert_allclose(e, [1.0 - 0.75])
    np.testing.assert_allclose(H, _fd(_h(fusion, lambda: fusion.imu_measurement(
        np.array([1.0, 9.0, 9.0]), np.zeros(2)), np.array([1.0])), x), atol=1e-9)


@pytest.mark.parametrize("duty", [0.0, 0.4, 1.0, -0.1])
def test_wheel_jacobian(fusion, rng, duty):
    u = np.array([duty, 0.1])
    for x in _states(rng, 8):
        fusion.x = x.copy()
        H, _ = fusion.wheel_measurement(100.0, u)
        fd = _fd(_h(fusion, lambda: fusion.wheel_measurement(100.0, u), np.array([100.0])), x)
        np.testing.assert_allclose(H, fd, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("mx,my,off", [(0.022, -0.01, 0.00769), (-0.05, 0.03, -0.2)])
def test_marker_camera_jacobian_and_its_inverse(rng, mx, my, off):
    from orca_estimator.core.params import MarkerParams
    from orca_estimator.filters.camera import cog_pose, marker_measurement

    marker = MarkerParams(mx, my, off)
    z = np.array([0.3, -0.2, 2.9])
    for x in _states(rng, 6):
        _, H = marker_measurement(x, z, marker)
        fd = _fd(lambda s: z - marker_measurement(s, z, marker)[0], x)
        np.testing.assert_allclose(H, fd, rtol=1e-6, atol=1e-8)
    # cog_pose inverts h at the measured yaw: the CoG pose gives back the measured marker pose
    cog = cog_pose(z, marker)
    x = np.zeros(NX)
    x[[PX, PY, PSI]] = cog
    np.testing.assert_allclose(marker_measurement(x, z, marker)[0], 0.0, atol=1e-12)
