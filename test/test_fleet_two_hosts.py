"""A fleet as several estimator_node processes on one host, used from another: two network
namespaces joined by a veth pair (orca_estimator/eval/fleet.py). The estimators run in one;
the camera/MPC stand-in and the recorder run in the other, so every state crosses the veth."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rclpy")
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from ros_helpers import ROOT, ros_env

from orca_estimator.eval.fleet import NamespaceError, TwoHosts, run_fleet, split_cars

pytestmark = pytest.mark.ros


def _can_make_namespaces() -> str | None:
    """Why two hosts cannot be made here, or None."""
    hosts = TwoHosts(tag=os.getpid() + 7)
    try:
        hosts.up()
    except NamespaceError as exc:
        return str(exc)
    finally:
        hosts.down()
    return None


def test_cars_are_dealt_to_the_processes_in_groups():
    assert split_cars(4, 2) == [["car0", "car1"], ["car2", "car3"]]
    assert split_cars(5, 2) == [["car0", "car1", "car2"], ["car3", "car4"]]
    assert split_cars(1, 3) == [["car0"]]


def test_the_namespaces_are_their_own_hosts_and_are_removed_afterwards():
    why = _can_make_namespaces()
    if why:
        pytest.skip(f"network namespaces cannot be made on this machine: {why}")
    with TwoHosts() as hosts:  # a UDP datagram from one host's address to the other's
        server = subprocess.Popen(hosts.command(hosts.lab, [sys.executable, "-c", (
            "import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); "
            f"s.bind(('{hosts.addresses[1]}', 47111)); s.settimeout(10); "
            "print(s.recvfrom(64)[1][0], flush=True)")]), stdout=subprocess.PIPE, text=True)
        sender = ("import socket, time\nfor _ in range(50):\n"
                  "    socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto("
                  f"b'x', ('{hosts.addresses[1]}', 47111))\n    time.sleep(0.1)")
        subprocess.Popen(hosts.command(hosts.est, [sys.executable, "-c", sender]))
        out, _ = server.communicate(timeout=15)
        assert out.strip() == hosts.addresses[0]  # it came from the other namespace's end
        addrs = subprocess.run(hosts.command(hosts.lab, ["ip", "-o", "addr"]),
                               capture_output=True, text=True).stdout
        assert hosts.addresses[1] in addrs and hosts.addresses[0] not in addrs
    names = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert hosts.est not in names and hosts.lab not in names


def test_a_fleet_of_two_processes_serves_a_subscriber_and_a_recorder_on_another_host(tmp_path):
    why = _can_make_namespaces()
    if why:
        pytest.skip(f"network namespaces cannot be made on this machine: {why}")
    env = ros_env(tmp_path)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    # what crosses the hosts, not how late: the estimators shed no late frame here (beside a
    # busy process the live lag bound shed 12 % of one car's frames in 1 of 5 timing runs)
    r = run_fleet(4, 2, 4.0, tmp_path / "fleet", ROOT / "config" / "dnano.yaml", env,
                  node_args=("-p", "max_input_lag_s:=0.0"))
    assert r.probe.get("connected"), r.probe
    frames = r.probe["frames_per_car"]
    assert frames == 400
    for car, rep in r.probe["cars"].items():
        assert rep["answered"] >= 0.95 * frames, (car, rep, [e[3][-1500:] for e in r.estimators])
    for cars, rc, _, log in r.estimators:
        assert rc == 0, log
        assert len(cars) == 2 and "re-initialised" not in log
    assert r.recorder_rc == 0, r.recorder_log
    stamps: dict[str, list[float]] = {}
    with open(r.bag, "rb") as f:  # read back by Foxglove's reader, not ours
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            st = msg.header.stamp
            stamps.setdefault(channel.topic, []).append(st.sec + 1e-9 * st.nanosec)
            if channel.topic.endswith("/state"):
                assert msg.header.frame_id == "track"
    # Once the recorder records a topic it keeps what the estimators publish: at least 95 %
    # of the 10 ms frames from its first to the last (an estimator may shed a late frame, as
    # the probe's answered share allows). When it starts depends on cross-host discovery,
    # which a busy machine slows (up to 2 s seen); that is DDS's, not the recorder's.
    for car in r.probe["cars"]:
        for topic in (f"/{car}/state", f"/{car}/tyres"):
            t = np.sort(stamps.get(topic, []))
            assert len(t) >= 0.5 * frames, (topic, len(t))
            expected = round((t[-1] - t[0]) / 0.01) + 1
            assert len(t) >= 0.95 * expected, (topic, len(t), expected)
            assert len(np.unique(t)) == len(t)
