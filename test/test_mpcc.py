"""The MPCC (orca_estimator/control/mpcc.py) without ROS: its QP, its failure policy, and a
closed lap on the simulated car, whose Pacejka plant differs from the controller's model."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import sparse

from orca_estimator.control.mpcc import S_IDX, Mpcc, MpccConfig, MpccDriver
from orca_estimator.control.pacing import SolvePacer, caution, percentile
from orca_estimator.control.recovery import Recovery
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import load_section
from orca_estimator.eval.closed_loop import run_lap
from orca_estimator.sim.plant import OrcaPlant
from orca_estimator.track import Track

ROOT = Path(__file__).resolve().parents[1]
TRACK = Track.orca()


@pytest.fixture
def mpcc(params) -> Mpcc:
    return Mpcc(SingleTrackModel(params), TRACK, MpccConfig())


def _start(speed: float = 1.0) -> np.ndarray:
    x0, y0, h0 = TRACK.point_at(0.0)
    return np.array([x0, speed, y0, 0.0, h0, 0.0])


def test_the_shipped_config_is_the_dataclass_and_bad_values_are_refused():
    flat = load_section(ROOT / "config" / "mpcc.yaml", "mpc_node")
    assert MpccConfig.from_flat(flat) == MpccConfig()
    assert MpccConfig.from_flat({"mpc.q_slack": "1e5"}).q_slack == 1e5  # YAML 1.1's string
    for bad in ({"horizon_steps": 0}, {"ts_s": -0.02}, {"q_lag": math.nan},
                {"duty_min": 1.0, "duty_max": 0.5}, {"q_contour": -1.0}, {"caution_min": 0.0},
                {"solve_budget_share": 1.5}, {"max_solve_interval": 0},
                {"recovery_heading_rad": 0.0}, {"recovery_slow_mps": -0.1}):
        with pytest.raises(ValueError):
            MpccConfig(**bad)


def test_the_qp_is_convex_and_its_plan_follows_the_model(mpcc):
    x = _start()
    sol = mpcc.solve(x, 0.0)
    assert sol.ok and sol.status == "solved"
    g = mpcc._guess  # the plan, shifted: linearise there again
    p, _, _, _, _ = mpcc._qp(np.r_[sol.x[1, :6], sol.x[1, S_IDX]], g)
    P = sparse.csc_matrix((p, mpcc._p_indices, mpcc._p_indptr),
                          shape=(mpcc.n_var, mpcc.n_var)).toarray()
    assert np.allclose(np.tril(P, -1), 0.0)  # OSQP takes the upper triangle
    assert np.linalg.eigvalsh(P + np.triu(P, 1).T).min() > -1e-9
    # the plan obeys the model it was linearised from, to first order
    x1, _, _ = mpcc._discrete(sol.x[:-1], sol.u)  # every stage at once
    assert np.abs(x1[:, [0, 2]] - sol.x[1:, [0, 2]]).max() < 5e-3
    assert np.abs(x1[:, S_IDX] - sol.x[1:, S_IDX]).max() < 1e-4  # to the solver's tolerance
    lo, hi = np.array([-0.1, -0.35, 0.0]), np.array([1.0, 0.35, 4.0])
    assert np.all(sol.u >= lo - 1e-3) and np.all(sol.u <= hi + 1e-3)
    assert np.all(np.abs(np.diff(sol.u[:, 1])) <= 15.0 * 0.02 + 1e-3)  # the steering rate
    assert sol.x[-1, S_IDX] > 0.3  # it plans to go somewhere


def test_a_failed_solve_serves_the_shifted_plan_then_the_neutral_command(mpcc):
    x = _start()
    first = mpcc.solve(x, 0.0)
    second = mpcc.solve(first.x[1, :6], float(first.x[1, S_IDX]))
    assert first.ok and second.ok
    mpcc._solver.update_settings(max_iter=1, eps_abs=1e-12, eps_rel=1e-12)
    served = []
    for _ in range(mpcc.config.failures_before_neutral):
        served.append(mpcc.solve(second.x[1, :6], float(second.x[1, S_IDX])))
    assert [s.ok for s in served] == [False] * len(served)
    assert all(s.shifted for s in served[:-1]) and served[-1].neutral
    assert served[0].command == (float(second.u[1, 0]), float(second.u[1, 1]))
    assert served[-1].command == (0.0, 0.0)
    assert mpcc.failures_total == len(served)
    mpcc._solver.update_settings(max_iter=400, eps_abs=1e-3, eps_rel=1e-3)
    again = mpcc.solve(x, 0.0)  # the plan was dropped: a cold start from the centre line
    assert again.ok and mpcc.failures == 0


def test_the_driver_holds_its_command_between_periods_and_keeps_progress_over_laps(mpcc):
    d = MpccDriver(mpcc)
    u0 = d.command(0.0, _start())
    assert d.command(0.01, _start()) == u0 and len(d.solve_times) == 1
    d.command(0.02, _start())
    assert len(d.solve_times) == 2
    x_end, y_end, h_end = TRACK.point_at(TRACK.length - 0.05)
    d.s = TRACK.length - 0.05
    d.progress(np.array([x_end, 1.0, y_end, 0.0, h_end, 0.0]))
    xa, ya, ha = TRACK.point_at(0.05)
    s = d.progress(np.array([xa, 1.0, ya, 0.0, ha, 0.0]))
    assert s == pytest.approx(TRACK.length + 0.05, abs=0.02)  # across the line: continuous


def test_with_the_truth_the_mpcc_laps_clean_and_faster_than_the_stand_in_lap_after_lap(
        params):
    cfg = MpccConfig.from_flat(load_section(ROOT / "config" / "mpcc.yaml", "mpc_node"))
    r = run_lap(None, 0.0, 0, TRACK, name="truth", laps=3,
                make_driver=lambda: MpccDriver(Mpcc(SingleTrackModel(params), TRACK, cfg)))
    assert len(r.laps) == 2 and not r.spun, r  # every flying lap is recorded
    assert all(lap.clean for lap in r.laps), r
    assert max(lap.time_s for lap in r.laps) < 11.0, r  # the stand-in controller's best lap
    assert r.lap_time_s == r.laps[0].time_s
    assert r.solve_ms is not None and r.solve_ms[0] < cfg.ts_s * 1e3  # p50 within the period


def test_config_fields_all_reach_the_node_parameters():
    text = (ROOT / "config" / "mpcc.yaml").read_text()
    for f in dataclasses.fields(MpccConfig):
        assert f"mpc.{f.name}:" in text, f.name


def test_the_pacers_percentiles_are_numpys(rng):
    for n in (1, 2, 10, 25):
        vals = rng.exponential(0.01, size=n)
        for q in (0.0, 50.0, 90.0, 100.0):
            assert percentile(sorted(vals), q) == pytest.approx(np.percentile(vals, q),
                                                                rel=1e-12)


def test_the_pacer_solves_less_often_and_more_cautiously_as_solves_slow_down():
    c = MpccConfig()
    pacer = SolvePacer(c)
    # nothing measured yet: the worst case
    assert (pacer.every, pacer.caution) == (c.max_solve_interval, c.caution_min)
    for _ in range(30):
        pacer.record(0.003)  # a solve alone on this machine
    assert (pacer.every, pacer.caution) == (1, 1.0)
    assert pacer.expected_solve_s == pytest.approx(0.003)
    pacer.record(math.nan)  # ignored
    for _ in range(30):
        pacer.record(0.015)  # over half the period: every other period
    assert pacer.every == 2 and 0.8 < pacer.caution < 1.0
    for _ in range(30):
        pacer.record(0.060)  # three periods: as seldom as allowed, as cautious as allowed
    assert (pacer.every, pacer.caution) == (c.max_solve_interval, c.caution_min)
    assert caution(c, 1, 0.0) == 1.0 and caution(c, 2, 0.02) < caution(c, 2, 0.0)


def test_between_solves_the_driver_plays_the_plan_and_caution_narrows_the_tyre_range(mpcc):
    d = MpccDriver(mpcc)
    sol = d.step(_start(), t=1.0)
    ts = mpcc.config.ts_s
    assert d.planned(1.0 + 2.2 * ts) == (float(sol.u[2, 0]), float(sol.u[2, 1]))
    assert d.planned(1.0 + 2.2 * ts, offset_s=ts) == (float(sol.u[1, 0]), float(sol.u[1, 1]))
    assert d.planned(1.0 + 1.6 * ts, hold_s=ts) == (float(sol.u[2, 0]), float(sol.u[2, 1]))
    assert d.planned(1.0 + 100 * ts) == (float(sol.u[-1, 0]), float(sol.u[-1, 1]))
    d.play_plan = False
    assert d.planned(1.0 + 2.2 * ts) == sol.command
    # the QP's slip-angle rows and progress bound scale with caution
    mpcc.caution = 0.6
    _, _, _, lo, hi = mpcc._qp(np.r_[sol.x[1, :6], sol.x[1, S_IDX]], mpcc._guess)
    r = mpcc._slip_row
    width_r = hi[r + 3] - lo[r + 2]  # |alpha_r| <= limit: the rows' span is twice the limit
    assert width_r == pytest.approx(2 * 0.6 * mpcc.alpha_r_max)
    assert hi[mpcc._bound_row + 2] == pytest.approx(0.6 * mpcc.config.progress_speed_max_mps)


def test_a_late_mpc_paced_keeps_lapping_clean(params):
    """Each command acting 40 ms after its state (a busy machine): the paced MPC (solve every
    third period, plan from when the command acts, play the plan between, caution) laps."""
    cfg = MpccConfig.from_flat(load_section(ROOT / "config" / "mpcc.yaml", "mpc_node"))
    pacer = SolvePacer(cfg)
    for _ in range(cfg.max_solve_interval * 10):
        pacer.record(0.04)

    def driver() -> MpccDriver:
        m = Mpcc(SingleTrackModel(params), TRACK, cfg)
        m.caution = pacer.caution
        return MpccDriver(m, period_s=pacer.every * cfg.ts_s, lookahead_s=0.04)

    r = run_lap(None, 0.0, 1, TRACK, laps=3, make_driver=driver, latency_s=0.04)
    assert len(r.laps) == 2 and not r.spun, r
    assert all(lap.clean for lap in r.laps), r


def _drive(params, x0: np.ndarray, seconds: float, **config) -> MpccDriver:
    """The MPCC with the truth as its state on the simulated car (its Pacejka plant)."""
    d = MpccDriver(Mpcc(SingleTrackModel(params), TRACK, MpccConfig(**config)))
    plant, x, u = OrcaPlant(), list(x0), (0.0, 0.0)
    for k in range(int(seconds / 0.001)):
        if k % 10 == 0:
            u = d.command(k * 0.001, np.array(x))
        x = plant.step(x, u, 0.001)
    d.x_end = np.array(x)
    return d


def test_a_car_that_stands_backwards_is_brought_back_to_the_line_and_the_mpc_drives_on(
        params):
    x0, y0, h0 = TRACK.point_at(5.0)
    backwards = np.array([x0, 0.0, y0, 0.0, h0 + math.pi, 0.0])
    alone = _drive(params, backwards, 6.0, recovery_enabled=False)
    assert alone.s < 5.5  # the MPC alone does not turn a car around: it stands
    d = _drive(params, backwards, 6.0)
    rec = d.recovery
    assert rec.count == 1 and "heading" in rec.reason
    assert not rec.active  # handed back to the MPC
    assert d.s > 5.0 + 6.0  # then it laps at speed
    p = TRACK.project(float(d.x_end[0]), float(d.x_end[2]))
    assert abs(p.lateral) < TRACK.half_width[p.index]


def test_recovery_starts_on_a_stall_and_not_on_a_standing_start(params):
    x0, y0, h0 = TRACK.point_at(8.0)
    standing = _drive(params, np.array([x0, 0.0, y0, 0.0, h0, 0.0]), 1.0)
    assert standing.recovery.count == 0 and standing.s > 8.5
    rec = Recovery(TRACK, params, MpccConfig().recovery)
    stalled = np.array([x0, 0.1, y0, 0.0, h0, 0.0])
    assert not rec.update(0.0, stalled) and not rec.update(0.3, stalled)
    assert rec.update(0.45, stalled) and "slower" in rec.reason  # 0.4 s slow
    rolling = np.array([x0, 0.7, y0, 0.0, h0, 0.0])
    assert not rec.update(0.5, rolling)  # fast, on the line, along it: back to the MPC
    across = np.array([x0, 0.7, y0, 0.0, h0 + 1.8, 0.0])
    assert rec.update(0.6, across) and rec.count == 2 and "heading" in rec.reason
    off = Recovery(TRACK, params, MpccConfig(recovery_enabled=False).recovery)
    assert not off.update(0.0, stalled) and not off.update(1.0, stalled)
