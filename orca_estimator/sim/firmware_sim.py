"""`firmware_sim`: the car's sensor PCB and the transmitter's firmware, on the other end of a
pseudo-terminal (or any serial URL), speaking docs/protocol.md.

    firmware_sim --link /tmp/orca/ttyORCA [--imu-rate 200] [--wheel-rate 100] [--log f.jsonl]

It decodes commands and applies its own failsafe (neutral, unarmed) when no command with a
new sequence number arrives within --failsafe-timeout; it runs the ORCA plant of the
simulator (plant.py) with the commands it receives and streams IMU and rear wheel-speed frames
from it, with noise and bias, paced in real time (a pty ignores the baud rate). --log writes
every command received and every sample sent as JSON lines, for tests to compare against.
Fault injection: --bit-flip-rate, --garbage-every, --partial-every, --version, --reset-at,
--unplug-at/--unplug-for, --stall-at/--stall-for (stop reading, so host writes back up).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import random
import select
import signal
import sys
import time
import tty
from dataclasses import dataclass
from pathlib import Path

from orca_estimator.bridge.protocol import (
    Command,
    FirmwareStatus,
    FrameDecoder,
    ImuSample,
    WheelSample,
    encode_imu,
    encode_status,
    encode_wheel,
)
from orca_estimator.sim.plant import OrcaPlant, specific_force

GRAVITY = 9.81
WHEEL_RADIUS_M = 0.0105
CATCH_UP_S = 0.01  # a loop gap longer than this is a stall of the host, not the loop's pace


@dataclass
class Faults:
    bit_flip_rate: float = 0.0  # per byte sent
    garbage_every: float = 0.0  # s between garbage bursts (0: none)
    partial_every: float = 0.0  # s between truncated frames
    version: int = 1
    reset_at: float = -1.0  # s: restart (sequence numbers and clock from zero)
    unplug_at: float = -1.0
    unplug_for: float = 0.0
    stall_at: float = -1.0
    stall_for: float = 0.0


class PtyPort:
    """A pty whose slave end is reachable at a stable path (a symlink), so that the host
    can open the same name again after an unplug."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master: int | None = None
        self.plug()

    def plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        self._slave = slave  # kept open so the pty survives the host closing its end
        os.set_blocking(master, False)
        self.master = master
        name = os.ttyname(slave)
        tmp = self.link.with_name(self.link.name + ".tmp")
        if tmp.exists() or tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(name)
        tmp.replace(self.link)

    def unplug(self) -> None:
        if self.link.is_symlink():
            self.link.unlink()
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = None

    def read(self) -> bytes:
        if self.master is None:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def write(self, data: bytes) -> None:
        if self.master is None:
            return
        try:
            os.write(self.master, data)
        except (BlockingIOError, OSError):
            pass  # host not reading: like a UART, bytes are lost


