"""The link protocol, its CAN form and the PCB clock mapping, without ROS."""

import itertools
import random

import pytest

from orca_estimator.bridge.clock_sync import WRAP, ClockSync
from orca_estimator.bridge.protocol import (
    Command,
    FirmwareStatus,
    FrameDecoder,
    ImuSample,
    WheelSample,
    cobs_decode,
    cobs_encode,
    encode_command,
    encode_imu,
    encode_status,
    encode_wheel,
)


def test_cobs_round_trip_has_no_zero_bytes():
    rng = random.Random(3)
    for n in list(range(300)) + [253, 254, 255, 508, 509, 1000]:
        data = bytes(rng.choice([0, rng.randrange(256)]) for _ in range(n))
        enc = cobs_encode(data)
        assert 0 not in enc
        assert cobs_decode(enc) == data


def _imu(i: int) -> ImuSample:
    return ImuSample(i & 0xFFFF, i * 2000, (i * 1e-3 % 30, -0.5, 1.25), (0.5, -9.0, 9.81))


def test_no_corrupted_frame_is_accepted_and_good_ones_all_pass():
    rng = random.Random(7)
    stream, corrupted = bytearray(), set()
    n = 20_000
    for i in range(n):
        f = bytearray(encode_imu(_imu(i)))
        if rng.random() < 0.1:  # one or more random bit flips anywhere, delimiters included
            for _ in range(rng.randint(1, 3)):
                f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            corrupted.add(i)
        stream += f
    dec = FrameDecoder()
    out = []
    for k in range(0, len(stream), 97):  # arbitrary read sizes
        out += dec.feed(bytes(stream[k:k + 97]))
    expected = {i & 0xFFFF: FrameDecoder().feed(encode_imu(_imu(i)))[0] for i in range(n)}
    assert all(m == expected[m.seq] for m in out)  # nothing corrupted got through
    clean = {i for i in range(n) if i not in corrupted}
    assert {m.seq for m in out} >= {i & 0xFFFF for i in clean}  # every clean frame did
    assert dec.stats.crc_errors + dec.stats.framing_errors > 0


def test_resynchronises_after_garbage_partial_frames_and_bursts():
    dec = FrameDecoder()
    good = [encode_command(Command(i, 0.1 * (i % 10), -0.1, True)) for i in range(50)]
    stream = b""
    for i, f in enumerate(good):
        stream += f
        if i % 7 == 0:
            stream += bytes(range(1, 60))  # garbage without a delimiter
        if i % 11 == 0:
            stream += f[: len(f) // 2]  # a frame cut short
    stream += b"".join(good) * 3  # a burst
    out = dec.feed(stream)
    assert [m.seq for m in out] == list(range(50)) + list(range(50)) * 3


def test_wrong_version_is_counted_not_decoded():
    dec = FrameDecoder()
    out = dec.feed(encode_imu(_imu(1), version=2) + encode_status(FirmwareStatus(0, False, 0,
                                                                                 0, 0), 2))
    assert out == [] and dec.stats.version_errors == 2 and dec.stats.last_version_seen == 2


def test_messages_round_trip_with_their_scales():
    dec = FrameDecoder()
    frames = (encode_command(Command(9, 0.3141, -0.2718, True)) + encode_wheel(
        WheelSample(4, 77, 123.45, -3.21)) + encode_status(FirmwareStatus(2, True, 3, 9, 100)))
    cmd, wheel, status = dec.feed(frames)
    assert cmd == Command(9, 0.3141, -0.2718, True)
    assert wheel.rear_left == pytest.approx(123.45) and wheel.rear_right == pytest.approx(-3.21)
    assert status.failsafe and status.resets == 3 and status.commands_received == 100


def test_can_frames_from_the_dbc_round_trip():
    pytest.importorskip("can")
    from orca_estimator.bridge.links import CanLink

    host, car = CanLink("virtual", "orca_test"), CanLink("virtual", "orca_test")
    host.open()
    car.open()
    try:
        host.send(Command(300, 0.5, -0.2, True))
        assert car.receive() == [Command(300, 0.5, -0.2, True)]
        s = ImuSample(7, 123456, (0.1, -0.2, 3.0), (1.0, -9.81, 9.81))
        car.send_sample(s)
        car.send_sample(WheelSample(0, 99, 12.3, -4.5))
        got = host.receive()
        assert got[0] == s
        assert got[1].rear_left == pytest.approx(12.3)
    finally:
        host.close()
        car.close()


def test_clock_sync_recovers_offset_and_drift_despite_delays():
    rng = random.Random(1)
    sync = ClockSync()
    drift, offset = 150e-6, 1234.5678  # 150 ppm fast, host time of PCB zero
    errs = []
    for k in range(2000):  # 10 s at 200 Hz
        t_true = k * 0.005
        t_us = int(t_true * 1e6)
        host = offset + t_true * (1 + drift) + rng.expovariate(1 / 0.0015)  # read late
        stamp = sync.add(t_us, host)
        if k > 400:
            errs.append(stamp - (offset + t_true * (1 + drift)))
    assert max(abs(e) for e in errs) < 0.5e-3  # stamps say when the sample was taken
    assert sync.drift_ppm == pytest.approx(150.0, abs=30.0)


def test_clock_sync_starting_while_starved_does_not_jump_later():
    """The first reads after a reset come 45 ms late (the bridge was starved), then promptly,
    then late again now and then: the stamps keep the 5 ms sampling period (no jump of the
    starved start's delay) and never run ahead of the reads."""
    sync = ClockSync()
    stamps, reads = [], []
    for k in range(400):
        t_true = k * 0.005
        delay = 0.045 if k < 30 else (0.03 if k % 37 == 0 else 0.0005)
        reads.append(100.0 + t_true + delay)
        stamps.append(sync.add(int(t_true * 1e6), reads[-1]))
    gaps = [b - a for a, b in itertools.pairwise(stamps[30:])]
    assert max(gaps) < 0.0055 and min(gaps) > 0.0045, (max(gaps), min(gaps))
    assert all(s <= r for s, r in zip(stamps, reads))


def test_clock_sync_handles_the_32_bit_wrap_and_a_firmware_reset():
    sync = ClockSync()
    t0 = WRAP - 50_000
    stamps = [sync.add((t0 + k * 5000) % WRAP, 100.0 + k * 0.005) for k in range(40)]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # monotonic across the wrap
    sync.add(1000, 101.0)  # the PCB restarted its clock
    assert sync.resets == 1
