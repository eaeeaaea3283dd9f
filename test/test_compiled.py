"""The numba kernels (filters/compiled.py) against the plain-Python reference they replace:
the same inputs, the same outputs to rounding, for the dynamic and the kinematic model, with and
without sub-steps, the trapezoid rule and added states; and whole filter runs alike."""

import numpy as np
import pytest

from orca_estimator.core import jit
from orca_estimator.core.model import KinematicModel, SingleTrackModel

pytestmark = pytest.mark.skipif(not jit.COMPILED, reason="numba missing, or ORCA_COMPILED=0")

DART = {"vehicle.mass_kg": 1.58, "vehicle.inertia_z_kg_m2": 6.95e-3, "vehicle.lf_m": 0.0805,
        "vehicle.lr_m": 0.093, "tyres.cornering_stiffness_front_n_per_rad": 39.2,
        "tyres.cornering_stiffness_rear_n_per_rad": 49.1, "tyres.saturation_force_front_n": 6.6,
        "tyres.saturation_force_rear_n": 5.2, "motor.cm0_n": 24.3, "motor.c0_n": 1.27,
        "motor.frx_max_n": 10.8, "motor.cm1_n_s_per_m": 4.8, "motor.duty_deadzone": 0.16,
        "motor.drive_share_front": 0.54, "limits.steering_offset_rad": 0.008}


def states(rng, k):
    x = np.zeros((k, 6))
    x[:, 0], x[:, 2] = rng.uniform(-2, 2, k), rng.uniform(-2, 2, k)
    x[:, 1] = rng.uniform(-0.5, 3.0, k)  # through the low-speed band and reversing
    x[:, 3] = rng.uniform(-0.4, 0.4, k)
    x[:, 4] = rng.uniform(-4, 4, k)
    x[:, 5] = rng.uniform(-6, 6, k)
    return x


@pytest.fixture(params=["dnano", "dart", "dart, Fiala tyres"])
def car(request, params):
    if request.param == "dnano":
        return params
    law = "fiala" if "Fiala" in request.param else "linear_saturated"
    return params.replace(**DART, **{"tyres.lateral_force_law": law})


@pytest.mark.parametrize("model_cls", [SingleTrackModel, KinematicModel])
@pytest.mark.parametrize("substeps, trapezoid", [(1, False), (3, False), (2, True)])
def test_the_step_and_its_jacobian_are_the_models(car, model_cls, substeps, trapezoid):
    from orca_estimator.filters import compiled

    model = model_cls(car)
    rng = np.random.default_rng(1)
    for x in states(rng, 200):
        u = np.array([rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)])
        F_ref = np.eye(6)
        x_ref = model.step_jacobian_into(x, u, 0.01, substeps, F_ref, trapezoid)
        x_c, F_c = compiled.step_jacobian(model.constants, model.kinematic, x, u[0], u[1],
                                          0.01 / substeps, substeps, trapezoid)
        np.testing.assert_allclose(x_c, x_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(F_c, F_ref, rtol=1e-11, atol=1e-13)


def test_the_camera_update_is_kalman_updates(monkeypatch):
    from orca_estimator.filters import kalman

    rng = np.random.default_rng(2)
    R = np.diag([1e-6, 2e-6, 1e-5])
    for _ in range(100):
        A = rng.normal(size=(6, 6))
        P = A @ A.T * 1e-3 + np.eye(6) * 1e-6
        x, e = rng.normal(size=6), rng.normal(size=3) * 1e-3
        gate = kalman.Gate(1e9, 5)
        got = kalman.kalman_update(x, P, e, R, slice(0, 5, 2), gate)
        with monkeypatch.context() as m:  # the plain path: the same call, the kernels off
            m.setattr(jit, "COMPILED", False)
            ref = kalman.kalman_update(x, P, e, R, slice(0, 5, 2), gate)
        assert got[3] == ref[3]
        assert got[2] == pytest.approx(ref[2], rel=1e-12)
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got[1], ref[1], rtol=1e-10, atol=1e-18)
    # an S that is not positive definite: DIVERGED, the state untouched, both ways
    bad = -np.eye(6)
    x = np.zeros(6)
    out = kalman.kalman_update(x, bad, np.ones(3) * 1e-3, R, slice(0, 5, 2), None)
    assert out[3] is kalman.UpdateStatus.DIVERGED and out[0] is x


