"""orca_import_csv: a motion-capture log (DART's layout) -> a bag that replay takes, with the
camera stamps rebuilt on the frame grid and the car clock's offset found from the gyro."""

import csv
import math

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from orca_estimator.cli.import_csv import main as import_main
from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.offline.csv_import import (
    ColumnMap,
    CsvImportError,
    fitting_map,
    import_csv,
    load_maps,
    shipped_maps,
)
from orca_estimator.offline.replay import replay

EPOCH = 1726473600.0
CAR_CLOCK = 0.5  # the car's clock reads this at the log's start
LATENCY = 0.05  # a car sample reaches the log this long after it was measured
COLUMNS = ["elapsed time sensors", "acc x (IMU)", "acc y (IMU)", "W (IMU)", "vel encoder",
           "safety_value", "throttle", "steering", "vicon time", "vicon x", "vicon y",
           "vicon yaw"]


def _write_log(path, rng, seconds=20.0, corrupt_row=True, switch_off_s=math.inf):
    """A car on a wavy circle, logged as DART logs: 100 Hz Vicon rows with jittered receive
    times; car-side columns at 10 Hz, held, on their own clock. From switch_off_s on, the
    dead-man switch is released while the throttle column still asks for 0.3."""
    t = np.arange(int(seconds * 100)) * 0.01
    r = 1.0 + 0.8 * np.sin(0.9 * t)  # yaw rate
    yaw = np.cumsum(r) * 0.01
    v = 1.2
    x, y = np.cumsum(v * np.cos(yaw)) * 0.01, np.cumsum(v * np.sin(yaw)) * 0.01
    recv = EPOCH + t + rng.normal(0.0, 3e-4, len(t))
    rows = []
    for k, tk in enumerate(t):
        j = math.floor((tk - LATENCY) / 0.1 + 1e-9)  # newest car sample that has arrived
        tj = j * 0.1
        car = [tj + CAR_CLOCK, 0.1, v * np.interp(tj, t, r),
               np.interp(tj, t, r), v, float(tj < switch_off_s), 0.3, 0.1] if j >= 0 \
            else [0.0] * 8
        rows.append([*car, recv[k], x[k], y[k], math.remainder(yaw[k], 2 * math.pi)])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows(rows[:500])
        if corrupt_row:
            f.write("0.1,0.2,not-a-number\n")
        w.writerows(rows[500:])
    return t, recv


@pytest.fixture
def cmap(tmp_path):
    doc = yaml.safe_load(open(default_params_path().parent / "csv_dart.yaml"))
    return ColumnMap.load(default_params_path().parent / "csv_dart.yaml"), doc


def test_import_rebuilds_the_clocks_and_replays(tmp_path, rng, cmap):
    t, _recv = _write_log(tmp_path / "log.csv", rng)
    bag = tmp_path / "log.mcap"
    rep = import_csv(tmp_path / "log.csv", cmap[0], bag)
    assert rep.frames == len(t) and rep.frames_missing == 0
    assert rep.stamp_jitter_s == pytest.approx(3e-4, rel=0.3)
    # camera time = car time + offset, at the moment of measurement
    assert rep.car_offset_s == pytest.approx(EPOCH - CAR_CLOCK, abs=0.005)
    assert rep.arrival_offset_s - rep.car_offset_s == pytest.approx(LATENCY, abs=0.011)
    # an independent reader sees the rig's topics and types, stamps on the 10 ms grid
    topics, stamps = {}, []
    with open(bag, "rb") as f:
        for schema, channel, _msg, ros in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            topics[channel.topic] = schema.name
            if channel.topic == "/camera/pose":
                stamps.append(ros.header.stamp.sec + ros.header.stamp.nanosec * 1e-9)
    assert topics == {"/camera/pose": "geometry_msgs/msg/PoseStamped",
                      "/command": "sensor_msgs/msg/JointState",
                      "/imu/data_raw": "sensor_msgs/msg/Imu",
                      "/wheel_speeds": "sensor_msgs/msg/JointState"}
    d = np.diff(stamps)
    assert np.all(np.abs(d - 0.01) < 1e-6) and len(stamps) == len(t)
    s = replay(bag, load_params(default_params_path()))
    assert s.counters["ekf"].accepted > 0.95 * s.frames


