"""`mpc_node`: the model predictive contouring controller (orca_estimator/control/mpcc.py) on
the estimator's topics.

    ros2 run orca_estimator mpc_node --ros-args --params-file config/mpcc.yaml

  subscribes  state   nav_msgs/Odometry (the estimator's; raw, decoded by the package's codec)
              tyres   sensor_msgs/JointState (the estimator's slip angles, kept for diagnostics)
  publishes   command       sensor_msgs/JointState ["throttle", "steering"], stamped when sent
              mpc/path      nav_msgs/Path: the planned positions, one pose per step of Ts
              /diagnostics  diagnostic_msgs/DiagnosticArray, once per diagnostics_period_s

Every Ts (mpc.ts_s) it predicts the newest state forward to when the command will act (its
age, the expected solve time and actuation_delay_s, with the estimator's model and the last
command), solves one QP and publishes the first input. On a busy machine, where solves take
longer, control/pacing.py solves less often (every 2 or 3 periods), plays the plan's inputs
between solves and plans further from the tyres' limit (WARN "behind", counted as
planned_commands). What goes wrong is handled and counted in /diagnostics:
- no state, a state older than state_timeout_s, or one with NaN: the neutral command (D = 0,
  delta = 0), unarmed, until a fresh state arrives; the plan then starts from the centre line;
- a failed solve (OSQP's status not solved, the iteration limit): the previous plan shifted
  by one step, and after mpc.failures_before_neutral failures in a row the neutral command;
- the estimator restarting (its stamps jump back, or its position jumps by restart_jump_m
  from where the last state predicts): the plan is dropped and rebuilt from the centre line.
It prints "mpc_node: lap N T s" per completed lap, as the stand-in controller does.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState

from msg_adapters import cdr, diagnostics, serialized
from msg_adapters.geometry import xyzw_from_yaw
from msg_adapters.joints import STEERING, THROTTLE
from orca_estimator.control.mpcc import Mpcc, MpccConfig, MpccDriver
from orca_estimator.control.pacing import SolvePacer
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import ParameterError, default_params_path, load_params
from orca_estimator.nodes.base import OrcaNode
from orca_estimator.nodes.runner import clock_ns, run, warn_ignored_parameters
from orca_estimator.track import Track

NODE_PARAMS = {
    "model_params_file": "",
    "state_timeout_s": 0.1,
    "actuation_delay_s": 0.002,
    "restart_jump_m": 0.3,
    "diagnostics_period_s": 1.0,
}


@dataclasses.dataclass
class MpcCounters:
    solves: int = 0
    solver_failures: int = 0  # solves whose status was not solved (the shifted plan served)
    neutral_commands: int = 0  # periods with the neutral command (stale, NaN or failures)
    stale_states: int = 0  # periods without a fresh state
    nan_states: int = 0  # states refused for NaN/Inf
    malformed_messages: int = 0
    reinitialisations: int = 0  # estimator restarts seen: plan rebuilt
    planned_commands: int = 0  # periods served from the plan without a solve (a late machine)
    recoveries: int = 0  # times the car was lost (control/recovery.py)
    recovery_commands: int = 0  # periods driven by the track driver while it was lost


class MpcNode(OrcaNode):
    def __init__(self) -> None:
        super().__init__("mpc_node")
        self._now_ns = clock_ns(self)
        for key, default in NODE_PARAMS.items():
            self.declare_parameter(key, default)
        for f in dataclasses.fields(MpccConfig):
            self.declare_parameter(f"mpc.{f.name}", f.default)
        warn_ignored_parameters(self)
        flat = {f"mpc.{f.name}": self.get_parameter(f"mpc.{f.name}").value
                for f in dataclasses.fields(MpccConfig)}
        path = self.get_parameter("model_params_file").value or default_params_path()
        try:
            self.config = MpccConfig.from_flat(flat)
            params = load_params(path)
        except (ValueError, ParameterError, OSError) as exc:
            raise SystemExit(f"mpc_node: bad parameters: {exc}") from None
        self.state_timeout = float(self.get_parameter("state_timeout_s").value)
        self.delay = float(self.get_parameter("actuation_delay_s").value)
        self.restart_jump = float(self.get_parameter("restart_jump_m").value)
        self.model = SingleTrackModel(params)
        self.track = Track.orca()
        self.driver = MpccDriver(Mpcc(self.model, self.track, self.config))
        self.pacer = SolvePacer(self.config)
        self.counters = MpcCounters()
        self.state: tuple[float, np.ndarray] | None = None  # (stamp, x) of the newest state
        self.slip_rear = math.nan
        self.command = (0.0, 0.0)
        self.armed = False
        self.laps, self.t_lap = 0, None
        self.states_received = self.commands_sent = 0
        self.t_solve: float | None = None
        self.cmd_pub = self.create_publisher(JointState, "command", 10)
        self.path_pub = self.create_publisher(Path, "mpc/path", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Odometry, "state", self.on_state, 10, raw=True)
        self.create_subscription(JointState, "tyres", self.on_tyres, 10, raw=True)
        self.create_timer(self.config.ts_s, self.on_timer)
        self._diag_period = float(self.get_parameter("diagnostics_period_s").value)
        self.create_timer(self._diag_period, self.publish_diagnostics)
        self.get_logger().info(
            f"MPCC: N = {self.config.horizon_steps}, Ts = {self.config.ts_s} s, model {path}")

    def now(self) -> float:
        return self._now_ns() * 1e-9

    # -- inputs ----------------------------------------------------------------------------------
    def on_state(self, data: bytes) -> None:
        try:
            t, x = serialized.state(data)
        except cdr.CdrError:
            self.counters.malformed_messages += 1
            return
        if not (math.isfinite(t) and np.all(np.isfinite(x))):
            self.counters.nan_states += 1
            return
        self.states_received += 1
        if self.state is not None and self._restarted(t, x):
            self.counters.reinitialisations += 1
            self.driver.mpcc.reset()
            self.driver.forget_position()
            self.get_logger().warn("the estimator restarted: the plan starts again")
        self.state = (t, x)

    def _restarted(self, t: float, x: np.ndarray) -> bool:
        t0, x0 = self.state
        if t < t0 - 1e-6:
            return True
        dt = min(t - t0, 1.0)
        pred = self.model.step(x0, np.array(self.command), dt) if dt > 0 else x0
        return math.hypot(x[0] - pred[0], x[2] - pred[2]) > self.restart_jump

    def on_tyres(self, data: bytes) -> None:
        try:
            self.slip_rear = serialized.tyres(data)[1][1]
        except cdr.CdrError:
            self.counters.malformed_messages += 1

    # -- control ---------------------------------------------------------------------------------
    def on_timer(self) -> None:
        now = self.now()
        c = self.counters
        if self.state is None or now - self.state[0] > self.state_timeout:
            c.stale_states += 1
            if self.armed:  # the plan is as old as the state: start again when states return
                self.driver.mpcc.reset()
                self.t_solve = None
                age = math.inf if self.state is None else now - self.state[0]
                self.get_logger().warn(f"no fresh state ({age:.3f} s old): neutral command")
            self._neutral(now)
            return
        if self._recovering(now):
            return
        ts = self.config.ts_s
        pacer = self.pacer
        if (self.t_solve is not None and self.armed
                and now - self.t_solve < (pacer.every - 0.5) * ts):
            # a busy machine: between solves the plan's own later inputs, on time
            c.planned_commands += 1
            self.command = self.driver.planned(now, pacer.expected_solve_s, ts)
            self._publish(now, self.command)
            return
        t, x = self.state
        # the command goes out once the solve is done: plan from when it will act
        ahead = max(now - t, 0.0) + pacer.expected_solve_s + self.delay
        x_act = self.model.step(x, np.array(self.command), ahead, max(1, math.ceil(ahead / 0.01)))
        # a timer that fired late (a busy machine) moves the plan on by the periods missed
        periods = 1 if self.t_solve is None else round((now - self.t_solve) / ts)
        self.t_solve = now
        self.driver.mpcc.caution = pacer.caution
        cold = self.driver.mpcc.cold
        sol = self.driver.step(x_act, max(periods, 1), t=now)
        if not cold:  # a cold start iterates more: not what the next solves will take
            pacer.record(sol.solve_s)
        self.command = sol.command
        c.solves += 1
        if not sol.ok:
            c.solver_failures += 1
        if sol.neutral:
            c.neutral_commands += 1
        if self.armed == sol.neutral:
            self.get_logger().info("armed" if not sol.neutral else
                                   f"{self.driver.mpcc.config.failures_before_neutral} failed "
                                   "solves in a row: neutral command")
        self.armed = not sol.neutral
        self._publish(now, self.command)
        self._publish_path(now, sol.x)
        self._count_laps(now)

    def _recovering(self, now: float) -> bool:
        """The car is lost (a spin, a stall, off the line): the track driver's command."""
        rec = self.driver.recovery
        was = rec.active
        u = self.driver.recover(now, self.state[1])
        if rec.active != was:
            self.t_solve = None
            if rec.active:
                self.get_logger().warn(f"the car is lost ({rec.reason}): the track driver "
                                       "brings it back to the line")
            else:
                self.get_logger().info("back on the line: the MPC drives again")
        if u is None:
            return False
        self.counters.recovery_commands += 1
        self.armed = True
        self.command = u
        self._publish(now, u)
        self._count_laps(now)
        return True

    def _neutral(self, now: float) -> None:
        self.counters.neutral_commands += 1
        self.armed = False
        self.command = (0.0, 0.0)
        self._publish(now, self.command)

    def _publish(self, now: float, u: tuple[float, float]) -> None:
        self.commands_sent += 1
        self.cmd_pub.publish(cdr.encode_joint_state(int(now * 1e9), "", [THROTTLE, STEERING],
                                                    [float(u[0]), float(u[1])]))

    def _publish_path(self, now: float, xs: np.ndarray) -> None:
        ts = self.config.ts_s
        stamps = [int((now + k * ts) * 1e9) for k in range(len(xs))]
        poses = [(float(p[0]), float(p[2]), 0.0, *xyzw_from_yaw(float(p[4]))) for p in xs]
        self.path_pub.publish(cdr.encode_path(stamps[0], "track", stamps, poses))

    def _count_laps(self, now: float) -> None:
        if self.t_lap is None:
            self.t_lap = now
        laps = int(self.driver.s // self.track.length)
        if laps > self.laps:
            self.laps = laps
            print(f"mpc_node: lap {laps} {now - self.t_lap:.3f} s", flush=True)
            self.t_lap = now

    # -- diagnostics -----------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        times = self.driver.solve_times  # the driver's, emptied each period: bounded
        st = np.array(times) * 1e3 if times else np.array([math.nan])
        times.clear()
        c = self.counters
        c.recoveries = self.driver.recovery.count
        if not self.armed:
            level, message = "WARN", "unarmed: neutral command (no fresh state, or failures)"
        elif self.driver.recovery.active:
            level, message = "WARN", f"recovering: {self.driver.recovery.reason}"
        elif c.solver_failures and self.driver.mpcc.failures:
            level, message = "WARN", "solver failing: serving the shifted plan"
        elif self.pacer.every > 1:
            level, message = "WARN", (f"behind: solving every {self.pacer.every} periods, "
                                      f"caution {self.pacer.caution:.2f}")
        else:
            level, message = "OK", "controlling"
        values = {"armed": self.armed, "solve_p50_ms": float(np.percentile(st, 50)),
                  "solve_p99_ms": float(np.percentile(st, 99)), "solve_max_ms": float(st.max()),
                  "progress_m": self.driver.s, "laps": self.laps, "slip_angle_rear": self.slip_rear,
                  "duty": self.command[0], "steering": self.command[1],
                  "solve_every_periods": self.pacer.every, "caution": self.pacer.caution}
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [diagnostics.status("orca_estimator: mpc_node", "mpc", level, message, c,
                                         values)]
        self.diag_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    def close(node: MpcNode) -> None:
        c = node.counters
        print(f"mpc_node: received {node.states_received} states, sent {node.commands_sent} "
              f"commands, {c.solves} solves, {c.solver_failures} failed, "
              f"{c.neutral_commands} neutral, {node.driver.recovery.count} recoveries, "
              f"{node.laps} laps, progress "
              f"{node.driver.s:.2f} m", flush=True)

    return run(MpcNode, args, close, "mpc_node")


if __name__ == "__main__":
    raise SystemExit(main())
