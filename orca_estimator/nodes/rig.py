"""`orca_rig`: the whole rig on one machine, on loopback, then the offline analysis.

    orca_rig [--laps 2] [--controller mpc|stanley] [--a-lat 5.0] [--out out/rig]

Starts, each as its own process: the recorder (every topic to an MCAP bag), the simulated car
(`sim_car`: the ORCA plant inside the firmware simulator, behind a pty, and the camera system),
`bridge_node` on that pty, `estimator_node`, and the controller fed by the estimator's state
and tyres: `mpc_node` (the MPCC), or with --controller stanley the stand-in `controller`.
Inputs flow controller -> bridge -> pty -> firmware -> plant.
It shows laps, lap times and estimator health while it runs, stops everything cleanly after
the laps, replays the bag offline (EKF and Appendix A against the simulator's truth), writes the
chapter 5 plots and prints a summary; summary.json holds the same.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from orca_estimator.eval.cpu import cpu_seconds
from orca_estimator.sim.firmware_sim import parser as firmware_parser

# The estimator takes its input from the bridge's command_sent (each command as it went out to
# the car, stamped with its send time), not from the controller: the car gets a command at the
# bridge's send tick, 5 to 25 ms after the frame it answers, and the model needs to know when.
BRIDGE_RATE_HZ = 100.0
ACTUATION_DELAY_S = 0.002  # pty and firmware, after the send
# the MPC's command waits for the bridge's next send tick (half its period on average) first
MPC_ACTUATION_DELAY_S = 0.5 / BRIDGE_RATE_HZ + ACTUATION_DELAY_S
# command_sent stops only when the bridge does (a stalled host); the car then holds the last
# command until its own failsafe, so the estimator's command timeout is the firmware's
FIRMWARE_FAILSAFE_S = firmware_parser().get_default("failsafe_timeout")
LAP_LINE = r"(?:controller|mpc_node): lap (\d+) ([\d.]+) s"
SENSORS = {"camera": {}, "imu": {"sensors.imu_enabled": True},
           "imu+wheel": {"sensors.imu_enabled": True, "sensors.wheel_enabled": True}}
# nice levels above --priority: the plant first (it stands for the car and the cameras, which
# never wait); then the loop, whose stages wait on each other (estimator -> controller ->
# bridge), all at one level, since a starved estimator stalls the controller as surely as a
# starved controller does; the recorder, which buffers and is in no loop, behind it
PRIORITY_TIERS = {"sim_car": 10, "controller": 5, "estimator_node": 5, "bridge_node": 5,
                  "recorder": -5}
TOPICS = ["/camera/pose", "/command", "/command_sent", "/state", "/tyres", "/imu/data_raw",
          "/wheel_speeds", "/truth/state", "/truth/tyres", "/diagnostics"]


class Proc:
    def __init__(self, name: str, args: list[str], env: dict, log_dir: Path,
                 priority: int = 0) -> None:
        self.name = name
        self.lines: list[str] = []
        self.log = open(log_dir / f"{name}.log", "w")
        exe = str(Path(sys.executable).parent / args[0])
        # nice(1) rather than a preexec_fn, which may deadlock in a process with threads:
        # without the privilege it warns and runs the command at the default priority
        nice = ["nice", "-n", str(-priority)] if priority else []
        self.p = subprocess.Popen([*nice, exe, *args[1:]], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.t = threading.Thread(target=self._pump, daemon=True)
        self.t.start()

    def niceness(self) -> int | None:
        try:
            return os.getpriority(os.PRIO_PROCESS, self.p.pid)
        except OSError:
            return None

    def cpu_s(self) -> float:
        """User + system CPU time [s] the process has used so far (NaN where unreadable)."""
        return cpu_seconds(self.p.pid)

    def _pump(self) -> None:
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))
            self.log.write(line)
            self.log.flush()

    def stop(self, timeout: float = 3.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.send_signal(signal.SIGINT)
                try:
                    self.p.wait(2.0)
                except subprocess.TimeoutExpired:
                    self.p.send_signal(signal.SIGUSR1)  # its stack into its log (runner)
                    time.sleep(0.5)
                    self.p.kill()
                    self.p.wait()
        self.t.join(timeout=1.0)
        self.log.close()
        return self.p.returncode


def cpu_shares(before: dict[str, float], after: dict[str, float],
               wall_s: float) -> dict[str, float]:
    """Each process's CPU between two samples, as a share of one core [%] (where both were
    read)."""
    return {n: round(100.0 * (after[n] - a) / wall_s, 1) for n, a in before.items()
            if math.isfinite(a) and math.isfinite(after.get(n, math.nan)) and wall_s > 0}


def _find(lines: list[str], pattern: str) -> list[tuple[str, ...]]:
    return [m.groups() for line in lines if (m := re.search(pattern, line))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="orca_rig", description=__doc__.split("\n\n")[0])
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--controller", choices=("stanley", "mpc"), default="mpc",
                    help="mpc: mpc_node (config/mpcc.yaml); stanley: the stand-in track driver")
    ap.add_argument("--a-lat", type=float, default=4.0, help="stanley's speed profile [m/s^2]")
    ap.add_argument("--k-yaw-rate", type=float, default=None,
                    help="controller's yaw-rate feedback (default: the closed-loop test's)")
    ap.add_argument("--sensors", choices=tuple(SENSORS), default="imu+wheel",
                    help="what the estimator fuses: the camera alone, or with the car's IMU "
                    "(and wheel speed) from the bridge")
    ap.add_argument("--out", default="out/rig")
    ap.add_argument("--timeout", type=float, default=0.0, help="[s]; 0: 40 s per lap + 30")
    ap.add_argument("--priority", type=int, default=5,
                    help="run the rig's processes at nice -N, ahead of other work on the "
                    "machine, as a lab runs its control loop; needs CAP_SYS_NICE, else a "
                    "warning and the default priority; 0: leave it")
    ap.add_argument("--drive-for", type=float, default=0.0,
                    help="drive this long [s] and stop, however many laps (0: --laps laps)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    (out / "logs").mkdir(parents=True)
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_LOG_DIR", str((out / "ros_log").resolve()))
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    env["AMENT_PREFIX_PATH"] = sys.prefix
    env["PYTHONUNBUFFERED"] = "1"
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR",
                                             "ROS_DOMAIN_ID", "AMENT_PREFIX_PATH")})
    from orca_estimator.core.params import default_params_path

    link = (out / "ttyORCA").resolve()
    bag = (out / "rig.mcap").resolve()
    bag.unlink(missing_ok=True)  # the folder holds the last run; the recorder overwrites nothing
    params = str(default_params_path())
    t0 = time.monotonic()

    def start(name: str, argv: list[str]) -> Proc:
        tier = PRIORITY_TIERS[name] if args.priority else 0
        return Proc(name, argv, env, out / "logs", args.priority + tier)

    procs = {
        "recorder": start("recorder", ["recorder", "--ros-args", "-p", f"output:={bag}",
                                       "-p", f"topics:=[{', '.join(TOPICS)}]"]),
        "sim_car": start("sim_car", ["sim_car", "--ros-args", "-p", f"link:={link}"]),
    }
    while not link.exists() and time.monotonic() - t0 < 20:
        time.sleep(0.05)
    procs["bridge_node"] = start("bridge_node", ["bridge_node", "--ros-args", "-p",
                                                 f"port:={link}", "-p",
                                                 f"command_rate_hz:={BRIDGE_RATE_HZ}"])
    procs["estimator_node"] = start("estimator_node", [
        "estimator_node", "--ros-args", "--params-file", params, "-r", "command:=command_sent",
        "-p", f"actuation_delay_s:={ACTUATION_DELAY_S}",
        "-p", f"command_timeout_s:={FIRMWARE_FAILSAFE_S}",
        *[a for k, v in SENSORS[args.sensors].items() for a in ("-p", f"{k}:={str(v).lower()}")]])
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from msg_adapters.diagnostics import values_of
    from orca_estimator.nodes.runner import make_executor

    rclpy.init()
    probe = rclpy.create_node("orca_rig")
    ex = make_executor()
    ex.add_node(probe)
    # The recorder and the estimator must hear the bridge and the camera before the car is
    # driven: a recorder that discovered command_sent 3.5 s late made its bag replay diverge.
    wanted = {"/command_sent": {"recorder", "estimator_node"}, "/camera/pose":
              {"recorder", "estimator_node"}, "/imu/data_raw": {"recorder"},
              "/wheel_speeds": {"recorder"}}
    t_wait = time.monotonic()
    while time.monotonic() - t_wait < 20.0:
        ex.spin_once(timeout_sec=0.05)
        have = {t: {i.node_name for i in probe.get_subscriptions_info_by_topic(t)}
                for t in wanted}
        pubs = {t: probe.count_publishers(t) for t in wanted}
        if all(n <= have[t] and pubs[t] for t, n in wanted.items()):
            break
    else:
        print("orca_rig: warning: the recorder or the estimator is not subscribed to every "
              "input after 20 s; starting anyway", flush=True)
    time.sleep(0.3)
    if args.controller == "mpc":
        procs["controller"] = start("controller", [
            "mpc_node", "--ros-args", "--params-file",
            str(Path(params).with_name("mpcc.yaml")),
            "-p", f"actuation_delay_s:={MPC_ACTUATION_DELAY_S}"])
        how = "with the MPCC (mpc_node)"
    else:
        extra = [] if args.k_yaw_rate is None else ["-p", f"k_yaw_rate:={args.k_yaw_rate}"]
        procs["controller"] = start("controller", ["controller", "--ros-args", "-p",
                                                   f"a_lat_mps2:={args.a_lat}", *extra])
        how = f"at a_lat {args.a_lat:g} m/s^2 (stand-in controller)"
    niceness: dict[str, int | None] = {}
    if args.priority:
        base = os.getpriority(os.PRIO_PROCESS, 0)
        want = {n: base - args.priority - PRIORITY_TIERS[n] for n in procs}
        t_nice = time.monotonic()  # nice(1) sets it just after the process starts
        while True:
            niceness = {n: p.niceness() for n, p in procs.items()}
            low = [n for n, v in niceness.items() if v is None or v > want[n]]
            if not low or time.monotonic() - t_nice > 1.0:
                break
            time.sleep(0.05)
        print(f"orca_rig: warning: could not raise the priority of {', '.join(low)} (needs "
              "CAP_SYS_NICE): they share the CPU equally with anything else" if low else
              "orca_rig: nice " + ", ".join(f"{n} {v}" for n, v in niceness.items()), flush=True)
    what = f"for {args.drive_for:g} s" if args.drive_for else f"{args.laps} laps"
    print(f"orca_rig: 5 processes up on ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}; driving "
          f"{what} {how}", flush=True)

    health: dict[str, dict] = {}
    # CPU from here to the end of the drive: the laps, not the processes' start-up
    cpu0 = {**{n: p.cpu_s() for n, p in procs.items()}, "orca_rig": time.process_time()}
    t_cpu0 = time.monotonic()

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            health[st.hardware_id] = {"level": level, "message": st.message, **values_of(st)}

    probe.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    timeout = args.timeout or (args.drive_for + 30.0 if args.drive_for
                               else 40.0 * args.laps + 30.0)
    t_start, t_shown, failed = time.monotonic(), 0.0, None
    levels = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
    while True:
        ex.spin_once(timeout_sec=0.1)
        laps = _find(procs["controller"].lines, LAP_LINE)
        now = time.monotonic() - t_start
        if now - t_shown >= 2.0:
            t_shown = now
            e, b = health.get("car", {}), health.get("bridge", {})
            print(f"  t {now:5.1f} s | laps {len(laps)}/{args.laps} "
                  + (f"(last {float(laps[-1][1]):.2f} s) " if laps else "")
                  + f"| estimator {levels.get(e.get('level'), '-')} frames {e.get('frames', '-')}"
                  f" gated {e.get('gated', '-')} rejected {e.get('rejected_nonfinite', '-')} "
                  f"| bridge {levels.get(b.get('level'), '-')} imu {b.get('imu_rate_hz', '-')}"
                  " Hz", flush=True)
        if (now >= args.drive_for) if args.drive_for else (len(laps) >= args.laps):
            break
        dead = [n for n, p in procs.items() if p.p.poll() is not None]
        if dead:
            failed = f"process(es) exited early: {', '.join(dead)}"
            break
        if now > timeout:
            failed = f"timeout after {timeout:.0f} s with {len(laps)} laps"
            break
    cpu1 = {**{n: p.cpu_s() for n, p in procs.items()}, "orca_rig": time.process_time()}
    cpu = cpu_shares(cpu0, cpu1, time.monotonic() - t_cpu0)
    ex.shutdown()
    probe.destroy_node()
    rclpy.shutdown()
    rc = {}
    for name in ("controller", "estimator_node", "bridge_node", "sim_car"):
        rc[name] = procs[name].stop()
    time.sleep(0.3)
    rc["recorder"] = procs["recorder"].stop()
    laps = [float(t) for _, t in _find(procs["controller"].lines, LAP_LINE)]
    return analyse(args, out, bag, procs, rc, laps, failed, health, time.monotonic() - t0,
                   niceness, cpu)


def analyse(args, out: Path, bag: Path, procs, rc, laps, failed, health, wall,
            niceness: dict[str, int | None], cpu: dict[str, float]) -> int:
    from orca_estimator.bag import BagReader
    from orca_estimator.core.params import default_params_path, load_params
    from orca_estimator.offline.replay import accuracy, recorded_track, replay
    from orca_estimator.offline.report import plots
    from orca_estimator.pipeline import PipelineConfig
    from orca_estimator.track import Track

    counts: dict[str, int] = {}
    if bag.exists():
        for m in BagReader(bag).messages():
            counts[m.topic] = counts.get(m.topic, 0) + 1
    params = load_params(default_params_path()).replace(**SENSORS[args.sensors])
    s = replay(bag, params, command_topic="/command_sent",
               estimators=("ekf", "baseline"), keep_tracks=True,
               config=PipelineConfig(actuation_delay_s=ACTUATION_DELAY_S,
                                     command_timeout_s=FIRMWARE_FAILSAFE_S)
               ) if counts.get("/camera/pose") else None
    if s:  # the live node's own estimates, as recorded, beside the offline replays
        s.tracks = {"live EKF": recorded_track(bag, "/state", "/tyres"), **s.tracks}
    acc = accuracy(s) if s else {}
    figs = [str(p) for p in plots(s, out / "plots", Track.orca())] if s else []
    car = _find(procs["sim_car"].lines, r"published (\d+) camera frames \((\d+) dropped.*"
                r"received (\d+) commands")
    ctl = _find(procs["controller"].lines, r"received (\d+) states, sent (\d+) commands")
    progress = _find(procs["controller"].lines, r"progress (-?[\d.]+) m")
    summary = {
        "laps": laps, "wall_s": round(wall, 1), "exit_codes": rc, "failed": failed,
        "topics_recorded": counts,
        "camera_frames_published": int(car[0][0]) if car else None,
        "camera_frames_dropped_on_purpose": int(car[0][1]) if car else None,
        "commands_at_firmware": int(car[0][2]) if car else None,
        "states_at_controller": int(ctl[0][0]) if ctl else None,
        "commands_from_controller": int(ctl[0][1]) if ctl else None,
        "controller_progress_m": float(progress[-1][0]) if progress else None,
        "estimator_frames": int(health.get("car", {}).get("frames", 0)),
        "estimator_counts": {k: int(health.get("car", {}).get(k, 0)) for k in (
            "gated", "resets", "divergences", "time_jumps", "command_timeouts")},
        "bridge_commands_in": int(health.get("bridge", {}).get("commands_in", 0)),
        "niceness": niceness,
        "cpu_percent": {**cpu, "total": round(sum(cpu.values()), 1)},
        "accuracy": acc, "plots": figs,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print("\norca_rig summary")
    print(f"  laps: {', '.join(f'{t:.2f} s' for t in laps) or 'none'}   (wall {wall:.0f} s)")
    print(f"  exit codes: {rc}")
    pub = summary["camera_frames_published"]
    print(f"  camera frames: published {pub}, recorded {counts.get('/camera/pose', 0)}, "
          f"estimated {summary['estimator_frames']} (about 1 s of diagnostics lag)")
    print(f"  commands: controller sent {summary['commands_from_controller']}, recorded "
          f"{counts.get('/command', 0)}, bridge got {summary['bridge_commands_in']}, firmware got"
          f" {summary['commands_at_firmware']} (the bridge sends at its own fixed rate)")
    if cpu:
        print("  CPU while driving [% of one core]: " + ", ".join(f"{n} {v:.1f}" for n, v in
                                                           cpu.items())
              + f"; total {sum(cpu.values()):.1f}")
    print(f"  bag {bag}: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    if acc:
        print("  estimation error against the simulator's truth (live: the node's recorded "
              "output; ekf, baseline: offline replays of the bag):")
        for name, r in acc.items():
            print(f"    {name:9s} vx {r['vx']:.4f} m/s  vy {r['vy']:.4f} m/s  yaw rate "
                  f"{r['yaw_rate']:.3f} rad/s  rear slip {r.get('slip_rear_deg', float('nan')):.2f}"
                  f" deg  position {1e3 * r['pos']:.2f} mm")
    if figs:
        print(f"  plots: {', '.join(figs)}")
    ok = (failed is None and all(v == 0 for v in rc.values())
          and (args.drive_for > 0 or len(laps) >= args.laps))
    why = failed or "a process did not exit cleanly"
    print("orca_rig: " + ("done" if ok else f"FAILED: {why}"))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