def test_a_frames_input_pieces_predict_as_one_call_or_many(car, monkeypatch):
    """ThesisEKF.predict_segments (one kernel call for the pieces of input between two
    measurements) against predict() piece by piece, compiled and plain: nominal frames, a
    piece of zero length, and a dropout cut into chunks."""
    from orca_estimator.filters.thesis_ekf import ThesisEKF

    rng = np.random.default_rng(7)
    ekf = ThesisEKF(car)
    for x in states(rng, 100):
        A = rng.normal(size=(6, 6))
        P = A @ A.T * 1e-4 + np.eye(6) * 1e-6
        segments = [((rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)), dt)
                    for dt in rng.choice([0.0, 0.0031, 0.0069, 0.01, 0.0100001, 0.047],
                                         size=int(rng.integers(2, 5)))]
        ekf.x, ekf.P = x.copy(), P.copy()
        ekf.predict_segments(segments)
        got = ekf.x.copy(), ekf.P.copy()
        for compiled_on in (True, False):
            ekf.x, ekf.P = x.copy(), P.copy()
            with monkeypatch.context() as m:
                m.setattr(jit, "COMPILED", compiled_on)
                for u, dt in segments:
                    ekf.predict(np.asarray(u, float), dt)
            np.testing.assert_allclose(got[0], ekf.x, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(got[1], ekf.P, rtol=1e-10, atol=1e-18)
            if compiled_on:  # the same kernel, the same order of operations: equal
                assert np.array_equal(got[0], ekf.x) and np.array_equal(got[1], ekf.P)


def _state_near_the_wrap(rng, yaws):
    """A random state whose yaw is near one of `yaws`, and a random covariance."""
    A = rng.normal(size=(6, 6))
    P = A @ A.T * 1e-4 + np.eye(6) * 1e-6
    x = states(rng, 1)[0]
    x[4] = rng.choice(yaws) + rng.normal(0, 0.01)
    return x, P


def _pose_of(rng, x, jump, wraps):
    """A camera pose of state x with noise, x shifted by `jump` [m], the yaw by one of `wraps`."""
    return np.array([x[0] + jump + rng.normal(0, 2e-3), x[2] + rng.normal(0, 2e-3),
                     x[4] + rng.choice(wraps) + rng.normal(0, 0.02)])


def test_the_pose_update_is_the_filters_across_the_yaw_wrap(params, monkeypatch):
    """ThesisEKF.update_pose through compiled.camera_pose_fuse (the innovation formed in the
    kernel, the yaw's wrapped there) against the plain path, with yaws either side of +-pi."""
    from orca_estimator.filters.thesis_ekf import ThesisEKF

    rng = np.random.default_rng(5)
    ekf = ThesisEKF(params)
    seen = set()
    for _ in range(200):
        x, P = _state_near_the_wrap(rng, [np.pi, -np.pi, 0.0, 7.0])
        jump = rng.choice([0.0, 0.05])  # some far beyond the gate
        z = _pose_of(rng, x, jump, [0.0, 2 * np.pi, -2 * np.pi])
        out = []
        for compiled_on in (True, False):
            ekf.x, ekf.P = x.copy(), P.copy()
            ekf.camera_gate.clear()
            with monkeypatch.context() as m:
                m.setattr(jit, "COMPILED", compiled_on)
                up = ekf.update_pose(z)
            out.append((up, ekf.x.copy(), ekf.P.copy()))
        (got, x_c, P_c), (ref, x_r, P_r) = out
        assert got.status == ref.status
        seen.add(got.status)
        np.testing.assert_allclose(got.innovation, ref.innovation, rtol=0, atol=1e-15)
        assert got.nis == pytest.approx(ref.nis, rel=1e-12)
        np.testing.assert_allclose(x_c, x_r, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(P_c, P_r, rtol=1e-10, atol=1e-18)
    assert len(seen) == 2  # both admitted and gated frames were compared


def test_a_camera_frames_predict_and_update_are_one_kernel_call(car, monkeypatch):
    """ThesisEKF.advance_pose (compiled.predict_pose_fuse: the input's pieces and the pose
    update in one call) against predict_segments then update_pose, compiled and plain: frames
    admitted and gated, across the yaw wrap, with one, two or no pieces of input."""
    from orca_estimator.filters.thesis_ekf import ThesisEKF

    rng = np.random.default_rng(11)
    ekf = ThesisEKF(car)
    seen = set()
    for _ in range(150):
        x, P = _state_near_the_wrap(rng, [np.pi, -np.pi, 0.0])
        segments = [((rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)), dt)
                    for dt in rng.choice([0.004, 0.006, 0.01], size=int(rng.integers(0, 3)))]
        jump = rng.choice([0.0, 0.08])  # some far beyond the gate
        z = _pose_of(rng, x, jump, [0.0, 2 * np.pi])
        out = []
        for fused, compiled_on in ((True, True), (False, True), (False, False)):
            ekf.x, ekf.P = x.copy(), P.copy()
            ekf.camera_gate.clear()
            with monkeypatch.context() as m:
                m.setattr(jit, "COMPILED", compiled_on)
                if fused:
                    up = ekf.advance_pose(segments, z)
                else:
                    ekf.predict_segments(segments)
                    up = ekf.update_pose(z)
            out.append((up, ekf.x.copy(), ekf.P.copy()))
        got, x_c, P_c = out[0]
        seen.add(got.status)
        for ref, x_r, P_r in out[1:]:
            assert got.status == ref.status
            np.testing.assert_allclose(got.innovation, ref.innovation, rtol=0, atol=1e-12)
            assert got.nis == pytest.approx(ref.nis, rel=1e-9)
            np.testing.assert_allclose(x_c, x_r, rtol=1e-12, atol=1e-13)
            np.testing.assert_allclose(P_c, P_r, rtol=1e-10, atol=1e-18)
    assert len(seen) == 2  # both admitted and gated frames were compared


@pytest.mark.parametrize("extra", [{"sensors.imu_enabled": True},
                                   {"sensors.imu_enabled": True, "sensors.wheel_enabled": True,
                                    "noise.disturbance_yaw_accel_std_rad_s2": 5.0}])
def test_a_fused_filters_sample_and_frame_are_one_kernel_call_each(car, extra, monkeypatch):
    """FusionEKF.advance_sensor for an IMU sample (compiled.augmented_imu_fuse) and a wheel
    speed (augmented_wheel_fuse), and advance_pose for a frame (augmented_pose_fuse), against
    predict_segments then the update, compiled and plain: samples admitted and gated, the
    gyro's row alone while the velocity is uncertain, frames across the yaw wrap, with one
    piece of input, none, or two (the filter's own path)."""
    from orca_estimator.filters.fusion_ekf import FusionEKF
    from orca_estimator.filters.kalman import IMU, WHEEL

    rng = np.random.default_rng(13)
    ekf = FusionEKF(car.replace(**extra, **{"sensors.gate_chi2": 16.0}))  # a gate to test
    nx = ekf.nx
    kinds = (IMU, WHEEL, "camera") if ekf.wheel_enabled else (IMU, "camera")
    seen = set()
    for _ in range(120):
        x6, P6 = _state_near_the_wrap(rng, [np.pi, -np.pi, 0.0])
        x = np.r_[x6, rng.normal(0, 0.2, nx - 6)]
        P = np.eye(nx) * 1e-3
        P[:6, :6] = P6
        if rng.random() < 0.2:  # the velocity not known yet: the gyro alone
            P[1, 1] = P[3, 3] = 10.0
        u = (rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35))
        segments = [(u, dt) for dt in rng.choice([0.004, 0.005, 0.01],
                                                 size=int(rng.choice([1, 1, 1, 0, 2])))]
        imu = (rng.normal(x[5], rng.choice([0.05, 20.0])), rng.normal(0, 2), rng.normal(0, 2))
        wheel = (rng.normal(x[1] / ekf._radius, rng.choice([0.5, 200.0])),)
        z = _pose_of(rng, x6, rng.choice([0.0, 0.08]), [0.0, 2 * np.pi])
        for kind in kinds:
            sample = imu if kind == IMU else wheel
            out = []
            for fused, compiled_on in ((True, True), (False, True), (False, False)):
                ekf.x, ekf.P = x.copy(), P.copy()
                ekf.camera_gate.clear()
                ekf.sensor_gate.in_a_row, ekf.wheel_kappa = 0, None
                with monkeypatch.context() as m:
                    m.setattr(jit, "COMPILED", compiled_on)
                    if fused:
                        up = (ekf.advance_pose(segments, z) if kind == "camera"
                              else ekf.advance_sensor(segments, kind, sample, np.asarray(u)))
                    else:
                        ekf.predict_segments(segments)
                        up = (ekf.update_pose(z) if kind == "camera"
                              else ekf.update_sensor(kind, sample, np.asarray(u)))
                out.append((up, ekf.x.copy(), ekf.P.copy(), ekf.wheel_kappa))
            got, x_c, P_c, kappa = out[0]
            seen.add((kind, got.status, len(segments) == 1))
            for (ref, x_r, P_r, kappa_r), plain in zip(out[1:], (False, True)):
                assert got.status == ref.status
                assert (kappa is None and kappa_r is None) or kappa == pytest.approx(kappa_r,
                                                                                     rel=1e-9)
                if kind == "camera":
                    np.testing.assert_allclose(got.innovation, ref.innovation, rtol=0, atol=1e-12)
                assert got.nis == pytest.approx(ref.nis, rel=1e-9)
                np.testing.assert_allclose(x_c, x_r, rtol=1e-12, atol=1e-13)
                # the plain path sums in another order: an entry that cancels keeps less
                atol = 1e-12 * np.abs(P_r).max() if plain else 1e-18
                np.testing.assert_allclose(P_c, P_r, rtol=1e-10, atol=atol)
    from orca_estimator.core.estimate import UpdateStatus as S
    for kind in kinds:  # admitted and gated, by the kernel and not
        assert {(kind, s, one) for s in (S.ACCEPTED, S.GATED) for one in (True, False)} <= seen


