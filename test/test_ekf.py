"""The thesis EKF: convergence, consistency of P, yaw wrap, low speed and bad input."""

import copy
import math

import numpy as np
import pytest
from helpers import model_trajectory, run_filter

from orca_estimator.core.angles import YawUnwrapper, wrap
from orca_estimator.core.estimate import UpdateStatus
from orca_estimator.filters.thesis_ekf import ThesisEKF


def test_converges_from_a_wrong_initial_state(params, model, rng):
    _t, X, U, Z = model_trajectory(model, 20.0, rng, x0=[0.0, 1.8, 0.0, 0.1, 0.0, 2.0])
    ekf = ThesisEKF(params)
    est = run_filter(ekf, Z, U)
    x = np.array([e.x for e in est])
    # It starts at rest (vx 0 against a true 1.8 m/s) ...
    assert abs(x[0, 1] - X[0, 1]) > 1.5
    # ... and after 2 s tracks the model's own trajectory closely.
    err = x[200:] - X[200:]
    err[:, 4] = [wrap(a) for a in err[:, 4]]
    rmse = np.sqrt(np.mean(err**2, axis=0))
    assert rmse[1] < 0.01, rmse  # vx [m/s]
    assert rmse[3] < 0.01, rmse  # vy [m/s]
    assert rmse[5] < 0.15, rmse  # yaw rate [rad/s]
    assert math.hypot(rmse[0], rmse[2]) < 3e-4
    assert all(e.status is UpdateStatus.ACCEPTED for e in est[100:])


def test_slip_angles_track_the_model_truth(params, model, rng):
    _t, X, U, Z = model_trajectory(model, 15.0, rng)
    est = run_filter(ThesisEKF(params), Z, U)
    err = [e.tyres.slip_angle_rear - model.tyre_forces(X[k], U[k - 1]).slip_angle_rear
           for k, e in enumerate(est) if k >= 200]
    assert math.degrees(np.sqrt(np.mean(np.square(err)))) < 0.5


def test_covariance_stays_symmetric_positive_definite_over_a_long_run(params, model, rng):
    _t, _X, U, Z = model_trajectory(model, 120.0, rng)
    Z[rng.random(len(Z)) < 0.05] = np.nan  # and some lost frames
    Z[3000:3100] = np.nan  # a 1 s dropout
    ekf = ThesisEKF(params)
    worst_asym = 0.0
    for k in range(len(Z)):
        z = None if np.isnan(Z[k, 0]) else Z[k]
        ekf.step(z, U[k - 1] if k else U[0], 0.01 if k else 0.0)
        P = ekf.P
        worst_asym = max(worst_asym, float(np.max(np.abs(P - P.T)) / np.max(np.abs(P))))
        if k % 50 == 0:
            assert np.all(np.linalg.eigvalsh(P) > 0.0), k
    assert worst_asym < 1e-12  # rounding only; each update re-symmetrises
    assert ekf.healthy()


def test_yaw_measurement_across_the_pi_wrap(params, model, rng):
    # A car circling: the camera yaw wraps from +pi to -pi every lap.
    n = 1500
    U = np.tile([0.35, 0.3], (n, 1))
    _t, X, U, Z = model_trajectory(model, n * 0.01, rng, x0=[0, 1.2, 0, 0, 3.0, 0], inputs=U)
    wraps = np.sum(np.abs(np.diff(Z[:, 2])) > math.pi)
    assert wraps >= 2
    est = run_filter(ThesisEKF(params), Z, U)
    psi = np.array([e.x[4] for e in est])
    assert np.max(np.abs(np.diff(psi))) < 0.1  # the estimate is continuous (unwrapped)
    assert all(abs(e.innovation[2]) < 0.05 for e in est[1:])  # innovations are wrapped
    assert all(-math.pi <= e.yaw < math.pi for e in est)
    r = np.array([e.x[5] for e in est])
    assert np.max(np.abs(r[200:] - X[200:, 5])) < 0.5  # no spike at the wrap