def test_a_log_that_does_not_fit_the_map_is_a_clear_error(tmp_path, rng, cmap, capsys):
    path = tmp_path / "log.csv"
    path.write_text("vicon time,vicon x\n1.0,2.0\n")
    with pytest.raises(CsvImportError, match="no column"):
        import_csv(path, cmap[0], tmp_path / "x.mcap")
    cols = default_params_path().parent / "csv_dart.yaml"
    assert import_main([str(path), str(tmp_path / "x.mcap"), "--columns", str(cols)]) == 2
    assert "no column" in capsys.readouterr().err


def _topics(bag):
    with open(bag, "rb") as f:
        return {c.topic for _s, c, _m in make_reader(f).iter_messages()}


def test_each_log_is_read_with_the_map_that_fits_it(tmp_path, rng, capsys):
    """A folder of the rig's logs in its two layouts: with no --columns, each is read with the
    shipped map that reads most of its columns. The 2025 map fits a 2024 log too (its columns
    are a subset) but would lose its car side; a log that neither fits is refused, saying what
    each map misses."""
    _write_log(tmp_path / "y2024.csv", rng, seconds=6.0)
    n = 200
    with open(tmp_path / "y2025.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["vicon time", "vicon x", "vicon y", "vicon yaw", "throttle", "steering",
                    "safety_value", "vx body"])
        w.writerows(zip(np.arange(n) * 0.01, 0.01 * np.arange(n), np.zeros(n), np.zeros(n),
                        np.full(n, 0.3), np.zeros(n), np.ones(n), np.ones(n)))
    maps = load_maps(shipped_maps())
    for order in (maps, maps[::-1]):  # whichever order the maps come in
        assert fitting_map(tmp_path / "y2024.csv", order)[0].name == "csv_dart.yaml"
        assert fitting_map(tmp_path / "y2025.csv", order)[0].name == "csv_dart_2025.yaml"
    for log, used, topics in (
            ("y2024", "csv_dart.yaml", {"/camera/pose", "/command", "/imu/data_raw",
                                        "/wheel_speeds"}),
            ("y2025", "csv_dart_2025.yaml", {"/camera/pose", "/command"})):
        bag = tmp_path / f"{log}.mcap"
        assert import_main([str(tmp_path / f"{log}.csv"), str(bag)]) == 0
        assert f"column map: {shipped_maps()[0].parent / used}" in capsys.readouterr().out
        assert _topics(bag) == topics
    (tmp_path / "other.csv").write_text("time,x,y,yaw\n0.0,1.0,2.0,0.1\n")
    assert import_main([str(tmp_path / "other.csv"), str(tmp_path / "o.mcap")]) == 2
    err = capsys.readouterr().err
    assert "no column map fits it" in err
    assert "csv_dart.yaml needs" in err and "csv_dart_2025.yaml needs ['vicon time'" in err
    assert not (tmp_path / "o.mcap").exists()


