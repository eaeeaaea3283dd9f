"""Transports for the bridge: a serial port through pyserial's serial_for_url (a device path,
a pty or socket://), and CAN through python-can with frames from data/orca.dbc (cantools).
Both move the protocol's messages; neither blocks the caller on write."""

from __future__ import annotations

from importlib import resources

import serial

from orca_estimator.bridge.protocol import (
    Command,
    FirmwareStatus,
    FrameDecoder,
    ImuSample,
    WheelSample,
    encode_command,
)


class LinkError(OSError):
    """The port or bus is gone or cannot be opened."""


class SerialLink:
    def __init__(self, url: str, baudrate: int = 460800) -> None:
        self.url, self.baudrate = url, baudrate
        self.port: serial.SerialBase | None = None
        self.decoder = FrameDecoder()
        self.writes_blocked = 0

    @property
    def connected(self) -> bool:
        return self.port is not None

    def open(self) -> None:
        try:
            # write_timeout 0 ("non-blocking") hangs on a full pty in pyserial 3.5; 2 ms
            # raises SerialTimeoutException instead, so a stalled reader cannot stall us.
            self.port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.005,
                                              write_timeout=0.002)
        except (serial.SerialException, OSError, ValueError) as exc:
            self.port = None
            raise LinkError(f"{self.url}: {exc}") from None

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except (serial.SerialException, OSError):
                pass
        self.port = None

    def send(self, command: Command) -> bool:
        """False when the write would block (the frame is dropped, not queued: the next one
        supersedes it)."""
        if self.port is None:
            return False
        try:
            self.port.write(encode_command(command))
            return True
        except serial.SerialTimeoutException:
            self.writes_blocked += 1
            return False
        except (serial.SerialException, OSError) as exc:
            self.close()
            raise LinkError(f"{self.url}: write failed: {exc}") from None

    def receive(self) -> list:
        """Messages read within the read timeout (5 ms)."""
        if self.port is None:
            return []
        try:
            data = self.port.read(max(1, self.port.in_waiting))
            waiting = self.port.in_waiting if data else 0
            if waiting:  # woken by a frame's first byte: take the rest of it in this turn
                data += self.port.read(waiting)
        except (serial.SerialException, OSError, TypeError) as exc:
            self.close()
            raise LinkError(f"{self.url}: read failed: {exc}") from None
        return self.decoder.feed(data) if data else []


def load_dbc():
    import cantools

    text = resources.files("orca_estimator").joinpath("data/orca.dbc").read_text()
    return cantools.database.load_string(text, database_format="dbc")


class CanLink:
    """The same messages as CAN frames (data/orca.dbc). The IMU sample spans three frames
    (gyro, accel, time), joined by their 8-bit sequence number."""

    def __init__(self, interface: str = "virtual", channel: str = "orca", **kwargs) -> None:
        self.interface, self.channel, self.kwargs = interface, channel, kwargs
        self.db = load_dbc()
        self.bus = None
        self._partial: dict[int, dict] = {}
        self.writes_blocked = 0
        self.decode_errors = 0

    @property
    def connected(self) -> bool:
        return self.bus is not None

    def open(self) -> None:
        import can

        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel, **self.kwargs)
        except (can.CanError, OSError, ValueError) as exc:
            self.bus = None
            raise LinkError(f"CAN {self.interface}:{self.channel}: {exc}") from None

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
        self.bus = None

    def _send(self, name: str, values: dict) -> bool:
        import can

        msg = self.db.get_message_by_name(name)
        frame = can.Message(arbitration_id=msg.frame_id, data=msg.encode(values),
                            is_extended_id=False)
        try:
            self.bus.send(frame, timeout=0.0)
            return True
        except can.CanOperationError:
            self.writes_blocked += 1
            return False

    def send(self, command: Command) -> bool:
        if self.bus is None:
            return False
        return self._send("ORCA_COMMAND", {
            "seq": command.seq & 0xFFFF, "throttle": command.duty,
            "steering": command.steering, "armed": int(command.armed), "version": 1})

    def receive(self) -> list:
        import can

        if self.bus is None:
            return []
        out = []
        try:
            frame = self.bus.recv(timeout=0.005)
        except can.CanError as exc:
            self.close()
            raise LinkError(f"CAN: {exc}") from None
        while frame is not None:
            out.extend(self._decode(frame))
            frame = self.bus.recv(timeout=0.0)
        return out

    def _decode(self, frame) -> list:
        try:
            msg = self.db.get_message_by_frame_id(frame.arbitration_id)
            v = msg.decode(frame.data, decode_choices=False)
        except (KeyError, ValueError) as exc:  # unknown id, short frame, out of range
            self.decode_errors += 1
            del exc
            return []
        name = msg.name
        if name == "ORCA_COMMAND":
            return [Command(int(v["seq"]), float(v["throttle"]), float(v["steering"]),
                            bool(v["armed"]))]
        if name == "ORCA_WHEEL":  # no room for a sequence number in 8 bytes
            return [WheelSample(0, int(v["t_us"]), float(v["rear_left"]),
                                float(v["rear_right"]))]
        if name == "ORCA_STATUS":
            return [FirmwareStatus(int(v["seq"]), bool(v["failsafe"]), int(v["resets"]),
                                   int(v["last_command_seq"]), int(v["commands_received"]),
                                   int(v["version"]))]
        part = self._partial.setdefault(int(v["seq"]), {})
        part[name] = v
        if len(part) == 3:
            del self._partial[int(v["seq"])]
            g, a, t = part["ORCA_IMU_GYRO"], part["ORCA_IMU_ACCEL"], part["ORCA_IMU_TIME"]
            return [ImuSample(int(v["seq"]), int(t["t_us"]),
                              (float(g["gx"]), float(g["gy"]), float(g["gz"])),
                              (float(a["ax"]), float(a["ay"]), float(a["az"])))]
        if len(self._partial) > 16:  # pieces whose siblings were lost
            self._partial.pop(next(iter(self._partial)))
        return []

    def send_sample(self, s) -> None:
        """Firmware side: an IMU or wheel sample, or a status, as CAN frames."""
        if isinstance(s, ImuSample):
            seq = s.seq & 0xFF
            self._send("ORCA_IMU_GYRO", {"seq": seq, "gx": s.gyro[0], "gy": s.gyro[1],
                                         "gz": s.gyro[2]})
            self._send("ORCA_IMU_ACCEL", {"seq": seq, "ax": s.accel[0], "ay": s.accel[1],
                                          "az": s.accel[2]})
            self._send("ORCA_IMU_TIME", {"seq": seq, "t_us": s.t_us & 0xFFFFFFFF})
        elif isinstance(s, WheelSample):
            self._send("ORCA_WHEEL", {"t_us": s.t_us & 0xFFFFFFFF,
                                      "rear_left": s.rear_left, "rear_right": s.rear_right})
        elif isinstance(s, FirmwareStatus):
            self._send("ORCA_STATUS", {"seq": s.seq & 0xFF, "failsafe": int(s.failsafe),
                                       "resets": s.resets & 0xFF,
                                       "last_command_seq": s.last_command_seq & 0xFFFF,
                                       "commands_received": s.commands_received & 0xFFFF,
                                       "version": s.version})
