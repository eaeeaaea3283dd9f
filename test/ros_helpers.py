"""Real rclpy nodes in separate processes, talking over DDS on loopback, for the node tests."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]


def ros_env(tmp: Path) -> dict[str, str]:
    """The environment every ROS process here gets: loopback discovery, logs in tmp, and a
    domain of its own so concurrent runs cannot see each other."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_LOG_DIR"] = str(tmp / "ros_log")
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 100))
    env["AMENT_PREFIX_PATH"] = str(Path(sys.prefix))
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Process:
    """An executable started with the ROS environment, its output kept in a file."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.log_path = log
        self._log = open(log, "w")
        exe = args[0] if os.path.isabs(args[0]) else str(BIN / args[0])
        self.proc = subprocess.Popen([exe, *args[1:]], env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT, cwd=ROOT)

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def stop(self, sig: int = signal.SIGINT, timeout: float = 2.0) -> tuple[float, int]:
        """Signal, wait up to `timeout`; then SIGINT again, then SIGKILL. Returns (seconds
        to exit after the first signal, return code); a kill shows as inf seconds."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout)
            took = time.monotonic() - t0
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGINT)
            try:
                rc = self.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self.proc.send_signal(signal.SIGUSR1)  # the node's stack into its log (runner)
                time.sleep(0.5)
                self.proc.kill()
                rc = self.proc.wait()
            took = math.inf
        self._log.close()
        return took, rc


@contextlib.contextmanager
def rclpy_session(tmp: Path, domain_offset: int):
    """This test process joins ROS with the same environment as the processes it starts (a
    domain of its own per module), and leaves os.environ as it found it."""
    import rclpy

    e = ros_env(tmp)
    e["ROS_DOMAIN_ID"] = str((int(e["ROS_DOMAIN_ID"]) + domain_offset) % 200 + 1)
    saved = {k: os.environ.get(k) for k in e}
    os.environ.update(e)
    rclpy.init()
    try:
        yield e, tmp
    finally:
        rclpy.shutdown()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def spin_until(executor, predicate: Callable[[], bool], timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.01)
    return predicate()


def spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.005)
