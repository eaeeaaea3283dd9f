"""MCAP bags: what we write is read back by two independent readers, and replay copes with
bags from elsewhere, truncated files and bad requests."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader

from msg_adapters import cdr
from orca_estimator.bag import BagError, BagReader, BagWriter
from orca_estimator.bag.msgdef import full_definition
from orca_estimator.nodes.recorder import message_class
from orca_estimator.offline.replay import replay
from orca_estimator.pipeline import CarEstimator
from orca_estimator.sim.scenarios import make_scenario
from orca_estimator.sim.sim_bag import write_run


@pytest.fixture(scope="module")
def sim_run():
    return make_scenario("drift", 11, duration_s=4.0).run(11)


@pytest.fixture(scope="module")
def bag_folder(sim_run, tmp_path_factory):
    # small chunks, so that a truncation loses a part, not all, of this short bag
    return write_run(sim_run, tmp_path_factory.mktemp("bags") / "drift_bag", chunk_size=32_768)


def _ours(path) -> list:
    return [(m.topic, m.log_time_ns, m.data) for m in BagReader(path).messages()]


def test_schema_text_is_rosbag2s_complete_definition():
    text = full_definition("nav_msgs/msg/Odometry")
    assert text.startswith("# This represents an estimate of a position and velocity")
    deps = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert "MSG: geometry_msgs/PoseWithCovariance" in deps  # as the fields name it
    assert "MSG: builtin_interfaces/Time" in deps
    assert len(deps) == len(set(deps))
    assert ("=" * 80 + "\nMSG: std_msgs/Header\n") in text


def test_two_independent_readers_see_every_message_equal(bag_folder):
    mcap_file = next(Path(bag_folder).glob("*.mcap"))
    ours = _ours(bag_folder)
    assert len(ours) > 1000
    # mcap + mcap-ros2-support, on the bare file: profile, encodings, summary, statistics
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == len(ours)
        assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
        assert summary.chunk_indexes and all(ci.compression == "zstd"
                                             for ci in summary.chunk_indexes)
        decoded_mcap = [(ch.topic, m.log_time, dec) for _, ch, m, dec in
                        reader.iter_decoded_messages(log_time_order=False)]
    # rosbags, on the bag folder with metadata.yaml
    with AnyReader([Path(bag_folder)]) as r:
        decoded_rosbags = [(c.topic, ts, r.deserialize(raw, c.msgtype))
                           for c, ts, raw in r.messages()]
    assert len(decoded_mcap) == len(decoded_rosbags) == len(ours)
    by_key = {(t, ts): d for t, ts, d in decoded_rosbags}
    for (topic, ts, data), (t2, ts2, dm) in zip(ours, decoded_mcap):
        assert (topic, ts) == (t2, ts2)
        rb = by_key[(topic, ts)]
        native = deserialize_message(data, message_class(_type_of(topic)))
        for a, b, c in _flatten(native, dm, rb):
            assert a == pytest.approx(b) and a == pytest.approx(c), topic


def _type_of(topic: str) -> str:
    return {"/camera/pose": "geometry_msgs/msg/PoseStamped",
            "/command": "sensor_msgs/msg/JointState", "/truth/state": "nav_msgs/msg/Odometry",
            "/imu/data_raw": "sensor_msgs/msg/Imu", "/wheel_speeds": "sensor_msgs/msg/JointState",
            "/truth/tyres": "sensor_msgs/msg/JointState"}[topic]


def _flatten(native, m2, m3):
    """Numeric leaves of three decodings of one message, paired."""
    if hasattr(native, "get_fields_and_field_types"):
        for name in native.get_fields_and_field_types():
            yield from _flatten(getattr(native, name), getattr(m2, name), getattr(m3, name))
    elif isinstance(native, str):
        yield (0.0, 0.0, 0.0) if native == m2 == m3 else (0.0, 1.0, 1.0)
    elif isinstance(native, (list, tuple, np.ndarray)) or hasattr(native, "__len__"):
        assert len(native) == len(m2) == len(m3)
        for a, b, c in zip(native, m2, m3):
            yield from _flatten(a, b, c)
    else:
        yield float(native), float(m2), float(m3)


def test_a_bag_written_by_rosbags_replays_here(sim_run, tmp_path, params):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    PoseStamped = store.types["geometry_msgs/msg/PoseStamped"]
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Pose = store.types["geometry_msgs/msg/Pose"]
    Point = store.types["geometry_msgs/msg/Point"]
    Quaternion = store.types["geometry_msgs/msg/Quaternion"]
    path = tmp_path / "lab_bag"
    n = 200
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cp = w.add_connection("/camera/pose", PoseStamped.__msgtype__, typestore=store)
        cc = w.add_connection("/command", JointState.__msgtype__, typestore=store)
        for k in range(n):
            t = sim_run.cam_t[k]
            ns = 10**18 + int(round(t * 1e9))
            stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
            if k:
                u = sim_run.cmd_u[k - 1]
                cmd = JointState(header=Header(stamp=stamp, frame_id=""),
                                 name=["throttle", "steering"], position=np.array(u, float),
                                 velocity=np.zeros(0), effort=np.zeros(0))
                w.write(cc, ns - 1, store.serialize_cdr(cmd, JointState.__msgtype__))
            x, y, yaw = sim_run.cam_z[k]
            msg = PoseStamped(header=Header(stamp=stamp, frame_id="track"), pose=Pose(
                position=Point(x=x, y=y, z=0.0),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))
            w.write(cp, ns, store.serialize_cdr(msg, PoseStamped.__msgtype__))
    s = replay(path, params, keep_tracks=True)
    assert s.frames == n and s.commands == n - 1 and s.corrupt == 0
    assert s.counters["ekf"].accepted == n - 1
    x = np.array(s.tracks["ekf"].x)
    truth = sim_run.x[sim_run.truth_index(sim_run.cam_t[:n])]
    assert np.sqrt(np.mean((x[100:, 1] - truth[100:, 1]) ** 2)) < 0.05


def test_replay_writes_inputs_and_estimates_and_matches_the_pipeline(bag_folder, sim_run,
                                                                    tmp_path, params):
    out = tmp_path / "replayed.mcap"
    s = replay(bag_folder, params, out=out, estimators=("ekf", "baseline"), keep_tracks=True)
    topics = BagReader(out).topics()
    assert {"/camera/pose", "/command", "/state", "/tyres", "/baseline/state",
            "/baseline/tyres", "/truth/state", "/truth/tyres"} <= set(topics)
    counts = {}
    for m in BagReader(out).messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
    assert counts["/state"] == counts["/camera/pose"] == s.frames
    # The same frames through CarEstimator directly give the same estimates.
    car = CarEstimator(params)
    ref = []
    t0 = 1_700_000_000
    for k in range(len(sim_run.cam_t)):
        if k:
            car.on_command(t0 + sim_run.cmd_t[k - 1], *sim_run.cmd_u[k - 1])
        if sim_run.cam_valid[k]:
            ref.append(car.on_pose(t0 + sim_run.cam_t[k], sim_run.cam_z[k]).estimate.x)
    got = np.array(s.tracks["ekf"].x)
    # Not bit-equal: the bag's stamps are epoch ns, ours here are offsets; float seconds at
    # epoch times resolve 0.24 us, which moves dt by 2e-5 relative.
    np.testing.assert_allclose(got, np.array(ref), atol=1e-3)
    assert np.max(np.abs(got[:, 3] - np.array(ref)[:, 3])) < 1e-3


def test_tyres_carry_the_front_drive_force_of_a_four_wheel_drive_car(bag_folder, tmp_path,
                                                                     params):
    """The estimator's tyres end with Ffx, the drive's front share along the front wheel:
    k / (1 - k) of Frx for a car whose drive is split k to the front, 0 for rear-wheel drive.
    The entries before it keep their places (read back by mcap's own ROS 2 decoder); the
    replay's CSV has the same values."""
    import csv

    from msg_adapters import TYRE_NAMES
    from orca_estimator.offline.report import write_csv

    for share in (0.0, 0.4):
        out = tmp_path / f"share_{share}.mcap"
        s = replay(bag_folder, params.replace(**{"motor.drive_share_front": share}), out=out,
                   keep_tracks=True)
        with open(write_csv(s, tmp_path / f"share_{share}.csv"), newline="") as f:
            rows = [r for r in csv.DictReader(f) if r["estimator"] == "ekf"]
        with open(out, "rb") as f:
            got = [(list(ros.name), np.array(ros.position)) for _s, _c, _m, ros in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/tyres"])]
        names = got[0][0]
        assert names[:5] == list(TYRE_NAMES) and names[-1] == "Ffx", names
        frx = np.array([p[names.index("Frx")] for _, p in got])
        ffx = np.array([p[-1] for _, p in got])
        assert len(got) > 300 and np.abs(frx).max() > 0.05
        np.testing.assert_allclose(ffx, share / (1.0 - share) * frx, rtol=1e-9, atol=1e-12)
        assert len(rows) == len(got)
        for name in ("Frx", "slip_ratio_rear", "Ffx"):
            np.testing.assert_allclose([float(r[name]) for r in rows],
                                       [p[names.index(name)] for _, p in got], rtol=1e-8)


def test_a_truncated_bag_replays_up_to_the_damage(bag_folder, tmp_path, params):
    src = next(Path(bag_folder).glob("*.mcap"))
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # mid-file: inside a chunk or its index
    full = replay(bag_folder, params)
    s = replay(cut, params)
    assert 0 < s.frames < full.frames
    assert s.truncation and "truncated" in s.truncation and "bytes" in s.truncation
    reader = BagReader(cut)
    list(reader.messages())
    assert reader.report.truncated and reader.report.bytes_lost > 0


def test_a_chunk_is_written_once_its_oldest_message_is_old_enough(tmp_path):
    """What an open writer has on the disk (as a killed recorder leaves it): every message
    older than chunk_max_age_s, however few bytes they are; with no age bound, none of them
    (one 1 MiB chunk held in memory)."""
    def on_disk(max_age_s: float) -> list[int]:
        path = tmp_path / f"open_{max_age_s}.mcap"
        w = BagWriter(path, chunk_max_age_s=max_age_s)
        w.add_topic("/x", "std_msgs/msg/Float64MultiArray")
        for k in range(500):  # 5 s at 100 Hz, log times 10 ms apart
            w.write("/x", cdr.encode_float64_multi_array((), [float(k)]), 10_000_000 * k)
        reader = BagReader(path)
        got = [int(cdr.decode_float64_multi_array(m.data)[0]) for m in reader.messages()]
        assert reader.report.truncated or not got  # never closed: no summary
        w.close()
        return got

    got = on_disk(1.0)
    assert got == list(range(len(got))) and len(got) >= 500 - 101, len(got)
    assert on_disk(0.0) == []


def test_an_output_that_cannot_be_written_is_one_clear_line(bag_folder, tmp_path):
    """orca_replay whose output may grow to half its input bag only (RLIMIT_FSIZE: writes
    past it fail as on a full disk): status 1 and what failed, not a traceback."""
    src = next(Path(bag_folder).glob("*.mcap"))
    blocks = max(1, src.stat().st_size // 2048)  # ulimit -f counts KiB
    exe = Path(sys.executable).parent / "orca_replay"
    proc = subprocess.run(["/bin/bash", "-c", f"ulimit -f {blocks}; exec {exe} {src} "
                           f"--out {tmp_path / 'out.mcap'} --quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "orca_replay: cannot write its outputs: [Errno 27] File too large" in proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr


def test_replay_never_writes_over_the_bag_it_replays(bag_folder, tmp_path, params):
    src = next(Path(bag_folder).glob("*.mcap"))
    copy = tmp_path / "run.mcap"
    copy.write_bytes(src.read_bytes())
    before = copy.read_bytes()
    for out in (copy, tmp_path / ".." / tmp_path.name / "run.mcap", tmp_path):
        with pytest.raises(BagError, match="would overwrite the bag being replayed"):
            replay(copy, params, out=out)
    with pytest.raises(BagError, match="would overwrite"):  # a folder bag, and a file in it
        replay(bag_folder, params, out=src)
    assert copy.read_bytes() == before
    assert replay(copy, params, out=tmp_path / "estimates.mcap").frames > 0


def test_poses_without_a_stamp_replay_at_their_log_time(bag_folder, tmp_path, params):
    """As estimator_node stamps them on arrival: a zero header stamp takes the log time."""
    path = tmp_path / "unstamped.mcap"
    reader = BagReader(bag_folder)
    with BagWriter(path) as w:
        for topic, msgtype in reader.topics().items():
            w.add_topic(topic, msgtype)
        for m in BagReader(bag_folder).messages():
            zeroed = m.topic == "/camera/pose"
            data = m.data[:4] + bytes(8) + m.data[12:] if zeroed else m.data
            w.write(m.topic, data, m.log_time_ns, 0 if zeroed else m.publish_time_ns)
    full, s = replay(bag_folder, params), replay(path, params)
    assert s.frames == full.frames
    assert s.counters["ekf"].accepted >= 0.95 * full.counters["ekf"].accepted
    assert s.counters["ekf"].rejected_duplicate == 0


def test_replay_names_the_params_files_keys_it_ignores(bag_folder, tmp_path, capsys):
    """As estimator_node warns of them: a typo is said, not silently a default."""
    import yaml

    from orca_estimator.cli.replay import main as replay_main
    from orca_estimator.core.params import default_params_path

    doc = yaml.safe_load(default_params_path().read_text())
    doc["/**"]["ros__parameters"]["camera_timout_s"] = 0.3
    path = tmp_path / "typo.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert replay_main([str(bag_folder), "--quiet", "--params", str(path)]) == 0
    err = capsys.readouterr().err
    assert "ignored: camera_timout_s (did you mean camera_timeout_s?)" in err
    assert replay_main([str(bag_folder), "--quiet"]) == 0  # the shipped file: nothing to say
    assert "ignored" not in capsys.readouterr().err


def test_errors_name_the_problem(bag_folder, tmp_path, params):
    with pytest.raises(BagError, match=r"not in the bag; it has: .*/camera/pose"):
        replay(bag_folder, params, pose_topic="/car9/camera/pose")
    with pytest.raises(BagError, match=r"has type nav_msgs/msg/Odometry; expected"):
        replay(bag_folder, params, pose_topic="/truth/state")
    with pytest.raises(BagError, match="no such bag"):
        replay(tmp_path / "nothing.mcap", params)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(BagError, match="not a readable MCAP"):
        replay(tmp_path / "junk.mcap", params)


def test_corrupt_messages_are_skipped_and_counted(sim_run, tmp_path, params):
    path = tmp_path / "corrupt.mcap"
    good = write_run(sim_run, tmp_path / "good.mcap", truth=False)
    with BagWriter(path) as w:
        for topic, msgtype in BagReader(good).topics().items():
            w.add_topic(topic, msgtype)
        k = j = 0
        for m in BagReader(good).messages():
            data = m.data
            if m.topic == "/camera/pose":
                k += 1
                if k % 50 == 0:
                    data = data[:10]  # cut short
            elif m.topic == "/imu/data_raw":
                j += 1
                if j % 50 == 0:
                    data = data[:100]
            w.write(m.topic, data, m.log_time_ns, m.publish_time_ns)
    s = replay(path, params.replace(**{"sensors.imu_enabled": True}))
    assert s.corrupt == k // 50 + j // 50 and s.frames == k - k // 50
    assert s.counters["ekf"].accepted > 0.9 * s.frames
    assert s.counters["ekf"].imu_fused == j - j // 50


def test_bare_file_and_folder_read_alike(sim_run, tmp_path):
    bare = write_run(sim_run, tmp_path / "bare.mcap")
    folder = write_run(sim_run, tmp_path / "folder")
    assert _ours(bare) == _ours(folder)
    shutil.rmtree(folder)


def test_replay_fuses_the_bags_imu_and_wheel_speeds(bag_folder, sim_run, params):
    cam = replay(bag_folder, params, keep_tracks=True)
    both = params.replace(**{"sensors.imu_enabled": True, "sensors.wheel_enabled": True})
    fused = replay(bag_folder, both, keep_tracks=True)
    c = fused.counters["ekf"]
    assert c.imu_fused >= len(sim_run.imu_t) - 5 and c.wheel_fused >= len(sim_run.wheel_t) - 5
    assert cam.counters["ekf"].imu_fused == 0

    def yaw_rate_rmse(s):
        tr = s.tracks["ekf"]
        t, x = np.array(tr.t), np.array(tr.x)
        keep = t - t[0] > 1.0
        truth = sim_run.x[sim_run.truth_index(t - t[0])][:, 5]
        return float(np.sqrt(np.mean((x[keep, 5] - truth[keep]) ** 2)))

    assert yaw_rate_rmse(fused) < 0.5 * yaw_rate_rmse(cam)


def test_the_lean_writer_writes_the_bytes_mcaps_writer_writes(tmp_path):
    """bag/lean_mcap.LeanWriter packs each message in one call: the file must be mcap's own,
    byte for byte (chunks, message indexes, statistics), over several chunks and channels, with
    log times out of order, and in each compression."""
    from mcap.writer import CompressionType, Writer

    from orca_estimator.bag.lean_mcap import LeanWriter

    rng = np.random.default_rng(3)
    messages = [(int(rng.integers(1, 4)), int(t + rng.integers(-5_000, 5_000)),
                 rng.bytes(int(rng.integers(1, 900))), int(t))
                for t in np.arange(3000) * 10_000_000 + 1_000_000]
    for compression in (CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE):
        files = []
        for cls in (Writer, LeanWriter):
            path = tmp_path / f"{cls.__name__}_{compression.name}.mcap"
            with open(path, "wb") as f:
                w = cls(f, chunk_size=50_000, compression=compression)
                w.start(profile="ros2", library="test")
                sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
                for topic in ("/a", "/b", "/c"):
                    w.register_channel(topic, "cdr", sid)
                for ch, log, data, pub in messages:
                    w.add_message(channel_id=ch, log_time=log, data=data, publish_time=pub)
                w.finish()
            files.append(path.read_bytes())
        assert files[0] == files[1], compression.name
        got = [(m.topic, m.log_time_ns, m.publish_time_ns, m.data)
               for m in BagReader(path).messages()]
        assert got == [(f"/{'abc'[ch - 1]}", log, pub, data) for ch, log, data, pub in messages]
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary.statistics.message_count == len(messages)
        assert len(summary.chunk_indexes) > 10


def test_chunks_open_as_mcaps_reader_opens_them(bag_folder, tmp_path):
    """lean_mcap.chunk_messages against mcap's breakup_chunk, chunk by chunk. A chunk whose
    bytes are damaged is skipped and reported: every message of every other chunk still
    comes, the ones after it too, even where the damaged chunk is the one that defines the
    channels (the summary's channels stand in)."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    from orca_estimator.bag.lean_mcap import chunk_messages

    src = next(Path(bag_folder).glob("*.mcap"))
    chunks = []
    with open(src, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                chunks.append(rec)
    assert len(chunks) > 3
    for chunk in chunks:
        ref = breakup_chunk(chunk, validate_crc=True)
        ours = list(chunk_messages(chunk, validate_crc=True))
        assert len(ours) == len(ref)
        for a, b in zip(ours, ref):
            if isinstance(b, Message):
                assert a == (b.channel_id, b.log_time, b.publish_time, b.data)
            else:
                assert a == b
    full = _ours(bag_folder)
    per_chunk = [sum(isinstance(r, Message) for r in breakup_chunk(c)) for c in chunks]
    for k in (0, 2):  # the first chunk holds the schemas and channels
        data = bytearray(src.read_bytes())
        at = data.find(bytes(chunks[k].data))
        data[at + 20: at + 60] = bytes(40)  # its compressed bytes
        bad = tmp_path / f"bad{k}.mcap"
        bad.write_bytes(bytes(data))
        reader = BagReader(bad)
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        first = sum(per_chunk[:k])
        assert got == full[:first] + full[first + per_chunk[k]:]
        rep = reader.report
        assert rep.damaged and not rep.truncated and rep.chunks_damaged == 1
        assert "CRC" in rep.error or "decompress" in rep.error
        assert "1 damaged chunk(s) were skipped" in rep.warning()
    # the third chunk's record header (its length) hit: its framing is lost, and the read
    # goes on at the next chunk the summary's index knows
    from mcap.reader import make_reader

    with open(src, "rb") as f:
        starts = sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    data = bytearray(src.read_bytes())
    data[starts[2] + 1: starts[2] + 9] = (2**62).to_bytes(8, "little")
    bad = tmp_path / "bad_header.mcap"
    bad.write_bytes(bytes(data))
    reader = BagReader(bad)
    got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
    first = sum(per_chunk[:2])
    assert got == full[:first] + full[first + per_chunk[2]:]
    assert reader.report.chunks_damaged == 1 and not reader.report.truncated
    # the same hit in a recording cut short (no summary): the next chunk is found by its shape
    cut = tmp_path / "bad_header_truncated.mcap"
    cut.write_bytes(bytes(data[:starts[-1] + 100]))  # into the last chunk
    reader = BagReader(cut)
    got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
    last = sum(per_chunk[:-1])
    assert got == full[:first] + full[first + per_chunk[2]:last]
    rep = reader.report
    assert rep.truncated and rep.chunks_damaged == 1, rep


def test_replay_of_a_bag_whose_every_chunk_is_damaged_fails_and_says_why(bag_folder,
                                                                       tmp_path, capsys):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from orca_estimator.cli.replay import main as replay_main

    src = next(Path(bag_folder).glob("*.mcap"))
    data = bytearray(src.read_bytes())
    with open(src, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                at = data.find(bytes(rec.data))
                data[at + 20: at + 60] = bytes(40)
    bad = tmp_path / "all_bad.mcap"
    bad.write_bytes(bytes(data))
    assert replay_main([str(src), "--quiet"]) == 0
    capsys.readouterr()
    assert replay_main([str(bad), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "damaged chunk(s) were skipped" in err
    assert "no camera frame of /camera/pose could be read" in err


def test_damaged_bytes_anywhere_end_the_read_cleanly(bag_folder, tmp_path):
    """Bytes overwritten anywhere in a file (a record's header, a chunk, a schema, the
    summary): the reader yields what it can and reports the damage, and never raises."""
    from mcap.reader import make_reader

    src = next(Path(bag_folder).glob("*.mcap")).read_bytes()
    full = _ours(bag_folder)
    genuine = set(full)
    rng = np.random.default_rng(8)
    damaged = 0
    for k in range(120):  # the file whole, then cut short (a recording without its summary)
        data = bytearray(src if k < 60 else src[:int(rng.integers(len(src) // 3, len(src)))])
        at, n = int(rng.integers(0, len(data) - 16)), int(rng.integers(1, 16))
        data[at:at + n] = rng.bytes(n)
        path = tmp_path / f"d{k}.mcap"
        path.write_bytes(bytes(data))
        reader = BagReader(path)
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        assert set(got) <= genuine  # what comes is what was written, never garbage
        damaged += reader.report.damaged
    assert damaged > 60  # most overwrites land in a chunk, and its CRC catches them
    for k in range(40):  # the summary hit: every message still comes, from the data section
        data = bytearray(src)
        at, n = int(rng.integers(len(data) - 3000, len(data) - 16)), int(rng.integers(1, 9))
        data[at:at + n] = rng.bytes(n)
        path = tmp_path / f"s{k}.mcap"
        path.write_bytes(bytes(data))
        reader = BagReader(path)
        assert [(m.topic, m.log_time_ns, m.data) for m in reader.messages()] == full
        assert isinstance(reader.topics(), dict)  # from the summary, or a scan: never raises
    # a chunk's size fields hit (uncompressed size, records length: 2^64 - 1) are a damaged
    # chunk, not an OverflowError out of zstandard or mcap's parser
    with open(next(Path(bag_folder).glob("*.mcap")), "rb") as f:
        starts = sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    assert src[starts[1] + 41:starts[1] + 45] == b"zstd"
    for field in (25, 45):
        data = bytearray(src)
        data[starts[1] + field:starts[1] + field + 8] = bytes([255] * 8)
        path = tmp_path / f"size{field}.mcap"
        path.write_bytes(bytes(data))
        reader = BagReader(path)
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        assert set(got) <= genuine and len(got) > len(full) // 2
        assert reader.report.chunks_damaged == 1, reader.report


def _with_corrupt_messages(sim_run, tmp_path) -> Path:
    """The run as a bag with every 50th pose and IMU message cut short."""
    path = tmp_path / "corrupt.mcap"
    good = write_run(sim_run, tmp_path / "good.mcap", truth=True)
    with BagWriter(path) as w:
        for topic, msgtype in BagReader(good).topics().items():
            w.add_topic(topic, msgtype)
        for i, m in enumerate(BagReader(good).messages()):
            cut = m.topic in ("/camera/pose", "/imu/data_raw") and i % 50 == 0
            w.write(m.topic, m.data[:10] if cut else m.data, m.log_time_ns, m.publish_time_ns)
    return path


def test_a_worker_process_gives_the_same_bag_and_summary(sim_run, tmp_path, params):
    # Both estimators, every sensor, corrupt messages and truth topics; more inputs than the
    # batches the worker may hold in flight.
    bag = _with_corrupt_messages(sim_run, tmp_path)
    p = params.replace(**{"sensors.imu_enabled": True, "sensors.wheel_enabled": True})
    runs = {jobs: replay(bag, p, out=tmp_path / f"out{jobs}.mcap", jobs=jobs,
                         estimators=("ekf", "baseline"), keep_tracks=True) for jobs in (1, 2)}
    one, two = runs[1], runs[2]
    assert (tmp_path / "out1.mcap").read_bytes() == (tmp_path / "out2.mcap").read_bytes()
    assert one.frames > 300 and one.corrupt > 10 and one.counters["ekf"].imu_fused > 500
    for field in ("frames", "commands", "other", "corrupt", "counters"):
        assert getattr(one, field) == getattr(two, field), field
    for name in ("ekf", "baseline"):
        for a, b in zip(one.tracks[name].arrays(), two.tracks[name].arrays(), strict=True):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(one.truth.arrays()[1], two.truth.arrays()[1])
    # every input message is copied, and each estimate is written
    counts: dict[str, int] = {}
    for m in BagReader(tmp_path / "out2.mcap").messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
    source = {}
    for m in BagReader(bag).messages():
        source[m.topic] = source.get(m.topic, 0) + 1
    assert all(counts[t] == n for t, n in source.items())
    assert counts["/state"] == counts["/baseline/state"] == one.frames


def test_a_batch_sent_after_the_worker_failed_raises_its_error(params, monkeypatch):
    """The worker fails on a batch and exits while the replay sends it the next ones: the
    replay raises the worker's traceback, not the broken pipe."""
    import multiprocessing

    from orca_estimator.offline.estimation import (
        N_ROW,
        POSE,
        BatchEstimator,
        WorkerError,
        WorkerEstimation,
    )

    def failing(self, *args, **kwargs):
        raise RuntimeError("estimator bug, on purpose")

    monkeypatch.setattr(CarEstimator, "on_pose", failing)
    engine = WorkerEstimation(BatchEstimator({"ekf": CarEstimator(params)}))
    kinds, rows = np.array([POSE], np.int8), np.zeros((1, N_ROW))
    try:
        engine.submit(kinds, rows)
        deadline = time.monotonic() + 10.0
        while multiprocessing.active_children() and time.monotonic() < deadline:
            time.sleep(0.01)  # the worker failed on it and exited
        assert not multiprocessing.active_children()
        with pytest.raises(WorkerError, match="estimator bug, on purpose"):
            engine.submit(kinds, rows)
    finally:
        engine.close()


@pytest.mark.parametrize("jobs", [1, 2])
def test_an_estimator_that_fails_stops_the_replay_and_the_inputs_are_kept(
        sim_run, tmp_path, params, monkeypatch, jobs):
    from orca_estimator.offline.estimation import WorkerError

    calls = {"n": 0}
    on_pose = CarEstimator.on_pose

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 300:
            raise RuntimeError("estimator bug, on purpose")
        return on_pose(self, *args, **kwargs)

    monkeypatch.setattr(CarEstimator, "on_pose", failing)  # the worker forks with it
    bag = write_run(sim_run, tmp_path / "in.mcap", truth=False)
    out = tmp_path / "out.mcap"
    expected = WorkerError if jobs == 2 else RuntimeError
    with pytest.raises(expected, match="estimator bug, on purpose"):
        replay(bag, params, out=out, jobs=jobs)
    import multiprocessing
    assert not multiprocessing.active_children()
    topics = [m.topic for m in BagReader(out).messages()]  # closed, and readable
    source = [m.topic for m in BagReader(bag).messages()]
    assert topics.count("/camera/pose") == source.count("/camera/pose")
    assert topics.count("/command") == source.count("/command")
    assert 0 < topics.count("/state") < source.count("/camera/pose")
