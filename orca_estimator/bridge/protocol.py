"""The ORCA serial link protocol, version 1 (docs/protocol.md): framing, CRC, messages.

Frame on the wire: 0x00 | COBS(body) | 0x00, with
body = version u8 | type u8 | seq u16 | payload | crc u16, all little endian, and crc the
CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of version..payload. A 0x00 before and after each
frame means a corrupted frame costs only itself; init 0xFFFF catches a flipped leading
delimiter, which a zero-init CRC cannot see.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

from cobs import cobs

VERSION = 1
DELIM = b"\x00"
MAX_BODY = 64

CMD_COMMAND = 0x01  # host -> car
MSG_IMU = 0x10  # car -> host
MSG_WHEEL = 0x11
MSG_STATUS = 0x12

FLAG_ARMED = 0x01

# Fixed-point scales (documented in docs/protocol.md)
DUTY_SCALE = 10_000  # D in [-1, 1] as int16 / 10 000
STEER_SCALE = 10_000  # delta [rad] as int16 / 10 000 (+-3.27 rad)
GYRO_SCALE = 1_000  # rad/s as int16 / 1 000 (+-32.7 rad/s)
ACCEL_SCALE = 100  # m/s^2 as int16 / 100 (+-327 m/s^2)
WHEEL_SCALE = 100  # rad/s as int16 / 100 (+-327 rad/s)

_HDR = struct.Struct("<BBH")
_CMD = struct.Struct("<Bhh")
_IMU = struct.Struct("<Ihhhhhh")
_WHEEL = struct.Struct("<Ihh")
_STATUS = struct.Struct("<BBHHI")


class ProtocolError(ValueError):
    pass


def crc16(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing (the `cobs` package): the result has no 0x00."""
    return cobs.encode(data)


def cobs_decode(data: bytes) -> bytes:
    try:
        return cobs.decode(data)
    except cobs.DecodeError as exc:
        raise ProtocolError(f"bad COBS frame: {exc}") from None


def encode_frame(msg_type: int, seq: int, payload: bytes, version: int = VERSION) -> bytes:
    body = _HDR.pack(version, msg_type, seq & 0xFFFF) + payload
    body += struct.pack("<H", crc16(body))
    return DELIM + cobs_encode(body) + DELIM


@dataclass(frozen=True)
class Command:
    seq: int
    duty: float
    steering: float  # [rad]
    armed: bool


@dataclass(frozen=True)
class ImuSample:
    seq: int
    t_us: int  # PCB clock [us], wraps at 2^32
    gyro: tuple[float, float, float]  # [rad/s], car frame x forward, y left, z up
    accel: tuple[float, float, float]  # [m/s^2], specific force, same axes


@dataclass(frozen=True)
class WheelSample:
    seq: int
    t_us: int
    rear_left: float  # [rad/s]
    rear_right: float


@dataclass(frozen=True)
class FirmwareStatus:
    seq: int
    failsafe: bool
    resets: int  # firmware boot count
    last_command_seq: int
    commands_received: int
    version: int = VERSION


def _i16(x: float, scale: int) -> int:
    return max(-32768, min(32767, int(round(x * scale))))


def encode_command(c: Command) -> bytes:
    payload = _CMD.pack(FLAG_ARMED if c.armed else 0, _i16(c.duty, DUTY_SCALE),
                        _i16(c.steering, STEER_SCALE))
    return encode_frame(CMD_COMMAND, c.seq, payload)


def encode_imu(s: ImuSample, version: int = VERSION) -> bytes:
    g = [_i16(v, GYRO_SCALE) for v in s.gyro]
    a = [_i16(v, ACCEL_SCALE) for v in s.accel]
    return encode_frame(MSG_IMU, s.seq, _IMU.pack(s.t_us & 0xFFFFFFFF, *g, *a), version)


def encode_wheel(s: WheelSample, version: int = VERSION) -> bytes:
    return encode_frame(MSG_WHEEL, s.seq, _WHEEL.pack(s.t_us & 0xFFFFFFFF,
                        _i16(s.rear_left, WHEEL_SCALE), _i16(s.rear_right, WHEEL_SCALE)),
                        version)


def encode_status(s: FirmwareStatus, version: int = VERSION) -> bytes:
    return encode_frame(MSG_STATUS, s.seq, _STATUS.pack(
        1 if s.failsafe else 0, s.resets & 0xFF, s.last_command_seq & 0xFFFF,
        s.commands_received & 0xFFFF, 0), version)


def decode_body(body: bytes):
    """A checked frame body -> Command, ImuSample, WheelSample or FirmwareStatus."""
    version, msg_type, seq = _HDR.unpack_from(body, 0)
    payload = body[4:-2]
    try:
        if msg_type == CMD_COMMAND:
            flags, d, s = _CMD.unpack(payload)
            return Command(seq, d / DUTY_SCALE, s / STEER_SCALE, bool(flags & FLAG_ARMED))
        if msg_type == MSG_IMU:
            t, gx, gy, gz, ax, ay, az = _IMU.unpack(payload)
            return ImuSample(seq, t, (gx / GYRO_SCALE, gy / GYRO_SCALE, gz / GYRO_SCALE),
                             (ax / ACCEL_SCALE, ay / ACCEL_SCALE, az / ACCEL_SCALE))
        if msg_type == MSG_WHEEL:
            t, rl, rr = _WHEEL.unpack(payload)
            return WheelSample(seq, t, rl / WHEEL_SCALE, rr / WHEEL_SCALE)
        if msg_type == MSG_STATUS:
            fs, resets, last, count, _ = _STATUS.unpack(payload)
            return FirmwareStatus(seq, bool(fs), resets, last, count, version)
    except struct.error:
        raise ProtocolError(f"type 0x{msg_type:02x}: payload of {len(payload)} bytes") from None
    raise ProtocolError(f"unknown message type 0x{msg_type:02x}")


@dataclass
class DecoderStats:
    frames: int = 0
    bytes: int = 0
    crc_errors: int = 0
    framing_errors: int = 0  # bad COBS, too short or too long
    version_errors: int = 0
    unknown_type: int = 0
    last_version_seen: int = VERSION


@dataclass
class FrameDecoder:
    """Feed bytes as they come; get whole, checked messages back. Resynchronises on the next
    0x00 after garbage or a corrupted frame."""

    stats: DecoderStats = field(default_factory=DecoderStats)
    _buf: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list:
        self.stats.bytes += len(data)
        self._buf += data
        out = []
        while True:
            i = self._buf.find(0)
            if i < 0:
                if len(self._buf) > 4 * MAX_BODY:  # no delimiter for too long: garbage
                    self.stats.framing_errors += 1
                    del self._buf[:]
                break
            chunk = bytes(self._buf[:i])
            del self._buf[: i + 1]
            if not chunk:
                continue  # back-to-back delimiters
            msg = self._frame(chunk)
            if msg is not None:
                out.append(msg)
        return out

    def _frame(self, chunk: bytes):
        st = self.stats
        if len(chunk) > 2 * MAX_BODY:
            st.framing_errors += 1
            return None
        try:
            body = cobs_decode(chunk)
        except ProtocolError:
            st.framing_errors += 1
            return None
        if len(body) < 6:
            st.framing_errors += 1
            return None
        (crc,) = struct.unpack_from("<H", body, len(body) - 2)
        if crc16(body[:-2]) != crc:
            st.crc_errors += 1
            return None
        if body[0] != VERSION:
            st.version_errors += 1
            st.last_version_seen = body[0]
            return None
        try:
            msg = decode_body(body)
        except ProtocolError:
            st.unknown_type += 1
            return None
        st.frames += 1
        return msg
