"""nodes.runner: every node's main loop stops on a signal, and its shutdown is bounded in time:
a teardown that never ends (rclpy's and the middleware's can deadlock) ends the process with
status 1 and every thread's stack, instead of hanging whoever supervises it."""

import signal
import subprocess
import sys
import time

import pytest
from ros_helpers import ROOT, ros_env

pytest.importorskip("rclpy")
pytestmark = pytest.mark.ros

SCRIPT = """
import sys, time
from rclpy.node import Node
from orca_estimator.nodes import runner
runner.SHUTDOWN_LIMIT_S = {limit}

def make():
    node = Node("shutdown_probe")
    said = []

    def up():  # once it spins: a signal before that stops the start instead
        if not said:
            said.append(print("up", flush=True))

    node.create_timer(0.01, up)
    return node

def close(node):
    print("closing", flush=True)
    while {stuck}:
        time.sleep(0.1)  # a teardown that never returns

rc = runner.run(make, None, close, "shutdown_probe")
time.sleep({limit} + 0.2)  # the watchdog, cancelled, must not fire after a clean shutdown
print("returned", rc, flush=True)
sys.exit(rc)
"""


def _run(tmp_path, stuck: bool, limit: float) -> tuple[int, float, str, str]:
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT.format(stuck=stuck, limit=limit)],
                            env=ros_env(tmp_path), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=20.0)
    return proc.returncode, time.monotonic() - t0, out, err


def test_a_teardown_that_hangs_ends_within_the_limit_with_its_stack(tmp_path):
    rc, took, out, err = _run(tmp_path, stuck=True, limit=1.0)
    assert rc == 1, (out, err)
    assert 0.9 < took < 6.0, took
    assert "closing" in out and "returned" not in out
    assert "Timeout" in err and "in close" in err, err  # where it hung


def test_a_clean_shutdown_returns_zero_and_the_watchdog_stays_quiet(tmp_path):
    # a limit that a clean teardown keeps to on a busy machine, then a wait past it
    rc, took, out, err = _run(tmp_path, stuck=False, limit=3.0)
    assert rc == 0, (out, err)
    assert "returned 0" in out and "Timeout" not in err
    assert took < 3.2 + 5.0, took  # its own wait after run() returned, and the stop


def test_a_supervisor_gets_the_stack_of_a_node_that_does_not_stop(tmp_path):
    """What the rig, the fleet and the tests send just before they kill a node that ignored
    their SIGINTs: the node prints every thread's stack, where it hangs, and carries on."""
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT.format(stuck=True, limit=30.0)],
                            env=ros_env(tmp_path), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"
    proc.send_signal(signal.SIGINT)
    assert proc.stdout.readline().strip() == "closing"
    proc.send_signal(signal.SIGUSR1)
    time.sleep(1.0)
    assert proc.poll() is None  # it printed and went on
    proc.kill()
    _, err = proc.communicate(timeout=10.0)
    assert "in close" in err and "Timeout" not in err, err


SLOW_START = """
import sys, time
from rclpy.node import Node
from orca_estimator.nodes import runner
runner.SLOW_START_S = 0.5

def make():
    print("building", flush=True)
    time.sleep(60.0)  # as a first start compiles the filters' kernels
    return Node("never_built")

rc = runner.run(make, None, None, "slow_probe")
print("returned", rc, flush=True)
sys.exit(rc)
"""


def test_a_slow_start_says_why_and_a_signal_stops_it_at_once(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", SLOW_START], env=ros_env(tmp_path),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "building"
    assert "still starting after 0.5 s" in proc.stderr.readline()
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=20.0)
    assert proc.returncode == 0 and "returned 0" in out, (out, err)
    assert time.monotonic() - t0 < 3.0  # not the 60 s build, nor the 10 s watchdog
    assert "stopped while starting" in err and "Traceback" not in err, err