def test_bad_rows_and_poses_are_counted_and_kept_as_no_fix_and_a_bad_map_says_where(
        tmp_path, rng, cmap, capsys):
    t, _recv = _write_log(tmp_path / "log.csv", rng)
    lines = (tmp_path / "log.csv").read_bytes().split(b"\n")
    for k, col, value in ((801, -1, b"inf"), (901, -3, b"nan")):  # a yaw, an x
        fields = lines[k].split(b",")
        fields[col] = value
        lines[k] = b",".join(fields)
    lines.insert(1200, b"\xff\xfe\x00 not text")
    (tmp_path / "bad.csv").write_bytes(b"\n".join(lines))
    bag = tmp_path / "bad.mcap"
    rep = import_csv(tmp_path / "bad.csv", cmap[0], bag)
    assert rep.frames == len(t)  # no frame lost for the rows around the bad ones
    assert "2 row(s) that do not parse as numbers" in " ".join(rep.notes)
    assert "2 frame(s) with a pose that is not finite" in " ".join(rep.notes)
    # the yaw that is not finite does not end the gyro's timing
    assert rep.car_offset_s == pytest.approx(EPOCH - CAR_CLOCK, abs=0.005)
    nan_frames = 0
    with open(bag, "rb") as f:
        for _s, channel, _m, ros in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic == "/camera/pose":
                p, q = ros.pose.position, ros.pose.orientation
                nan_frames += not all(map(math.isfinite, (p.x, p.y, q.z, q.w)))
    assert nan_frames == 2
    s = replay(bag, load_params(default_params_path()))
    assert s.counters["ekf"].rejected_nonfinite == 2
    before = (tmp_path / "bad.csv").read_bytes()  # the bag named as the log itself: refused
    assert import_main([str(tmp_path / "bad.csv"), str(tmp_path / "bad.csv"), "--columns",
                        str(default_params_path().parent / "csv_dart.yaml")]) == 2
    assert "would write over its own input" in capsys.readouterr().err
    assert (tmp_path / "bad.csv").read_bytes() == before
    broken = tmp_path / "broken_map.yaml"
    broken.write_text("camera:\n  time: [vicon time\n")
    assert import_main([str(tmp_path / "bad.csv"), str(tmp_path / "x.mcap"), "--columns",
                        str(broken)]) == 2
    assert "not valid YAML" in capsys.readouterr().err