def test_every_cars_constants_share_one_record_type(car, params):
    """numba's dispatcher knows a record array by its dtype object: the constants of any car
    are records of one dtype, so a second car's filter calls the kernel compiled for the
    first (no new signature) at the first's speed."""
    from orca_estimator.filters import compiled

    first = SingleTrackModel(params).constants_record
    other = SingleTrackModel(car).constants_record
    assert other.dtype is first.dtype
    compiled.tyre_forces(first, 1.0, 0.1, 0.5, 0.3, 0.1)
    n = len(compiled.tyre_forces.signatures)
    compiled.tyre_forces(other, 1.0, 0.1, 0.5, 0.3, 0.1)
    assert len(compiled.tyre_forces.signatures) == n


def test_the_tyre_forces_are_the_models(car, monkeypatch):
    from orca_estimator.filters.thesis_ekf import tyre_forces

    model = SingleTrackModel(car)
    rng = np.random.default_rng(6)
    for x in states(rng, 300):
        u = np.array([rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)])
        got = tyre_forces(model, x, u)
        with monkeypatch.context() as m:
            m.setattr(jit, "COMPILED", False)
            ref = tyre_forces(model, x, u)
        np.testing.assert_allclose(list(got), list(ref),
                                   rtol=1e-13, atol=1e-15)