def test_yaw_unwrapper_follows_phase_jumps():
    unwrap = YawUnwrapper()
    angles = np.linspace(0, 6 * math.pi, 500)
    out = [unwrap(wrap(a)) for a in angles]
    np.testing.assert_allclose(out, angles, atol=1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_measurement_is_rejected_and_leaves_the_state_unchanged(params, bad):
    ekf = ThesisEKF(params)
    ekf.step(np.array([0.0, 0.0, 0.0]), np.zeros(2), 0.0)
    ekf.step(np.array([0.01, 0.0, 0.0]), np.array([0.3, 0.0]), 0.01)
    x, P = ekf.x.copy(), ekf.P.copy()
    for z in ([bad, 0.0, 0.0], [0.0, bad, 0.0], [0.0, 0.0, bad]):
        assert ekf.update_pose(np.array(z)).status is UpdateStatus.REJECTED_NONFINITE
        np.testing.assert_array_equal(ekf.x, x)
        np.testing.assert_array_equal(ekf.P, P)
    # Through step(), a bad frame counts as a lost one: prediction only, no NaN anywhere.
    e = ekf.step(np.array([bad, 0.0, 0.0]), np.array([0.3, 0.0]), 0.01)
    assert e.status is UpdateStatus.REJECTED_NONFINITE
    assert np.all(np.isfinite(e.x)) and np.all(np.isfinite(e.P))


def test_first_frame_nan_does_not_initialise(params):
    ekf = ThesisEKF(params)
    e = ekf.step(np.array([math.nan, 0, 0]), np.zeros(2), 0.0)
    assert e.status is UpdateStatus.REJECTED_NONFINITE and not ekf.initialized
    assert np.all(np.isfinite(e.x))


def test_standing_still_and_creeping_stay_finite_and_small(params, model, rng):
    # Parked for 5 s, then creeping forwards and backwards around zero speed.
    n = 1500
    t = np.arange(n) * 0.01
    U = np.zeros((n, 2))
    U[500:, 0] = 0.15 * np.sin(2 * np.pi * 0.3 * t[500:])
    U[500:, 1] = 0.3
    t, X, U, Z = model_trajectory(model, n * 0.01, rng, x0=[0.2, 0.0, 0.1, 0, 1.0, 0], inputs=U)
    est = run_filter(ThesisEKF(params), Z, U)
    x = np.array([e.x for e in est])
    tyres = np.array([[e.tyres.slip_angle_front, e.tyres.slip_angle_rear, e.tyres.Fry]
                      for e in est])
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(tyres))
    assert np.max(np.abs(x[100:500, 1])) < 0.02  # parked: speed estimate stays near zero
    assert np.max(np.abs(x[100:, 1] - X[100:, 1])) < 0.05


def test_gate_rejects_an_outlier(params, model, rng):
    p = params.replace(**{"filter.gate_chi2": 50.0})
    _t, _X, U, Z = model_trajectory(model, 5.0, rng)
    Z[300, 0] += 0.03  # 3 cm off
    est = run_filter(ThesisEKF(p), Z, U)
    assert est[300].status is UpdateStatus.GATED and est[300].nis > 50.0
    assert sum(e.status is UpdateStatus.GATED for e in est) == 1


def test_a_gap_is_predicted_across(params, model, rng):
    _t, X, U, Z = model_trajectory(model, 6.0, rng)
    ekf = ThesisEKF(params.replace(**{"filter.gate_chi2": 0.0}))
    run_filter(ekf, Z[:300], U[:300])
    # 0.3 s without frames, then one frame: a single predict over dt = 0.3 s.
    e = ekf.step(Z[330], U[299], 0.3)
    assert e.status is UpdateStatus.ACCEPTED
    assert abs(e.x[1] - X[330, 1]) < 0.05


def test_after_a_long_gap_the_frames_are_taken_back_at_once(params, model, rng):
    _t, X, U, Z = model_trajectory(model, 6.0, rng)
    ekf = ThesisEKF(params)
    run_filter(ekf, Z[:200], U[:200])
    # a 1 s dropout: the prediction is cm off, and its covariance, grown chunk by chunk of Ts
    # (the velocity noise of each chunk moving the position of the next), says so
    statuses = [ekf.step(Z[300], U[199], 1.0).status]
    statuses += [ekf.step(Z[k], U[k - 1], 0.01).status for k in range(301, 330)]
    assert all(s is UpdateStatus.ACCEPTED for s in statuses), statuses
    assert np.hypot(ekf.x[0] - X[329, 0], ekf.x[2] - X[329, 2]) < 2e-3


