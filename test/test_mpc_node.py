"""mpc_node as a real process, over DDS on loopback: this test closes the loop with the
simulated car (the Pacejka plant) in-process, publishing its state as the estimator would,
and breaks things: stale and NaN states, an estimator restart, a solver that fails."""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from ros_helpers import BIN, ROOT, Process, rclpy_session, spin_for, spin_until  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from msg_adapters import cdr  # noqa: E402
from msg_adapters.diagnostics import values_of  # noqa: E402
from msg_adapters.geometry import xyzw_from_yaw  # noqa: E402
from orca_estimator.sim.plant import OrcaPlant  # noqa: E402
from orca_estimator.track import Track  # noqa: E402

pytestmark = pytest.mark.ros
TRACK = Track.orca()


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    with rclpy_session(tmp_path_factory.mktemp("ros"), 3) as session:
        yield session


class Car:
    """The simulated car, its state published as `state` every 10 ms (the truth, as a
    perfect estimator), driven by the node's `command`."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("car")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.state_pub = self.node.create_publisher(Odometry, "state", 10)
        self.commands: list[tuple[float, float, float]] = []  # (sent, D, delta)
        self.paths: list[Path] = []
        self.diags: list[dict] = []
        self.node.create_subscription(JointState, "command", self._on_command, 50)
        self.node.create_subscription(Path, "mpc/path", self.paths.append, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        x0, y0, h0 = TRACK.point_at(0.0)
        self.x = [x0, 0.5, y0, 0.0, h0, 0.0]
        self.u = (0.0, 0.0)
        self.plant = OrcaPlant()
        self.vx: list[float] = []  # the car's speed every 10 ms driven

    def _on_command(self, msg: JointState) -> None:
        """The node's send time is the command's stamp: the gaps between commands are the
        node's, not this probe's scheduling (which starves too on a busy machine)."""
        self.u = (msg.position[0], msg.position[1])
        self.commands.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, *self.u))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == "mpc":
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                self.diags.append({"level": level, "message": st.message, **values_of(st)})

    def publish(self, x=None, stamp: float | None = None) -> None:
        x = self.x if x is None else x
        t = time.time() if stamp is None else stamp
        self.state_pub.publish(cdr.encode_odometry(
            int(t * 1e9), "track", "base_link", (x[0], x[2], 0.0, *xyzw_from_yaw(x[4])),
            (0.0,) * 36, (x[1], x[3], 0.0, 0.0, 0.0, x[5]), (0.0,) * 36))

    def drive(self, seconds: float, publish: bool = True) -> None:
        """Real time: the plant at 1 kHz, a state every 10 ms."""
        end = time.monotonic() + seconds
        t_next = time.monotonic()
        while time.monotonic() < end:
            for _ in range(10):
                self.x = self.plant.step(self.x, self.u, 0.001)
            self.vx.append(self.x[1])
            if publish:
                self.publish()
            t_next += 0.01
            spin_for(self.ex, max(0.0, t_next - time.monotonic()))

    def wait_connected(self) -> None:
        assert spin_until(self.ex, lambda: self.state_pub.get_subscription_count() > 0
                          and self.node.count_publishers("command") > 0, 15.0)
        spin_for(self.ex, 0.3)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


def _node(env, tmp, name, *args) -> Process:
    """The node at nice -5 where the test may raise priorities (root), as the rig and a lab
    run their controller: beside a busy process, a node at the default priority lost the CPU
    for longer than the bridge watchdog's 0.1 s (1 of 5 timing runs)."""
    e, _ = env
    nice = [shutil.which("nice"), "-n", "-5"] if os.geteuid() == 0 and shutil.which("nice") else []
    return Process([*nice, str(BIN / "mpc_node"), "--ros-args", "--params-file",
                    str(ROOT / "config/mpcc.yaml"), "-p", "diagnostics_period_s:=0.25", *args],
                   e, tmp / f"{name}.log")


@contextlib.contextmanager
def _node_and_car(env, tmp, name, *args):
    """The node under test and the simulated car, connected; both closed after."""
    proc = _node(env, tmp, name, *args)
    car = Car()
    try:
        car.wait_connected()
        yield proc, car
    finally:
        car.close()
        if proc.proc.poll() is None:
            proc.stop()


def _assert_along_the_track(car: Car) -> None:
    p = TRACK.project(car.x[0], car.x[2])
    assert abs(p.lateral) < TRACK.half_width[p.index], "left the track"
    assert p.s > 2.0  # along the track (beside a busy process, 4 s can take it only 2.8 m)


def _assert_driving(car: Car, peak_mps: float, last_s: float | None = None) -> None:
    """Up to speed over the drive (or its last seconds), and still moving at its end. Not a
    speed at the end: that can fall where the MPC brakes for a corner (1.9 m/s at 4 s and
    1.3 at 4.25 s from the start line here, 0.8 at 4 s in one CI run)."""
    vx = car.vx if last_s is None else car.vx[-int(last_s / 0.01):]
    assert max(vx) > peak_mps and car.x[1] > 0.3, (max(vx), car.x)


def _gaps(commands, since: float) -> float:
    t = [c[0] for c in commands if c[0] >= since]
    return float(np.max(np.diff(t))) if len(t) > 2 else math.inf