def test_the_checked_tyre_forces_are_the_forces_and_find_every_non_finite_number(car,
                                                                                 monkeypatch):
    """checked_tyre_forces, the estimate's forces and its finiteness in one call: the forces
    are tyre_forces' to the bit, and a NaN or Inf anywhere in x or P is found (the pipeline
    then takes the estimate for a divergence); without the kernels, None (not checked)."""
    from orca_estimator.filters.thesis_ekf import checked_tyre_forces, tyre_forces

    model = SingleTrackModel(car)
    rng = np.random.default_rng(8)
    for x in states(rng, 100):
        u = np.array([rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)])
        A = rng.normal(size=(6, 6))
        P = A @ A.T * 1e-3
        forces, finite = checked_tyre_forces(model, x, P, u)
        assert forces == tyre_forces(model, x, u) and finite is True
        for bad in (np.nan, np.inf, -np.inf):
            xb, Pb = x.copy(), P.copy()
            if rng.random() < 0.5:
                xb[rng.integers(0, 6)] = bad
            else:
                Pb[rng.integers(0, 6), rng.integers(0, 6)] = bad
            assert checked_tyre_forces(model, xb, Pb, u)[1] is False
    with monkeypatch.context() as m:
        m.setattr(jit, "COMPILED", False)
        assert checked_tyre_forces(model, x, P, u)[1] is None


