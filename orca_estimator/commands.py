"""The commands a car received, and the input (D, delta) they give over time.

Each command acts from its stamp plus the actuation delay until the next one. A command older
than the timeout gives the neutral input (D = 0, delta = 0): the car's failsafe. Where the limits
give the actuators a first-order lag, the input is the lag's output (exact for the piecewise
constant commands; each command keeps the lag's value when it starts, so any re-run of the
history sees the same input). The pipeline prunes the buffer to what a re-run of its state
history can still ask for.
"""

from __future__ import annotations

import collections
import itertools
import math

from orca_estimator.core.params import InputLimits

Input = tuple[float, float]  # (D [-], delta [rad])
NEUTRAL: Input = (0.0, 0.0)
# A hard bound on memory when stamps stop advancing (a frozen clock): ~10 s at 500 Hz.
MAX_COMMANDS = 5000
# Kept beyond what the state history can ask for: command and camera clocks a little apart
# still find the command acting at a frame.
SLACK_S = 1.0
# With a lag, the input is averaged over pieces of at most this (the filter's usual step).
LAG_PIECE_S = 0.01


class CommandBuffer:
    """Commands in arrival order, clamped to the input limits."""

    def __init__(self, limits: InputLimits, actuation_delay_s: float, timeout_s: float) -> None:
        # (stamp, D, delta, the lagged input when it starts to act)
        self._cmds: collections.deque[tuple[float, float, float, Input]] = collections.deque(
            maxlen=MAX_COMMANDS)
        self.configure(limits, actuation_delay_s, timeout_s)

    def configure(self, limits: InputLimits, actuation_delay_s: float, timeout_s: float) -> None:
        """New limits and timing; the commands stored stay (as they were clamped)."""
        self.limits = limits
        self.delay = actuation_delay_s
        self.timeout = timeout_s
        self._tau = (limits.duty_time_constant_s, limits.steering_time_constant_s)
        self._lagged = self._tau != (0.0, 0.0)

    def prune(self, t_oldest: float) -> None:
        """Drop the commands no query from t_oldest on can ask for: all but the one acting at
        t_oldest (and SLACK_S before it) and those after."""
        cmds, limit = self._cmds, t_oldest - self.delay - SLACK_S
        while len(cmds) >= 2 and cmds[1][0] <= limit:
            cmds.popleft()

    def __len__(self) -> int:
        return len(self._cmds)

    @property
    def lagged(self) -> bool:
        """An actuator has a first-order lag: the input is the lag's output."""
        return self._lagged

    def clear(self) -> None:
        self._cmds.clear()

    def add(self, t: float, duty: float, steering: float) -> tuple[bool, bool]:
        """Store a command. Returns (accepted, clamped): NaN/Inf is refused, a value outside
        the limits is clamped."""
        if not (math.isfinite(t) and math.isfinite(duty) and math.isfinite(steering)):
            return False, False
        lim = self.limits
        d = min(max(duty, lim.duty_min), lim.duty_max)
        s = min(max(steering, -lim.steering_max_rad), lim.steering_max_rad)
        y = self._lagged_at(t + self.delay) if self._lagged and self._cmds else (d, s)
        self._cmds.append((t, d, s, y))
        return True, d != duty or s != steering

    def at(self, t: float) -> tuple[Input, bool]:
        """The input acting at t, and whether it is stale (then neutral)."""
        delay = self.delay
        chosen = None
        if delay <= 0.0:  # the latest stamped before t (left limit); clocks apart: the latest
            for c in reversed(self._cmds):
                if c[0] < t:
                    chosen = c
                    break
            else:
                chosen = self._cmds[-1] if self._cmds else None
        else:
            for c in reversed(self._cmds):
                if c[0] <= t - delay:
                    chosen = c
                    break
        stale = chosen is None or t - delay - chosen[0] > self.timeout
        if self._lagged and self._cmds:
            return self._lagged_at(t), stale
        if stale:
            return NEUTRAL, True
        return (chosen[1], chosen[2]), False

    def planned(self, t0: float, times: list[float]) -> list[Input]:
        """The input at each of `times` (after t0) from the commands stamped by t0 alone: with
        an actuation delay, those already sent act over the next `delay` seconds. Beyond them,
        or once stale, the newest command by t0 is held (the MPC's horizon convention). With a
        lag, the lag's output: from its value at t0, driven by those commands (times ascending).
        Reads only the newest commands, back to the one acting at t0."""
        known = []  # newest first: stamped by t0, back to the one acting at t0
        for c in reversed(self._cmds):
            if c[0] <= t0:
                known.append(c)
                if c[0] + self.delay <= t0:
                    break
        if not known:
            return [NEUTRAL] * len(times)
        newest, delay = known[0], self.delay

        def command(t: float) -> Input:
            chosen = next((c for c in known if c[0] + delay <= t), None)
            return ((newest[1], newest[2]) if chosen is None or chosen is newest
                    else (chosen[1], chosen[2]))

        if not self._lagged:
            return [command(t) for t in times]
        starts = sorted(c[0] + delay for c in known if c[0] + delay > t0)
        y, t_prev, out = self._lagged_at(t0), t0, []
        for t in times:  # the lag through the pieces of piecewise-constant command
            for s in [s for s in starts if t_prev < s < t] + [t]:
                y, _ = _lag(y, command(t_prev), s - t_prev, self._tau)
                t_prev = s
            out.append(y)
        return out

    def changes(self, a: float, b: float) -> list[tuple[float, Input, Input]]:
        """The changes of command that act within [a, b]: (time it acts, the command before,
        the command after), in time order; commands equal to the one before are no change."""
        cmds, out = self._cmds, []
        for i in range(len(cmds) - 1, 0, -1):  # from the newest: a window is near the head
            stamp, d, s, _ = cmds[i]
            start = stamp + self.delay
            if start < a:
                break
            before = cmds[i - 1][1:3]
            if start <= b and (d, s) != before:
                out.append((start, before, (d, s)))
        return out[::-1]

    def segments(self, a: float, b: float) -> list[tuple[Input, float]]:
        """The input over (a, b] as (u, duration) pieces: the commands', or with a lag its
        output, averaged over pieces of at most LAG_PIECE_S."""
        pieces = self._command_segments(a, b)
        if not self._lagged or not self._cmds:
            return pieces
        y, out = self._lagged_at(a), []
        for u, dt in pieces:
            n = max(1, math.ceil(dt / LAG_PIECE_S - 1e-6))
            for _ in range(n):
                y, mean = _lag(y, u, dt / n, self._tau)
                out.append((mean, dt / n))
        return out

    def _lagged_at(self, t: float) -> Input:
        """The lag's output at t: from its value where the command acting at t started, through
        the commands' input since."""
        cmds, delay = self._cmds, self.delay
        j = len(cmds) - 1
        while j > 0 and cmds[j][0] + delay > t:
            j -= 1
        start = cmds[j][0] + delay
        if start >= t:
            return cmds[j][3]
        y = cmds[j][3]
        for u, dt in self._command_segments(start, t):
            y, _ = _lag(y, u, dt, self._tau)
        return y

    def _command_segments(self, a: float, b: float) -> list[tuple[Input, float]]:
        """The commands' input over (a, b] as (u, duration) pieces. A command stamped later
        than b (clocks apart) acts from a."""
        cmds = self._cmds
        if cmds:  # the usual case, one command acting over all of (a, b]: what the loop gives
            stamp, d, s, _ = cmds[-1]
            start = stamp + self.delay
            if start <= a and not start + self.timeout < b:
                return [((d, s), b - a)] if b - a > 0.0 else []
        return self._command_pieces(a, b)

    def _command_pieces(self, a: float, b: float) -> list[tuple[Input, float]]:
        """_command_segments for any commands, by walking them."""
        delay, timeout = self.delay, self.timeout
        cmds = self._cmds
        u: Input | None = None
        since = -math.inf  # when u started to act
        out, t = [], a
        j = max(len(cmds) - 1, 0)  # the newest command acting by a: older ones do not matter
        while j > 0 and cmds[j][0] + delay > a:
            j -= 1
        for stamp, d, s, _ in itertools.islice(cmds, j, None):
            start = stamp + delay
            if start <= a:
                u, since = (d, s), start
            elif start < b:
                if u is None:
                    u, since = (d, s), a  # nothing acted before: this one from the start
                    continue
                out.append((u, start - t))
                u, since, t = (d, s), start, start
        if u is None:  # no command at all, or only ones stamped beyond b
            if not cmds:
                return [(NEUTRAL, b - a)]
            u, since = cmds[-1][1:3], a
        t_stale = since + timeout
        if t_stale < b:
            if t_stale > t:
                out.append((u, t_stale - t))
            out.append((NEUTRAL, b - max(t, t_stale)))
        else:
            out.append((u, b - t))
        return [(uu, dt) for uu, dt in out if dt > 0.0]


def _lag(y: Input, u: Input, dt: float, tau: tuple[float, float]) -> tuple[Input, Input]:
    """First-order lags y' = (u - y)/tau over dt with u held: (y at the end, mean of y)."""
    end, mean = [], []
    for yi, ui, ti in zip(y, u, tau):
        if ti <= 0.0 or dt <= 0.0:
            end.append(ui if ti <= 0.0 else yi)
            mean.append(ui if ti <= 0.0 else yi)
            continue
        decay = math.exp(-dt / ti)
        end.append(ui + (yi - ui) * decay)
        mean.append(ui + (yi - ui) * ti / dt * (1.0 - decay))
    return (end[0], end[1]), (mean[0], mean[1])