def test_the_node_drives_the_car_and_handles_stale_nan_and_restarted_states(env, tmp_path):
    with _node_and_car(env, tmp_path, "mpc") as (proc, car):
        t0 = time.time()
        car.drive(4.0)
        _assert_driving(car, 1.5)
        _assert_along_the_track(car)
        assert _gaps(car.commands, t0 + 0.5) < 0.1  # a command every period
        assert car.paths and len(car.paths[-1].poses) == 31
        d = car.diags[-1]  # it solved while driving: every period, or every 2 or 3 when behind
        assert int(d["solves"]) > 30 and int(d["solves"]) + int(d["planned_commands"]) > 100, d
        p99 = float(car.diags[-1]["solve_p99_ms"])
        assert 0.0 < p99 < 1000.0, p99  # reported; its goal is measured by the benchmark
        # stale: no states for 0.4 s -> neutral commands, unarmed, counted
        n_cmd = len(car.commands)
        t_stop = time.time()
        car.drive(0.4, publish=False)
        late = [c for c in car.commands[n_cmd:] if c[0] > t_stop + 0.15]
        assert late and all(c[1:] == (0.0, 0.0) for c in late)
        assert _gaps(car.commands, t_stop) < 0.1  # the neutral command keeps coming
        spin_until(car.ex, lambda: car.diags[-1]["armed"] == "False", 1.0)
        d = car.diags[-1]
        assert d["armed"] == "False" and int(d["stale_states"]) > 0 and d["level"] == 1
        # NaN: refused and counted, never used
        car.publish(x=[math.nan] * 6)
        car.drive(0.3)
        # a restart: the stamps jump back 5 s, the car somewhere else
        x_far = list(car.x)
        x_far[0] += 1.0
        car.publish(x=x_far, stamp=time.time() - 5.0)
        t_restart = time.time()
        car.drive(2.0)
        d = car.diags[-1]  # the newest while it drives
        assert int(d["nan_states"]) == 1
        assert int(d["reinitialisations"]) >= 1
        # armed and driving again: throttle commanded after the restart (how fast the car then
        # goes depends on the machine's load, the command does not)
        after = [c for c in car.commands if c[0] > t_restart + 0.5]
        assert max(c[1] for c in after) > 0.2
        took, rc = proc.stop()
        assert rc == 0 and took < 3.0, proc.output()
        assert "the estimator restarted" in proc.output()


def test_a_failing_solver_never_leaves_the_car_without_a_command(env, tmp_path):
    """One OSQP iteration per solve: every solve fails. The car still gets a command every
    period: the shifted plan, then the neutral command."""
    with _node_and_car(env, tmp_path, "mpc_fail", "-p", "mpc.max_iter:=1") as (proc, car):
        t0 = time.time()
        car.drive(2.0)
        assert _gaps(car.commands, t0 + 0.3) < 0.1
        spin_for(car.ex, 0.5)
        d = car.diags[-1]
        assert int(d["solver_failures"]) > 20 and int(d["neutral_commands"]) > 5
        assert d["level"] == 1  # WARN
        assert all(np.isfinite(c[1:]).all() for c in car.commands)
        _, rc = proc.stop()
        assert rc == 0, proc.output()


def test_a_node_behind_solves_less_often_and_plays_its_plan_between_solves(env, tmp_path):
    """A solve budget of 5 % of the period: every solve overruns it, as every solve does on a
    starved machine. The node solves every 2 or 3 periods, sends the plan's later inputs in
    between, plans more cautiously, says so in /diagnostics, and still drives the car."""
    with _node_and_car(env, tmp_path, "mpc_behind",
                       "-p", "mpc.solve_budget_share:=0.05") as (proc, car):
        t0 = time.time()
        car.drive(4.0)
        _assert_driving(car, 1.0)
        _assert_along_the_track(car)
        assert _gaps(car.commands, t0 + 0.5) < 0.1  # a command every period still
        d = [d for d in car.diags if d["armed"] == "True"][-1]  # while it drove
        assert int(d["solve_every_periods"]) >= 2 and float(d["caution"]) < 1.0, d
        assert int(d["planned_commands"]) > 0.3 * int(d["solves"]), d
        assert d["level"] == 1 and "behind" in d["message"], d
        _, rc = proc.stop()
        assert rc == 0, proc.output()


def test_a_car_that_spun_round_is_driven_back_to_the_line_and_the_mpc_takes_over(env,
                                                                                  tmp_path):
    """The car stands backwards on the track, as after a spin: the MPC cannot plan from
    there, so the track driver turns it round (WARN "recovering", counted), then hands back."""
    with _node_and_car(env, tmp_path, "mpc_lost") as (proc, car):
        car.x[1], car.x[4] = 0.0, car.x[4] + math.pi
        car.u = (0.0, 0.0)
        car.drive(6.0)
        lost = [d for d in car.diags if "recovering" in d["message"]]
        assert lost and lost[0]["level"] == 1, car.diags[-3:]
        d = car.diags[-1]
        assert int(d["recoveries"]) >= 1 and int(d["recovery_commands"]) > 10, d
        p = TRACK.project(car.x[0], car.x[2])
        assert abs(p.lateral) < TRACK.half_width[p.index], "left the track"
        assert abs(math.remainder(p.heading - car.x[4], math.tau)) < 0.6, car.x  # turned round
        _assert_driving(car, 0.5, last_s=2.0)
        _, rc = proc.stop()
        assert rc == 0, proc.output()
        out = proc.output()
        assert "the car is lost (heading" in out and "the MPC drives again" in out, out


def test_bad_parameters_stop_the_node_with_a_clear_error(env, tmp_path):
    proc = _node(env, tmp_path, "mpc_bad", "-p", "mpc.horizon_steps:=0",
                 "-p", "mpc.q_contuor:=1.0")  # and a typo: warned of, by the name it meant
    rc = proc.proc.wait(20)
    assert rc == 2 and "mpc.horizon_steps must be" in proc.output()
    assert "ignored: mpc.q_contuor (did you mean mpc.q_contour?)" in proc.output()