def test_a_corrupt_car_clock_value_is_left_out_not_a_crash(tmp_path, rng, cmap):
    """A car-side row whose clock reads 1e30, inf or 30 years on (a corrupt field) would
    stamp its sample anywhere; stamped, it overflowed the message's time and the import
    failed. Such samples are left out and counted; the others import as before."""
    _write_log(tmp_path / "log.csv", rng, seconds=8.0, corrupt_row=False)
    clean = import_csv(tmp_path / "log.csv", cmap[0], tmp_path / "clean.mcap")
    with open(tmp_path / "log.csv", newline="") as f:
        rows = list(csv.reader(f))
    col = rows[0].index("elapsed time sensors")
    for k, v in ((200, "1e30"), (400, "inf"), (600, "1e9")):
        rows[k][col] = v  # a value unlike its neighbours': a new car sample there
    with open(tmp_path / "bad.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    rep = import_csv(tmp_path / "bad.csv", cmap[0], tmp_path / "bad.mcap")
    assert any("3 sample(s) whose clock" in n for n in rep.notes), rep.notes
    assert rep.car_offset_s == pytest.approx(clean.car_offset_s, abs=0.002)
    cams, imus = [], []
    with open(tmp_path / "bad.mcap", "rb") as f:
        for _s, channel, _m, ros in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            stamp = ros.header.stamp.sec + ros.header.stamp.nanosec * 1e-9
            (cams if channel.topic == "/camera/pose" else imus).append((channel.topic, stamp))
    imu = [t for topic, t in imus if topic == "/imu/data_raw"]
    assert len(imu) >= clean.car_samples - 3 * 2  # a corrupt value may start two samples
    assert min(imu) >= cams[0][1] - 1.0 and max(imu) <= cams[-1][1] + 1.0


def test_the_dead_man_switch_cuts_the_throttle(tmp_path, rng, cmap):
    """DART's logs keep the throttle asked for after the operator lets go of the switch; the car
    stands still. The bag's commands must say D = 0 there, or the model drives a parked car."""
    _write_log(tmp_path / "log.csv", rng, seconds=10.0, switch_off_s=6.0)
    rep = import_csv(tmp_path / "log.csv", cmap[0], tmp_path / "log.mcap")
    duty = {}
    with open(tmp_path / "log.mcap", "rb") as f:
        for _s, channel, _m, ros in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic == "/command":
                t = ros.header.stamp.sec + ros.header.stamp.nanosec * 1e-9 - EPOCH
                duty[round(t, 2)] = ros.position[0]
    on = [d for t, d in duty.items() if t < 5.9]
    off = [d for t, d in duty.items() if t > 6.1]
    assert on and off and all(d == pytest.approx(0.3) for d in on)
    assert all(d == 0.0 for d in off)
    assert any("dead-man switch (safety_value) was off" in n for n in rep.notes)
    # a log without the switch's column: the throttle as logged, and said so
    rows = (tmp_path / "log.csv").read_text().splitlines()
    keep = [i for i, c in enumerate(rows[0].split(",")) if c != "safety_value"]
    (tmp_path / "bare.csv").write_text("\n".join(
        ",".join(r.split(",")[i] for i in keep if i < len(r.split(","))) for r in rows) + "\n")
    rep = import_csv(tmp_path / "bare.csv", cmap[0], tmp_path / "bare.mcap")
    assert any("no 'safety_value' column" in n for n in rep.notes)


def test_a_late_frame_and_the_next_one_on_time_keep_both_slots():
    """A frame that reached the log 7.5 ms late lands in the next frame's slot, and the next
    one, on time, in the same. Dropping one of them and stamping the other a slot late (as
    DART's July logs showed) halves the speed that frame implies; the filter took it. Both
    are kept, each in its own slot."""
    from orca_estimator.offline.csv_import import grid_stamps

    rng = np.random.default_rng(3)
    t = 100.0 + np.arange(200) * 0.01 + rng.normal(0.0, 3e-4, 200)
    t[50] += 0.0075
    t[120] += 0.0075
    t[121] -= 0.001
    slot, stamps, keep = grid_stamps(t, 0.01)
    assert keep.all() and np.array_equal(slot, np.arange(200))
    assert np.abs(stamps - (100.0 + slot * 0.01)).max() < 1e-3
    # a burst after a stall, with no slot free near it: one frame is dropped, none reordered
    t2 = 100.0 + np.arange(60) * 0.01
    t2[30:33] = t2[32] + 0.0049
    slot2, _, keep2 = grid_stamps(t2, 0.01)
    assert np.all(np.diff(slot2) > 0) and keep2.sum() >= 58


@pytest.mark.parametrize("rate_hz", [100.0, 20.0])
def test_commands_logged_with_the_poses_are_stamped_with_their_frames(tmp_path, rng, rate_hz):
    """DART's 2025 layout: no car stream, the PC logged each command with the Vicon row, times
    from the log's start. The map has no car.time; every row's command is kept, at the stamp
    of its frame, and the throttle is cut where the dead-man switch is off. Some of these logs
    were resampled to 20 Hz under the same map (camera.rate_hz 100): they are stamped at their
    own rate, and the importer says so."""
    n = 300
    t = np.arange(n) / rate_hz + rng.normal(0.0, 3e-4, n)
    t[0] = 0.0
    throttle = np.where(np.arange(n) < 150, 0.4, 0.2)
    safety = (np.arange(n) < 250).astype(float)
    steering = np.linspace(-0.5, 0.5, n)
    path = tmp_path / "log.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["vicon time", "vicon x", "vicon y", "vicon yaw", "throttle", "steering",
                    "safety_value"])
        w.writerows(zip(t, 0.01 * np.arange(n), np.zeros(n), np.zeros(n), throttle, steering,
                        safety))
    cmap = ColumnMap.load(default_params_path().parent / "csv_dart_2025.yaml")
    assert cmap.car_time is None
    rep = import_csv(path, cmap, tmp_path / "log.mcap")
    assert rep.frames == n and rep.frames_missing == 0
    assert any("20.0 Hz" in note for note in rep.notes) == (rate_hz == 20.0)
    cams, cmds = [], []
    with open(tmp_path / "log.mcap", "rb") as f:
        for _s, channel, _m, ros in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            stamp = ros.header.stamp.sec * 10**9 + ros.header.stamp.nanosec
            if channel.topic == "/camera/pose":
                cams.append(stamp)
            elif channel.topic == "/command":
                cmds.append((stamp, ros.position[0], ros.position[1]))
    assert [c[0] for c in cmds] == cams and len(cams) == n
    assert np.allclose(np.diff(cams) * 1e-9, 1.0 / rate_hz, atol=1e-3 / rate_hz)
    duty = np.array([c[1] for c in cmds])
    assert np.allclose(duty[:150], 0.4) and np.allclose(duty[150:250], 0.2)
    assert np.all(duty[250:] == 0.0)
    delta = np.array([c[2] for c in cmds])
    assert np.all(np.diff(delta) > 0) and delta[0] < -0.1 < 0.1 < delta[-1]