@pytest.mark.parametrize("rows", [1, 3])
def test_the_dense_update_is_kalman_updates(monkeypatch, rows):
    """A dense H: the IMU (three rows, or the gyro alone), the wheel, a marker off the CoG."""
    from orca_estimator.filters import kalman

    rng = np.random.default_rng(3)
    for _ in range(100):
        A = rng.normal(size=(11, 11))
        P = A @ A.T * 1e-3 + np.eye(11) * 1e-6
        H = rng.normal(size=(rows, 11))
        R = np.diag(rng.uniform(1e-4, 1e-2, rows))
        x, e = rng.normal(size=11), rng.normal(size=rows) * 0.1
        gate = kalman.Gate(30.0, 5)
        got = kalman.kalman_update(x, P, e, R, H, gate)
        with monkeypatch.context() as m:
            m.setattr(jit, "COMPILED", False)
            ref = kalman.kalman_update(x, P, e, R, H, kalman.Gate(30.0, 5))
        assert got[3] == ref[3]
        assert got[2] == pytest.approx(ref[2], rel=1e-10)
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(got[1], ref[1], rtol=1e-9, atol=1e-16)
    assert {kalman.kalman_update(x, P, e * 100, R, H, kalman.Gate(30.0, 5))[3]} == {
        kalman.UpdateStatus.GATED}
    # S singular: DIVERGED, the state untouched
    out = kalman.kalman_update(x, np.zeros((11, 11)), e, np.zeros((rows, rows)), H, None)
    assert out[3] is kalman.UpdateStatus.DIVERGED


CASES = {
    "camera": {},
    "imu+wheel": {"sensors.imu_enabled": True, "sensors.wheel_enabled": True},
    "fiala tyres": {"tyres.lateral_force_law": "fiala"},
    "imm, wobble, disturbances": {
        "filter.imm_enabled": True, "marker.wobble_std_m": 1e-3, "marker.wobble_std_rad": 0.01,
        "marker.wobble_frequency_hz": 15.0, "marker.wobble_damping": 0.15,
        "noise.disturbance_yaw_accel_std_rad_s2": 20.0,
        "noise.disturbance_accel_y_std_mps2": 1.0, "filter.substeps": 2},
}