class Firmware:
    def __init__(self, args, port, log, x0=None) -> None:
        self.args, self.port, self.log = args, port, log
        self.faults = Faults(args.bit_flip_rate, args.garbage_every, args.partial_every,
                             args.version, args.reset_at, args.unplug_at, args.unplug_for,
                             args.stall_at, args.stall_for)
        self.rng = random.Random(args.seed)
        self.decoder = FrameDecoder()
        self.plant = OrcaPlant()
        self.x = list(x0) if x0 is not None else [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.state = (time.monotonic(), list(self.x), (0.0, 0.0))  # (monotonic t, x, u) together
        # Camera frames taken on the plant's own clock, every capture_period_s of plant time,
        # so a stalled reader delays their delivery but never moves their stamps. A queue:
        # the reader (sim_car's camera) blocks on it instead of polling.
        self.capture_period_s = 0.0
        self.captures: queue.SimpleQueue = queue.SimpleQueue()
        self.u = (0.0, 0.0)
        self.failsafe = True
        self.last_seq: int | None = None
        self.t_new_seq = -1e9
        self.commands_received = 0
        self.resets = 0
        self.seq = {"imu": 0, "wheel": 0, "status": 0}
        self.gyro_bias = args.gyro_bias
        self.t0 = time.monotonic()
        self.clock0 = self.t0
        self.wheel_angle = 0.0

    def pcb_us(self, now: float) -> int:
        return int((now - self.clock0) * 1e6 * (1.0 + self.args.drift_ppm * 1e-6)
                   + self.args.clock_offset_us) & 0xFFFFFFFF

    def emit(self, frame: bytes) -> None:
        f = self.faults
        if f.bit_flip_rate > 0:
            b = bytearray(frame)
            for i in range(len(b)):
                if self.rng.random() < f.bit_flip_rate:
                    b[i] ^= 1 << self.rng.randrange(8)
            frame = bytes(b)
        self.port.write(frame)

    def record(self, kind: str, **data) -> None:
        if self.log:
            self.log.write(json.dumps({"kind": kind, "t": time.monotonic(), **data}) + "\n")

    def handle(self, msg, now: float) -> None:
        if not isinstance(msg, Command):
            return
        self.commands_received += 1
        self.record("command", seq=msg.seq, duty=msg.duty, steering=msg.steering,
                    armed=msg.armed)
        if msg.seq != self.last_seq:
            self.last_seq, self.t_new_seq = msg.seq, now
            if msg.armed:
                self.u = (msg.duty, msg.steering)
                if self.failsafe:
                    self.record("failsafe", active=False)
                self.failsafe = False
            else:
                self.u = (0.0, 0.0)

    def run(self, stop: list | None = None) -> None:
        """Until SIGINT/SIGTERM, or, given `stop`, until something is appended to it (a
        thread cannot take signals)."""
        a, f = self.args, self.faults
        dt_plant = 0.002
        period = {"imu": 1.0 / a.imu_rate, "wheel": 1.0 / a.wheel_rate, "status": 0.1}
        due = {k: self.t0 for k in period}
        t_plant = self.t0
        next_capture = self.t0 + self.capture_period_s
        next_garbage = self.t0 + f.garbage_every if f.garbage_every > 0 else math.inf
        next_partial = self.t0 + f.partial_every if f.partial_every > 0 else math.inf
        reset_done = unplugged = False
        if stop is None:
            stop = []
            signal.signal(signal.SIGINT, lambda *_: stop.append(1))
            signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
        while not stop and (a.duration <= 0 or time.monotonic() - self.t0 < a.duration):
            now = time.monotonic()
            rel = now - self.t0
            # faults that change the link itself
            if f.unplug_at >= 0 and not unplugged and rel >= f.unplug_at:
                self.port.unplug()
                unplugged = True
                self.record("unplug")
            if unplugged and self.port.master is None and rel >= f.unplug_at + f.unplug_for:
                self.port.plug()
                self.record("replug")
            if f.reset_at >= 0 and not reset_done and rel >= f.reset_at:
                reset_done = True
                self.resets += 1
                self.seq = dict.fromkeys(self.seq, 0)
                self.clock0 = now
                self.last_seq = None
                self.record("reset")
            stalled = f.stall_at >= 0 and f.stall_at <= rel < f.stall_at + f.stall_for
            received = [] if stalled else self.decoder.feed(self.port.read())
            if now - t_plant > CATCH_UP_S:
                # This thread was not run (the host stalled, as a real MCU never does): the car
                # lived the gap with the command it held, and the failsafe's neutral after its
                # timeout, before anything that arrives now.
                t_plant, next_capture = self.advance(t_plant, now, dt_plant, next_capture)
            for msg in received:
                self.handle(msg, now)
            t_plant, next_capture = self.advance(t_plant, now, dt_plant, next_capture)
            self.state = (t_plant, self.x, self.u)  # one assignment: readers see a whole sample
            for kind in ("imu", "wheel", "status"):
                if now >= due[kind]:
                    due[kind] += period[kind]
                    if now - due[kind] > 0.1:  # fell far behind: skip, do not burst
                        due[kind] = now + period[kind]
                    self.send(kind, now)
            if now >= next_garbage:
                next_garbage += f.garbage_every
                n_bytes = self.rng.randrange(5, 40)
                self.port.write(bytes(self.rng.randrange(256) for _ in range(n_bytes)))
            if now >= next_partial:
                next_partial += f.partial_every
                frame = encode_imu(ImuSample(0, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
                self.port.write(frame[: len(frame) // 2])
            nxt = min(min(due.values()), t_plant + dt_plant)
            wait = max(0.0, min(0.002, nxt - time.monotonic()))
            if self.port.master is not None and not stalled:
                select.select([self.port.master], [], [], wait)
            else:
                time.sleep(wait)
        if self.log:
            self.log.flush()

    def advance(self, t_plant: float, now: float, dt: float,
                next_capture: float) -> tuple[float, float]:
        """Steps the plant from t_plant up to now, the failsafe tripping at its plant time:
        no new sequence number within the timeout gives neutral. Returns the new t_plant and
        next_capture."""
        while t_plant < now:
            if not self.failsafe and t_plant - self.t_new_seq > self.args.failsafe_timeout:
                self.failsafe = True
                self.u = (0.0, 0.0)
                self.record("failsafe", active=True, t_plant=t_plant)
            self.x = self.plant.step(self.x, self.u, dt)
            t_plant += dt
            if self.capture_period_s > 0 and t_plant >= next_capture - 1e-9:
                self.captures.put((t_plant, self.x, self.u))
                next_capture += self.capture_period_s
        return t_plant, next_capture

    def send(self, kind: str, now: float) -> None:
        a = self.args
        seq = self.seq[kind]
        self.seq[kind] = (seq + 1) & 0xFFFF
        t_us = self.pcb_us(now)
        x = self.x
        if kind == "imu":
            xdot, _ = self.plant.derivatives(x, self.u)
            ax, ay = specific_force(x, xdot)
            n = self.rng.gauss
            s = ImuSample(seq, t_us,
                          (n(0, a.gyro_noise), n(0, a.gyro_noise), x[5] + self.gyro_bias
                           + n(0, a.gyro_noise)),
                          (ax + a.accel_bias + n(0, a.accel_noise), ay + n(0, a.accel_noise),
                           GRAVITY + n(0, a.accel_noise)))
            frame = encode_imu(s, self.faults.version)
            # log what the host can decode: the quantised values
            q = FrameDecoder().feed(frame) if self.faults.version == 1 else [s]
            q = q[0] if q else s
            self.record("imu", seq=seq, t_us=t_us, gyro=list(q.gyro), accel=list(q.accel),
                        true_yaw_rate=x[5])
        elif kind == "wheel":
            omega = x[1] / WHEEL_RADIUS_M
            s = WheelSample(seq, t_us, omega, omega)
            frame = encode_wheel(s, self.faults.version)
            self.record("wheel", seq=seq, t_us=t_us, rear_left=round(omega * 100) / 100)
        else:
            s = FirmwareStatus(seq, self.failsafe, self.resets, self.last_seq or 0,
                               self.commands_received, self.faults.version)
            frame = encode_status(s, self.faults.version)
        self.emit(frame)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="firmware_sim", description=__doc__.split("\n\n")[0])
    ap.add_argument("--link", required=True, help="path of the symlink to the pty's slave end")
    ap.add_argument("--imu-rate", type=float, default=200.0)
    ap.add_argument("--wheel-rate", type=float, default=100.0)
    ap.add_argument("--failsafe-timeout", type=float, default=0.25, help="[s]")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after [s]; 0: never")
    ap.add_argument("--log", default=None, help="JSON-lines log of commands and samples")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gyro-noise", type=float, default=0.005, help="[rad/s]")
    ap.add_argument("--gyro-bias", type=float, default=0.0, help="[rad/s]")
    ap.add_argument("--accel-noise", type=float, default=0.05, help="[m/s^2]")
    ap.add_argument("--accel-bias", type=float, default=0.0, help="x axis [m/s^2]")
    ap.add_argument("--drift-ppm", type=float, default=0.0, help="PCB clock rate error")
    ap.add_argument("--clock-offset-us", type=float, default=0.0)
    ap.add_argument("--bit-flip-rate", type=float, default=0.0)
    ap.add_argument("--garbage-every", type=float, default=0.0)
    ap.add_argument("--partial-every", type=float, default=0.0)
    ap.add_argument("--version", type=int, default=1, help="protocol version to speak")
    ap.add_argument("--reset-at", type=float, default=-1.0)
    ap.add_argument("--unplug-at", type=float, default=-1.0)
    ap.add_argument("--unplug-for", type=float, default=1.0)
    ap.add_argument("--stall-at", type=float, default=-1.0)
    ap.add_argument("--stall-for", type=float, default=1.0)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    link = Path(args.link)
    link.parent.mkdir(parents=True, exist_ok=True)
    port = PtyPort(link)
    log = open(args.log, "w", buffering=1) if args.log else None
    print(f"firmware_sim: serving {link} -> {os.readlink(link)}", flush=True)
    try:
        Firmware(args, port, log).run()
    finally:
        port.unplug()
        if log:
            log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