def _edit_camera_times(path, edit):
    """Rewrite the log's `vicon time` column with edit(times) (NaN written as 'nan')."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    col = rows[0].index("vicon time")
    body = [r for r in rows[1:] if len(r) == len(rows[0])]
    times = edit(np.array([float(r[col]) for r in body]))
    for r, tk in zip(body, times):
        r[col] = repr(float(tk))
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([rows[0], *body])


def test_receive_times_a_little_out_of_order_keep_the_rows_order(tmp_path, rng, cmap):
    """Frames that reached the log together can carry receive times that go back by a fraction
    of a frame (DART's 4 September 12_11_23: 0.45 ms). The rows are in the tracker's order:
    the log imports with every frame in its slot. A row without a camera time is left out and
    said so; a clock that jumps back by seconds is a clear error that says where."""
    path = tmp_path / "log.csv"
    t, _ = _write_log(path, rng, seconds=6.0, corrupt_row=False)

    def queued(times):
        times = times.copy()
        for k in (100, 250, 400):
            times[k] = times[k + 1] + 0.0004  # late, and received after the next one
        times[300] = math.nan
        return times

    _edit_camera_times(path, queued)
    rep = import_csv(path, cmap[0], tmp_path / "log.mcap")
    assert rep.frames == len(t) - 1 and rep.frames_missing == 1
    assert any("without a finite camera time" in n for n in rep.notes)
    stamps = []
    with open(tmp_path / "log.mcap", "rb") as f:
        for _s, channel, _m, ros in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic == "/camera/pose":
                stamps.append(ros.header.stamp.sec + ros.header.stamp.nanosec * 1e-9)
    stamps.sort()  # the bag is in receive order: a queued frame comes after the next one
    slots = np.round((np.array(stamps) - stamps[0]) / 0.01).astype(int)
    assert np.array_equal(slots, np.delete(np.arange(len(t)), 300))

    def jumped(times):
        times = times.copy()
        times[200:] -= 2.0
        return times

    _edit_camera_times(path, jumped)
    with pytest.raises(CsvImportError, match=r"goes back by 1\.99\d s after row 200"):
        import_csv(path, cmap[0], tmp_path / "jumped.mcap")


def test_frames_queued_through_a_stall_are_placed_by_the_path_they_lie_on():
    """After a stall the tracker's frames reach the log together, some lost (DART's 9
    September 14_12_45: 18 frames within 0.3 ms after 0.3 s without one, some 2 and 3 frames
    apart). Their receive times say only that they were taken before; the car's path says how
    far apart. Every one gets its true slot; by receive times alone, the 303 ms would be
    lost and the burst's frames stamped up to 0.2 s late."""
    from orca_estimator.offline.csv_import import grid_stamps

    rng = np.random.default_rng(5)
    true = np.array([k for k in range(300) if k not in (105, 110, 111, 120, 127)])
    tk = true * 0.01
    speed = 1.5 + 0.5 * np.sin(tk)  # m/s, changing
    yaw = 0.8 * tk
    s_path = np.cumsum(np.r_[0.0, np.diff(tk) * speed[1:]])
    xy = np.stack([np.cos(yaw) * s_path, np.sin(yaw) * s_path], axis=1) * 0.5 \
        + rng.normal(0.0, 1e-4, (len(tk), 2))
    t = 100.0 + tk + rng.normal(0.0, 3e-4, len(tk))
    burst = (true >= 100) & (true < 130)
    t[burst] = 100.0 + 1.30 + 1e-4 * np.arange(burst.sum())  # all arrive at slot 130's time
    slot, _, keep = grid_stamps(t, 0.01, xy)
    assert keep.all() and np.array_equal(slot - slot[0], true - true[0])
    slot_t, _, keep_t = grid_stamps(t, 0.01)  # the receive times alone cannot
    assert not np.array_equal(slot_t - slot_t[0], true[keep_t] - true[0])