@pytest.mark.parametrize("case", CASES)
def test_a_whole_run_is_the_plain_pythons(params, case, monkeypatch):
    """The pipeline over a simulated run at the limit, kernels on and off (jit.COMPILED, read
    at call time)."""
    from orca_estimator.eval.evaluation import run_estimator
    from orca_estimator.filters.factory import make_ekf
    from orca_estimator.sim.scenarios import make_scenario

    p = params.replace(**CASES[case])
    run = make_scenario("limit", 3, duration_s=6.0).run(3)
    on = run_estimator(make_ekf(p), run)
    monkeypatch.setattr(jit, "COMPILED", False)
    off = run_estimator(make_ekf(p), run)
    np.testing.assert_allclose(on.x, off.x, rtol=1e-8, atol=1e-10)


def test_where_numba_cannot_compile_the_filters_run_as_plain_python(params, monkeypatch):
    from orca_estimator.filters import compiled
    from orca_estimator.pipeline import CarEstimator

    def fail():
        raise RuntimeError("no such numba feature")

    monkeypatch.setattr(compiled, "_warm", False)
    monkeypatch.setattr(compiled, "_compile_all", fail)
    monkeypatch.setattr(jit, "COMPILED", True)
    with pytest.warns(RuntimeWarning, match="plain Python"):
        car = CarEstimator(params)
    assert jit.COMPILED is False
    car.on_command(0.0, 0.2, 0.0)
    for k in range(5):
        res = car.on_pose(0.01 * k, np.array([0.01 * k, 0.0, 0.0]))
    assert res.estimate is not None and np.all(np.isfinite(res.estimate.x))


@pytest.mark.parametrize("model_cls", [SingleTrackModel, KinematicModel])
def test_the_horizon_is_predict_horizons(car, model_cls, monkeypatch):
    """predict_horizon's kernel: with the command held or a plan, sub-steps, and the
    disturbances decaying along it."""
    from orca_estimator.filters.horizon import predict_horizon
    from orca_estimator.filters.kalman import Disturbance

    model = model_cls(car)
    rng = np.random.default_rng(3)
    for x in states(rng, 40):
        u = (rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35))
        plan = [(rng.uniform(0.0, 1.0), rng.uniform(-0.3, 0.3)) for _ in range(10)]
        d = Disturbance(rng.normal(), rng.normal(), rng.normal(0, 5), 0.5, 0.3)
        for kwargs in ({}, {"disturbance": d}, {"disturbance": d, "inputs": plan}):
            for substeps in (1, 2):
                got = predict_horizon(model, x, 1.0, u, 10, 0.01, substeps, **kwargs)
                monkeypatch.setattr(jit, "COMPILED", False)
                ref = predict_horizon(model, x, 1.0, u, 10, 0.01, substeps, **kwargs)
                monkeypatch.setattr(jit, "COMPILED", True)
                np.testing.assert_allclose(got.x, ref.x, rtol=1e-12, atol=1e-13)
                np.testing.assert_allclose(got.slip_angle_front, ref.slip_angle_front,
                                           rtol=1e-12, atol=1e-14)
                np.testing.assert_allclose(got.slip_angle_rear, ref.slip_angle_rear,
                                           rtol=1e-12, atol=1e-14)
                np.testing.assert_array_equal(got.t, ref.t)
                assert got.u == ref.u
    assert predict_horizon(model, x, 0.0, u, 0, 0.01).x.shape == (1, 6)


def test_the_imu_measurement_is_the_filters(car):
    """FusionEKF.imu_measurement's kernel: both models, the start-up branch (gyro alone) and
    the low-speed stand-in (no velocity rows)."""
    from orca_estimator.filters import compiled
    from orca_estimator.filters.fusion_ekf import FusionEKF

    ekf = FusionEKF(car.replace(**{"sensors.imu_enabled": True}))
    rng = np.random.default_rng(4)
    seen = set()
    for model_cls in (SingleTrackModel, KinematicModel):
        ekf.model = m = model_cls(car)
        for x6 in states(rng, 100):
            x = np.r_[x6, rng.normal(0, 0.3, 5)]
            P = np.eye(11) * rng.choice([1e-4, 10.0])
            ekf.x, ekf.P = x, P
            z = np.array([rng.normal(), rng.normal(0, 3), rng.normal(0, 3)])
            u = np.array([rng.uniform(-0.1, 1.0), rng.uniform(-0.35, 0.35)])
            H_ref, e_ref, _ = ekf.imu_measurement(z, u)
            H, e = np.full((3, 11), np.nan), np.full(3, np.nan)
            rows = compiled.imu_measurement(m.constants_record, m.kinematic, x, P, z[0], z[1],
                                            z[2], u[0], u[1], ekf._accel_var_max, H, e)
            H, e = H[:rows], e[:rows]
            np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(e, e_ref, rtol=1e-12, atol=1e-13)
            seen.add((len(e), bool(np.any(H[1:, 1]))))
    assert seen == {(1, False), (3, False), (3, True)}