def test_a_marker_off_the_cog_is_taken_out_by_the_measurement_model(params):
    """The camera measures a marker 3 cm ahead of and 1 cm right of the CoG, and a yaw 0.05 rad
    off the car's axis: told where the marker is, the filter estimates the CoG as well as with a
    camera at the CoG; not told, its position is off by the lever arm."""
    from orca_estimator.eval.evaluation import run_estimator, state_errors
    from orca_estimator.sim.scenarios import make_scenario

    run = make_scenario("nominal", 2, duration_s=6.0).run(2)
    mx, my, off = 0.03, -0.01, 0.05
    psi = run.cam_z[:, 2]  # the car's yaw as the camera sees it
    marked = np.column_stack([run.cam_z[:, 0] + np.cos(psi) * mx - np.sin(psi) * my,
                              run.cam_z[:, 1] + np.sin(psi) * mx + np.cos(psi) * my,
                              psi - off])

    def pos_rmse(p, z):
        r = copy.copy(run)
        r.cam_z = z
        err = state_errors(run_estimator(ThesisEKF(p), r), run)[100:]
        return float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 2] ** 2)))

    told = params.replace(**{"marker.x_m": mx, "marker.y_m": my, "marker.yaw_offset_rad": off})
    at_cog = pos_rmse(params, run.cam_z)
    assert pos_rmse(told, marked) < 1.2 * at_cog + 1e-4
    assert pos_rmse(params, marked) > 0.02  # untold: about the 3.2 cm lever arm


STEP_M = 0.02


@pytest.mark.parametrize("kind", ["thesis", "imm", "marker off the CoG"])
def test_a_step_of_the_pose_moves_the_position_and_keeps_the_velocity(params, model, rng, kind):
    """The motion-capture system re-fits its marker: from one frame on, every pose is 1 cm to
    the side. Two refused frames that differ only as the motion does: the pose moves to the new
    level once (STEPPED), and vy stays right. Fused as motion, the step becomes a burst of vy."""
    from orca_estimator.filters.imm import IMMFilter

    _t, X, U, Z = model_trajectory(model, 5.0, rng)
    p = params
    if kind == "imm":
        p = params.replace(**{"filter.imm_enabled": True, "filter.imm_sigma_accel_x_mps2": 0.5,
                              "filter.imm_sigma_accel_y_mps2": 0.5,
                              "filter.imm_sigma_yaw_accel_rad_s2": 2.0})
    if kind == "marker off the CoG":
        p = params.replace(**{"marker.x_m": 0.02, "marker.y_m": -0.01})
        c, s = np.cos(Z[:, 2]), np.sin(Z[:, 2])
        Z = np.column_stack([Z[:, 0] + 0.02 * c + 0.01 * s, Z[:, 1] + 0.02 * s - 0.01 * c,
                             Z[:, 2]])
    Z = Z.copy()
    Z[300:, 1] += STEP_M

    def run(steps: bool):
        f = IMMFilter(p) if kind == "imm" else ThesisEKF(p)
        f.camera_gate.steps = steps
        est = run_filter(f, Z, U)
        vy_err = max(abs(e.x[3] - X[k, 3]) for k, e in enumerate(est[295:360], 295))
        return [e.status for e in est], vy_err

    statuses, vy_err = run(steps=True)
    assert statuses.count(UpdateStatus.STEPPED) == 1
    assert statuses[300] is UpdateStatus.GATED and statuses[301] is UpdateStatus.STEPPED
    assert all(s is UpdateStatus.ACCEPTED for s in statuses[302:])
    _, vy_err_fused = run(steps=False)
    assert vy_err < 0.05 < vy_err_fused, (vy_err, vy_err_fused)


def test_a_step_is_taken_once_per_run_of_refused_frames_and_the_forced_update_still_comes():
    """A filter that is really off sees refused innovations that grow steadily, each like the
    one before: it may move its pose once, but the run keeps counting to the forced update, and
    after a forced update (or a drift across the gate) there is no step."""
    from orca_estimator.filters.kalman import Gate

    S = np.eye(3) * 1e-6

    def feed(g, es):
        out = []
        for e in es:
            e = np.asarray(e, float)
            ok = g.admits(float(e @ np.linalg.solve(S, e)))
            forced = ok and g.admitted() is UpdateStatus.FORCED
            out.append("F" if forced else "A" if ok else "S" if g.is_step(e, S) else "G")
        return "".join(out)

    creeping = [[0.02 + 1e-4 * k, 0.0, 0.0] for k in range(8)]  # 400 sigma^2, creeping
    assert feed(Gate(40.0, 5, steps=True), [[1e-3, 0, 0]] + creeping) == "AGSGGGFGG"
    # the same without a clean frame before it (a filter just forced in): never a step
    assert "S" not in feed(Gate(40.0, 5, steps=True), creeping)
    # a drift across the gate (NIS 45, 60, 80, ...): never a step
    drift = [[1e-3 * k, 0.0, 0.0] for k in (1, 6.7, 7.7, 8.9, 9.5, 9.6)]
    assert feed(Gate(40.0, 5, steps=True), drift) == "AGGGGG"
    # frames that jump about (outliers, not a level): never a step
    assert feed(Gate(40.0, 5, steps=True),
                [[1e-3, 0, 0]] + [[0.02 * (-1) ** k, 0, 0] for k in range(4)]) == "AGGGG"
    # and a sensor's gate never steps
    assert "S" not in feed(Gate(40.0, 5), [[1e-3, 0, 0]] + creeping)


