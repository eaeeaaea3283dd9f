"""Offline replay speed, end to end: read the bag, decode, estimate, encode, write the output
bag. Goal: 20 000 camera frames per second or more.

    python bench/bench_replay.py [--minutes 10] [--repeats 3] [--jobs 2 1] [--plain]

The input is a simulated run written as a bag (poses and commands at 100 Hz, no truth topics);
each repeat replays it with the thesis EKF into a new MCAP with the inputs and the estimates.
The same run with its IMU (200 Hz) and wheel speeds (100 Hz), fused, is the second bag.
Each replay runs with each of --jobs in turn (2: the estimator in a worker process, the
default for bags this size; 1: one process), with the CPU time each process spent a frame.
--plain also replays each with the compiled kernels switched off (the plain-Python filters),
interleaved with the compiled runs.

It first prints how much slower pure Python runs beside a busy process on this machine
(eval.cpu.sibling_slowdown): the replay's two processes can give at most 2 / that of one.

--breakdown also times the camera-only replay's parts on their own, in process, the best of
three each [us per camera frame]: reading the bag in stamp order, decoding the inputs, the
estimator (CarEstimator on the decoded inputs), and encoding and writing the outputs with the
input copies. Their sum is below the end-to-end figure by what the replay's own loop costs.
And CarEstimator's calls on the fused bag's inputs, each kind's mean [us].
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_ekf_step import kernels_off

from msg_adapters import serialized
from orca_estimator.bag import BagReader, BagWriter
from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval.cpu import sibling_slowdown
from orca_estimator.offline.replay import in_stamp_order, replay
from orca_estimator.pipeline import CarEstimator
from orca_estimator.sim.scenarios import make_scenario
from orca_estimator.sim.sim_bag import write_run

JOBS = {1: "one process", 2: "two processes"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the bag")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--jobs", type=int, nargs="+", default=[2, 1], choices=(1, 2),
                    help="replay with each: 2 processes, 1")
    ap.add_argument("--plain", action="store_true", help="also without the compiled kernels")
    ap.add_argument("--breakdown", action="store_true", help="also time the replay's parts")
    args = ap.parse_args()
    params = load_params(default_params_path())
    fused = params.replace(**{"sensors.imu_enabled": True, "sensors.wheel_enabled": True})
    slowdown = sibling_slowdown()
    print(f"this machine: pure Python takes {slowdown:.2f}x the CPU time beside a busy process "
          f"(two processes: at most {2 / slowdown:.2f}x one)")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        run = make_scenario("nominal", 0, duration_s=args.minutes * 60).run(0)
        bags = {"camera only": (Path(tmp) / "camera.mcap", False, params),
                "IMU + wheel fused": (Path(tmp) / "sensors.mcap", True, fused)}
        for bag, sensors, _ in bags.values():
            write_run(run, bag, truth=False, sensors=sensors)
        print(f"input: {args.minutes:g} min simulated, {run.cam_valid.sum()} frames, "
              + ", ".join(f"{k} {b.stat().st_size / 1e6:.1f} MB" for k, (b, _, _) in bags.items())
              + f" (made in {time.time() - t0:.0f} s)")
        parts = breakdown(bags["camera only"][0], params, Path(tmp)) if args.breakdown else None
        calls = per_call(bags["IMU + wheel fused"][0], fused) if args.breakdown else None
        rows = []
        CarEstimator(fused)  # the kernels loaded before the CPU times start
        for i in range(args.repeats):
            for kind, (bag, _, p) in bags.items():
                for mode, out in (("with output bag", Path(tmp) / f"out{i}.mcap"),
                                  ("estimate only", None)):
                    for jobs in args.jobs:
                        for plain in (False, True) if args.plain else (False,):
                            cpu = _cpu_s()
                            with kernels_off() if plain else contextlib.nullcontext():
                                s = replay(bag, p, out=out, jobs=jobs)
                            own, worker = (b - a for a, b in zip(cpu, _cpu_s(), strict=True))
                            label = (f"{kind}, {mode}, {JOBS[jobs]}"
                                     + (", plain Python" if plain else ""))
                            rows.append((label, s.frames, s.wall_s, s.frames_per_s,
                                         own / s.frames * 1e6, worker / s.frames * 1e6))
    print("| input, mode | frames | wall [s] | frames/s | this process's CPU [us/frame] | "
          "the worker's CPU [us/frame] |")
    print("|---|---:|---:|---:|---:|---:|")
    for mode in dict.fromkeys(r[0] for r in rows):
        sel = [r for r in rows if r[0] == mode]
        for _, frames, wall, fps, own, worker in sel:
            print(f"| {mode} | {frames} | {wall:.2f} | {fps:.0f} | {own:.1f} | {worker:.1f} |")
        med = float(np.median([r[3] for r in sel]))
        print(f"| {mode}, median of {len(sel)} | | | **{med:.0f}** | | |")
    if parts:
        frames = run.cam_valid.sum()
        print("\ncamera only, its parts alone (best of 3) [us per camera frame]:")
        print("| part | us/frame |")
        print("|---|---:|")
        for name, seconds in parts.items():
            print(f"| {name} | {seconds / frames * 1e6:.1f} |")
        print("\nIMU + wheel fused, CarEstimator's calls alone (the best of 3 runs' means) [us]:")
        print("| call | us |")
        print("|---|---:|")
        for name, us in calls.items():
            print(f"| {name} | {us:.1f} |")


def _cpu_s() -> tuple[float, float]:
    """CPU seconds so far of this process, and of its ended children (the replay's worker)."""
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time(), child.ru_utime + child.ru_stime


def breakdown(bag: Path, params, tmp: Path) -> dict[str, float]:
    """The camera-only replay's parts timed on their own (best of 3 each) [s]."""
    topics = {"/camera/pose", "/command"}

    def best(fn):
        out, times = None, []
        for _ in range(3):
            t0 = time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t0)
        return min(times), out

    def read():
        return list(in_stamp_order(BagReader(bag).messages(), topics, 1_000_000_000))

    def decode():
        return [(0, serialized.pose(m.data)) if m.topic == "/camera/pose"
                else (1, serialized.command(m.data, m.log_time_ns * 1e-9)) for m in msgs]

    def estimate():
        car, out = CarEstimator(params), []
        for kind, v in inputs:
            if kind == 0:
                res = car.on_pose(v[0], v[1])
                if res.estimate is not None:
                    out.append((res.estimate, serialized.ns_from_sec(res.stamp)))
            else:
                car.on_command(*v)
        return out

    def write():
        with BagWriter(tmp / "parts.mcap") as w:
            for topic, msgtype in (("/camera/pose", "geometry_msgs/msg/PoseStamped"),
                                   ("/command", "sensor_msgs/msg/JointState"),
                                   ("/state", "nav_msgs/msg/Odometry"),
                                   ("/tyres", "sensor_msgs/msg/JointState")):
                w.add_topic(topic, msgtype)
            for m in msgs:
                w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
            for est, ns in estimates:
                w.write("/state", serialized.odometry_cdr(est, ns, "track", "base_link"), ns, ns)
                w.write("/tyres", serialized.tyres_cdr(est, ns, "base_link"), ns, ns)

    t_read, msgs = best(read)
    t_decode, inputs = best(decode)
    t_estimate, estimates = best(estimate)
    t_write, _ = best(write)
    return {"read, in stamp order": t_read, "decode": t_decode,
            "estimate (CarEstimator)": t_estimate, "encode and write, with the input copies":
            t_write}