def test_the_health_check_and_the_finite_sum_are_numpys(monkeypatch):
    """compiled.positive_definite against kalman.positive_definite's numpy path (a Cholesky
    factor exists), on covariances that are positive definite, singular, indefinite, slightly
    asymmetric, or hold NaN or Inf, and states with NaN; compiled.finite_sum against numpy's
    sums."""
    from orca_estimator.filters import compiled, kalman

    rng = np.random.default_rng(9)
    cases = []
    for n in (6, 9, 11):
        for _ in range(60):
            A = rng.normal(size=(n, n))
            P = A @ A.T + np.eye(n) * rng.choice([1e-9, 1e-3, 1.0])
            kind = rng.integers(0, 6)
            if kind == 1:  # indefinite
                P[0, 0] = -abs(P[0, 0])
            elif kind == 2:  # singular by a wide margin: a repeated row and column
                P[1], P[:, 1] = P[0], P[:, 0]
                P[1, 1] = P[0, 0] - 1.0
            elif kind == 3:
                P[2, 3] += 1e-9  # asymmetric by a little
            elif kind == 4:
                P[rng.integers(0, n), rng.integers(0, n)] = rng.choice([np.nan, np.inf])
            x = rng.normal(size=n)
            if kind == 5:
                x[rng.integers(0, n)] = np.nan
            cases.append((x, P))
    seen = set()
    for x, P in cases:
        got = kalman.positive_definite(x, P)
        with monkeypatch.context() as m:
            m.setattr(jit, "COMPILED", False)
            ref = kalman.positive_definite(x, P)
        assert got == ref
        seen.add(got)
        s = compiled.finite_sum(x, P)
        r = float(x.sum()) + float(P.sum())
        assert np.isfinite(s) == np.isfinite(r)
        if np.isfinite(r):
            assert s == pytest.approx(r, rel=1e-9, abs=1e-9 * np.abs(P).sum())
    assert seen == {True, False}


def _full_loops(A, B):
    """A @ B by every term in order, zeros included: what the kernels' products must equal."""
    C = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            for c in range(B.shape[1]):
                C[i, c] += A[i, j] * B[j, c]
    return C


def test_the_products_that_skip_zeros_are_the_full_loops_to_the_bit():
    from orca_estimator.filters import compiled

    rng = np.random.default_rng(7)
    for n in (6, 11, 12):
        F = np.eye(n) + rng.normal(0, 0.05, (n, n)) * (rng.random((n, n)) < 0.3)
        A = rng.normal(size=(n, n))
        P = A @ A.T
        H = np.zeros((3, n))
        H[0, 5], H[1, [1, 3, 5]], H[2, [1, 3, 7 % n]] = 1.0, rng.normal(size=3), rng.normal(size=3)
        F[2, 2] = -0.0  # a signed zero is a zero too
        assert np.array_equal(compiled.mat_mul(F, P), _full_loops(F, P))
        assert np.array_equal(compiled.mat_mul_t(P, H), _full_loops(P, H.T))
        assert np.array_equal(compiled.sandwich(F, P), _full_loops(_full_loops(F, P), F.T))
        np.testing.assert_allclose(compiled.sandwich(F, P), F @ P @ F.T, rtol=1e-12, atol=1e-12)
