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


def test_shed_frames_keep_the_camera_alive(params, run):
    """Frames shed because the node was late leave a gap; it is no camera timeout, so lateness
    alone never resets the filter."""
    def feed(car, shed_from, shed_to):
        events = []
        for k in range(len(run.cam_t)):
            if k:
                car.on_command(run.cmd_t[k - 1], *run.cmd_u[k - 1])
            if shed_from <= k < shed_to:
                car.on_shed_frame(run.cam_t[k])
                continue
            events.append(car.on_pose(run.cam_t[k], run.cam_z[k]).event)
        return events
    cfg = PipelineConfig(camera_timeout_s=0.3)
    shed = CarEstimator(params, cfg)
    events = feed(shed, 100, 140)  # 0.4 s of frames shed
    assert Event.REINITIALISED not in events and shed.counters.camera_timeouts == 0
    gap = CarEstimator(params, cfg)  # the same gap without any frame: the camera timed out
    for k in range(len(run.cam_t)):
        if k:
            gap.on_command(run.cmd_t[k - 1], *run.cmd_u[k - 1])
        if not 100 <= k < 140:
            gap.on_pose(run.cam_t[k], run.cam_z[k])
    assert gap.counters.camera_timeouts == 1