def per_call(bag: Path, params) -> dict[str, float]:
    """CarEstimator's calls on the fused bag's decoded inputs, each timed (the mean of each
    kind over the run, the best of 3 runs) [us]."""
    joints = ("rear_left_wheel_joint", "rear_right_wheel_joint")
    decode = {"/camera/pose": ("frame", lambda m: serialized.pose(m.data)),
              "/command": ("command", lambda m: serialized.command(m.data, 0.0)),
              "/imu/data_raw": ("IMU sample", lambda m: serialized.imu(m.data)),
              "/wheel_speeds": ("wheel speed", lambda m: serialized.wheel(m.data, joints))}
    inputs = [(decode[m.topic][0], decode[m.topic][1](m))
              for m in in_stamp_order(BagReader(bag).messages(), set(decode), 1_000_000_000)]
    best: dict[str, float] = {}
    for _ in range(3):
        car = CarEstimator(params)
        call = {"frame": lambda v, c=car: c.on_pose(v[0], v[1]),
                "command": lambda v, c=car: c.on_command(*v),
                "IMU sample": lambda v, c=car: c.on_imu(*v),
                "wheel speed": lambda v, c=car: c.on_wheel(*v)}
        spent: dict[str, list[float]] = {k: [] for k in call}
        for kind, v in inputs:
            t0 = time.perf_counter()
            call[kind](v)
            spent[kind].append(time.perf_counter() - t0)
        for kind, times in spent.items():
            best[kind] = min(best.get(kind, np.inf), float(np.mean(times)) * 1e6)
    return best


if __name__ == "__main__":
    main()
