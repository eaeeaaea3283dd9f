"""The firmware simulator's own clock: the car it stands for lives every instant, whether or
not the host ran its thread, so its plant must not depend on how often the loop ran."""

from __future__ import annotations

import numpy as np
import pytest

from orca_estimator.bridge.protocol import Command
from orca_estimator.sim.firmware_sim import Firmware, parser

DT_PLANT_S = 0.002


class _NoPort:
    master = None

    def read(self) -> bytes:
        return b""

    def write(self, data: bytes) -> None:
        pass


def _driven(failsafe_s: float) -> Firmware:
    fw = Firmware(parser().parse_args(["--link", "unused", "--failsafe-timeout",
                                       str(failsafe_s)]), _NoPort(), None,
                  x0=[0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    fw.handle(Command(seq=1, duty=0.4, steering=0.3, armed=True), now=0.0)
    return fw


@pytest.mark.parametrize("gap_s", [0.15, 0.4])
def test_a_stalled_loop_steps_the_plant_as_a_loop_that_never_stalled(gap_s):
    """One call across a gap (the host stalled) gives the plant of 2 ms calls: the command
    held until the failsafe's timeout, neutral after it, never neutral back to the command."""
    paced, stalled = _driven(0.25), _driven(0.25)
    t = 0.0
    for now in np.arange(DT_PLANT_S, gap_s + 1e-9, DT_PLANT_S):
        t, _ = paced.advance(t, float(now), DT_PLANT_S, np.inf)
    t_stalled, _ = stalled.advance(0.0, t, DT_PLANT_S, np.inf)
    assert t_stalled == pytest.approx(t)
    np.testing.assert_allclose(stalled.x, paced.x, atol=1e-12)
    assert stalled.failsafe == paced.failsafe == (gap_s > 0.25)
    # the command did act: a car that got neutral from the start is elsewhere
    neutral = _driven(0.25)
    neutral.u = (0.0, 0.0)
    neutral.advance(0.0, t, DT_PLANT_S, np.inf)
    assert abs(neutral.x[4] - stalled.x[4]) > 0.1  # heading [rad]


def test_the_failsafe_trips_at_its_timeout_in_plant_time():
    fw = _driven(0.1)
    t, _ = fw.advance(0.0, 0.098, DT_PLANT_S, np.inf)
    assert not fw.failsafe and fw.u == (0.4, 0.3)
    fw.advance(t, 0.5, DT_PLANT_S, np.inf)
    assert fw.failsafe and fw.u == (0.0, 0.0)
