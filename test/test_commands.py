"""The command buffer: actuation delay, timeout and the actuators' first-order lag."""

import math

import numpy as np
import pytest

from orca_estimator.commands import CommandBuffer
from orca_estimator.core.params import InputLimits

TAU_D, TAU_S = 0.084, 0.03


def _lagged(delay: float = 0.0) -> CommandBuffer:
    limits = InputLimits(duty_time_constant_s=TAU_D, steering_time_constant_s=TAU_S)
    return CommandBuffer(limits, delay, timeout_s=1.0)


def test_a_step_command_reaches_the_model_through_the_lag():
    buf = _lagged()
    buf.add(0.0, 0.0, 0.0)
    buf.add(1.0, 0.5, 0.2)
    for dt in (0.005, 0.05, 0.3):
        (d, s), stale = buf.at(1.0 + dt)
        assert not stale
        assert d == pytest.approx(0.5 * (1 - math.exp(-dt / TAU_D)), rel=1e-9)
        assert s == pytest.approx(0.2 * (1 - math.exp(-dt / TAU_S)), rel=1e-9)


def test_the_lagged_input_is_the_same_whatever_the_query_order():
    buf = _lagged(delay=0.06)
    for k in range(60):  # 10 Hz commands, as a car-side stream gives them
        buf.add(0.1 * k, 0.3 + 0.2 * math.sin(k), 0.1 * math.cos(k))
    forward = [buf.segments(2.0 + 0.01 * i, 2.01 + 0.01 * i) for i in range(200)]
    backward = [buf.segments(2.0 + 0.01 * i, 2.01 + 0.01 * i) for i in reversed(range(200))]
    assert forward == backward[::-1]
    # the piece means integrate the output: their mean over 0.2 s equals the lag's average
    pieces = [p for seg in forward for p in seg]
    y0, y1 = buf.at(2.0)[0][0], buf.at(4.0)[0][0]
    mean_input = sum(u[0] * dt for u, dt in pieces) / 2.0
    target = sum(u[0] * dt for u, dt in buf._command_segments(2.0, 4.0)) / 2.0
    # y' = (u - y)/tau integrated: mean(y) = mean(u) - tau (y1 - y0) / T
    assert mean_input == pytest.approx(target - TAU_D * (y1 - y0) / 2.0, abs=1e-9)


def test_without_a_lag_the_input_is_the_command():
    buf = CommandBuffer(InputLimits(), 0.0, 1.0)
    buf.add(0.0, 0.4, 0.1)
    buf.add(0.05, 0.6, -0.1)
    assert buf.segments(0.0, 0.1) == [((0.4, 0.1), 0.05), ((0.6, -0.1), 0.05)]
    assert buf.at(0.2) == ((0.6, -0.1), False)


def test_a_stale_command_decays_to_neutral():
    buf = _lagged()
    buf.add(0.0, 0.8, 0.3)  # the first command: no history, the lag starts at its value
    (d, _), stale = buf.at(1.0 + 0.5)  # stale since t = 1.0: the lag runs down from 0.8
    assert stale
    assert d == pytest.approx(0.8 * math.exp(-0.5 / TAU_D), rel=1e-9)


def test_the_plan_uses_the_commands_already_sent_then_holds_the_newest():
    buf = CommandBuffer(InputLimits(), actuation_delay_s=0.1, timeout_s=1.0)
    buf.add(0.00, 0.1, 0.0)
    buf.add(0.05, 0.2, 0.1)
    buf.add(0.10, 0.3, 0.2)
    buf.add(0.15, 0.9, 0.3)  # stamped after t0: not known at t0
    plan = buf.planned(0.10, [0.12, 0.17, 0.22, 0.30])
    assert plan == [(0.1, 0.0), (0.2, 0.1), (0.3, 0.2), (0.3, 0.2)]


def test_with_a_lag_the_plan_is_the_lags_output_and_runs_on_past_the_commands_sent():
    """The horizon's inputs: the lag's output from its value at t0, through the commands
    already sent, then on towards the newest one (not the raw commands)."""
    buf = _lagged(delay=0.1)
    buf.add(0.00, 0.5, 0.0)
    buf.add(0.05, 0.5, 0.2)  # acts from 0.15
    buf.add(0.15, 0.9, 0.3)  # stamped after t0: not known at t0
    (_, s), _ = buf.at(0.10)
    plan = buf.planned(0.10, [0.12, 0.17, 0.30])
    assert [p[0] for p in plan] == pytest.approx([0.5, 0.5, 0.5], rel=1e-12)
    expected = [0.0, 0.2 * (1 - math.exp(-0.02 / TAU_S)), 0.2 * (1 - math.exp(-0.15 / TAU_S))]
    assert [p[1] for p in plan] == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert s == 0.0
    # without a delay the newest command is known at once, and the lag runs towards it
    buf = _lagged()
    buf.add(0.0, 0.0, 0.0)
    buf.add(1.0, 0.0, 0.2)
    (_, s0), _ = buf.at(1.02)
    plan = buf.planned(1.02, [1.03, 1.07])
    assert [p[1] for p in plan] == pytest.approx(
        [0.2 + (s0 - 0.2) * math.exp(-dt / TAU_S) for dt in (0.01, 0.05)], rel=1e-9)


def test_changes_lists_each_change_of_command_acting_in_a_window():
    buf = CommandBuffer(InputLimits(), actuation_delay_s=0.05, timeout_s=1.0)
    buf.add(0.00, 0.2, 0.0)
    buf.add(0.10, 0.2, 0.0)  # the same command again: no change
    buf.add(0.20, 0.8, 0.1)  # acts from 0.25
    buf.add(0.30, 0.8, -0.1)  # acts from 0.35
    (t, before, after), = buf.changes(0.2, 0.3)
    assert t == pytest.approx(0.25) and before == (0.2, 0.0) and after == (0.8, 0.1)
    assert [c[0] for c in buf.changes(0.0, 1.0)] == pytest.approx([0.25, 0.35])
    assert buf.changes(0.26, 0.34) == []


@pytest.mark.parametrize("delay", [0.0, 0.06])
def test_the_one_command_shortcut_gives_what_walking_the_commands_gives(delay):
    """_command_segments answers the usual window (one command acting over all of it) without
    walking the buffer: over random commands (stamps out of order, gaps past the timeout) and
    windows, it equals the walk, _command_pieces, piece for piece."""
    rng = np.random.default_rng(3)
    shortcut = 0
    for _ in range(300):
        buf = CommandBuffer(InputLimits(), actuation_delay_s=delay, timeout_s=0.1)
        t = 0.0
        for _ in range(int(rng.integers(0, 6))):
            t += float(rng.choice([0.01, 0.013, 0.05, 0.2, -0.004]))
            buf.add(t, float(rng.uniform(-0.1, 1.0)), float(rng.uniform(-0.3, 0.3)))
        a = float(rng.uniform(-0.05, t + 0.3))
        b = a + float(rng.choice([0.0, 0.004, 0.01, 0.02, 0.15]))
        got, walked = buf._command_segments(a, b), buf._command_pieces(a, b)
        assert got == walked
        shortcut += bool(len(buf)) and buf._cmds[-1][0] + delay <= a
    assert 30 < shortcut < 270  # both paths were taken