def test_a_flipped_yaw_is_waited_out_as_the_trackers_fault():
    """Frames whose yaw sits 0.5 rad off, where the frame before them fitted (the tracker's
    fit flipped, and no car turns so in a frame): no step, and refused up to
    fault_max_consecutive frames, where a filter that is off by as much would be forced after
    max_consecutive. The second frame says so (FAULT), once a run."""
    from orca_estimator.filters.kalman import Gate

    S = np.eye(3) * 1e-6
    codes = {UpdateStatus.FAULT: "X", UpdateStatus.GATED: "G"}

    def feed(g, es):
        out = []
        for e in es:
            e = np.asarray(e, float)
            if g.admits(float(e @ np.linalg.solve(S, e))):
                out.append("F" if g.admitted() is UpdateStatus.FORCED else "A")
            else:
                out.append("S" if g.is_step(e, S) else codes[g.refused()])
        return "".join(out)

    flip = [[1e-3, 0, 0]] + [[0.01, 0.0, 0.5]] * 21
    assert feed(Gate(40.0, 5, steps=True, fault_max_consecutive=20), flip) == \
        "AGX" + "G" * 18 + "F"
    assert feed(Gate(40.0, 5, steps=True), flip)[:7] == "AGGGGGF"  # off: as before
    # with the position metres off too: another object, restarted from as before
    far = [[1e-3, 0, 0]] + [[2.0, 0.0, 0.5]] * 6
    assert feed(Gate(40.0, 5, steps=True, fault_max_consecutive=20), far) == "AGGGGGF"
    # a fault ends with the run: the true frame in the middle of one, then a new run
    mid = [[1e-3, 0, 0]] + [[0.01, 0.0, 0.5]] * 2 + [[1e-3, 0, 0]] + [[0.01, 0.0, 0.5]] * 7
    assert feed(Gate(40.0, 5, steps=True, fault_max_consecutive=20), mid) == "AGXAGXGGGGG"


def test_a_jump_of_metres_is_no_step(params, model, rng):
    """The tracker took another object 2 m away: no step, the filter is left to restart."""
    _t, _X, U, Z = model_trajectory(model, 5.0, rng)
    Z = Z.copy()
    Z[300:, 0] += 2.0
    statuses = [e.status for e in run_filter(ThesisEKF(params), Z, U)]
    assert statuses[300:306] == [UpdateStatus.GATED] * 5 + [UpdateStatus.FORCED]  # which
    # the pipeline turns into a restart, this far beyond the gate (test_pipeline)


@pytest.mark.parametrize("rows", ["camera", "dense"])
def test_an_innovation_that_overflows_is_the_measurements_fault_not_a_divergence(rows):
    """A finite measurement so far off that its NIS overflows (1e200) is refused: GATED where
    there is a gate, outside its run (no forced update can take it), REJECTED_NONFINITE where
    there is none; x and P unchanged. A state that is not finite still reads as DIVERGED."""
    from orca_estimator.filters.kalman import CAMERA_ROWS, Gate, kalman_update

    x, P, R = np.zeros(6), np.eye(6) * 1e-4, np.eye(3) * 1e-6
    H = CAMERA_ROWS if rows == "camera" else np.eye(6)[[0, 2, 4]]
    e = np.array([1e200, 0.0, 0.0])
    gate = Gate(40.0, 5)
    for _ in range(8):  # more than max_consecutive: never forced in
        x1, P1, nis, status = kalman_update(x, P, e, R, H, gate)
        assert status is UpdateStatus.GATED and nis == math.inf
        assert x1 is x and P1 is P and gate.in_a_row == 0
    assert kalman_update(x, P, e, R, H)[3] is UpdateStatus.REJECTED_NONFINITE
    P_bad = P.copy()
    P_bad[1, 1] = math.nan
    assert kalman_update(x, P_bad, e, R, H, gate)[3] is UpdateStatus.DIVERGED
