"""Shedding what arrived too late (realtime.LagGate) and what the pipeline makes of a shed frame."""

import numpy as np
import pytest

from orca_estimator.pipeline import CarEstimator, Event, PipelineConfig
from orca_estimator.realtime import LagGate
from orca_estimator.sim.scenarios import make_scenario


@pytest.fixture(scope="module")
def run():
    return make_scenario("nominal", 3, duration_s=3.0).run(3)


def test_a_clock_offset_alone_sheds_nothing():
    gate = LagGate(0.05)
    offset, transport = 123.4, 0.002  # the sender's clock is 123 s behind the node's
    rng = np.random.default_rng(0)
    for k in range(1000):
        t = 0.01 * k
        assert gate.fresh(t + offset + transport + rng.uniform(0, 0.01), t)
    assert gate.stats.shed == 0 and gate.stats.worst_excess_s < 0.011


def test_a_backlog_is_shed_and_fresh_data_goes_through_at_once():
    gate = LagGate(0.05)
    for k in range(100):  # steady: 2 ms delay
        assert gate.fresh(0.01 * k + 0.002, 0.01 * k)
    now = 1.5  # the node was starved for half a second: 50 frames queued
    backlog = [0.99 + 0.01 * k for k in range(50)]
    passed = [t for t in backlog if gate.fresh(now, t)]
    assert passed == [t for t in backlog if now - t - 0.002 <= 0.05]
    assert gate.stats.shed == 50 - len(passed) and gate.stats.shed_in_period > 40
    assert gate.fresh(1.5 + 0.002, 1.5)  # the newest frame is answered
    gate.stats.reset_period()
    assert gate.stats.shed_in_period == 0


def test_the_envelope_follows_a_drifting_clock():
    gate = LagGate(0.05, window_s=1.0)
    shed = 0
    for k in range(2000):  # the sender's clock drifts 200 ppm slow, 20 s
        t = 0.01 * k
        shed += not gate.fresh(t * (1 + 2e-4) + 0.001, t)
    assert shed == 0


def test_a_restarted_source_is_a_jump_not_lateness():
    gate = LagGate(0.05, jump_s=1.0)
    for k in range(100):
        assert gate.fresh(100.0 + 0.01 * k, 0.01 * k)
    assert gate.fresh(101.0, -3.0)  # stamps 4 s back: passed on, for the pipeline's time jump
    assert gate.fresh(101.01, -2.99)  # and the envelope follows the new clock
    assert gate.stats.shed == 0


def test_disabled_and_nonfinite_pass():
    assert LagGate(0.0).fresh(100.0, 0.0)
    assert LagGate(0.05).fresh(1.0, float("nan"))


def test_shed_frames_within_the_timeout_are_predicted_across_and_longer_restart_at_once(
        params, run):
    """Frames the node shed because it was late (a starved process) leave a gap. Within
    camera_timeout_s it is predicted across: lateness alone never resets the filter. A filter
    that fused nothing for longer is restarted, as after a silent camera (predicted blind for
    0.8 s, the DART car's estimate was 3.6 m/s off on the first frames back, and the gate
    then refused the frames until it restarted anyway; docs/node.md), but at once: its chord
    is from the newest shed frame, where a silent camera's restart holds a frame for the next."""
    truth = run.x[run.truth_index(run.cam_t)]

    def feed(car, gap_from, gap_to, shed=True):
        results = {}
        for k in range(len(run.cam_t)):
            if k:
                car.on_command(run.cmd_t[k - 1], *run.cmd_u[k - 1])
            if gap_from <= k < gap_to:
                if shed:
                    car.on_shed_frame(run.cam_t[k], run.cam_z[k])
                continue
            results[k] = car.on_pose(run.cam_t[k], run.cam_z[k])
        return results

    cfg = PipelineConfig(camera_timeout_s=0.3)
    within = CarEstimator(params, cfg)
    res = feed(within, 100, 125)  # 0.25 s of frames shed
    assert Event.REINITIALISED not in {r.event for r in res.values()}
    assert within.counters.camera_timeouts == 0
    longer = CarEstimator(params, cfg)
    res = feed(longer, 100, 140)  # 0.4 s shed
    assert res[140].event is Event.REINITIALISED and "shed" in res[140].log
    c = longer.counters
    assert c.camera_timeouts == 1 and c.restarts_held == 0 and c.divergences == 0
    x = np.array([res[k].estimate.x for k in range(140, 190)])
    assert np.max(np.abs(x[:, [1, 3]] - truth[140:190][:, [1, 3]])) < 0.1  # [m/s]
    silent = CarEstimator(params, cfg)  # the same gap without any frame: the camera timed out
    res = feed(silent, 100, 140, shed=False)
    assert res[140].event is Event.HELD and res[141].event is Event.REINITIALISED
    assert silent.counters.camera_timeouts == 1 and silent.counters.restarts_held == 1
