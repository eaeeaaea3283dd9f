"""What one compiled kernel call costs the live node: the camera frame's filter kernel
(compiled.predict_pose_fuse, config/dnano.yaml) against a compiled function that does nothing
with the same 18 arguments, and a Python call that does nothing; each timed alone (thread CPU
time), back to back and paced (one call per 10 ms, sleeping in between, as the node at 100 Hz).

    python bench/bench_kernel_paced.py [--calls 300] [--repeats 3] [--asm]

--asm compiles the kernels afresh (into a temporary cache: cached code cannot be inspected; about
45 s) and prints the kernel's size in machine instructions. Set NUMBA_OPT (0 to 3) to compare
LLVM's optimisation levels; each then needs --asm, since numba's cache does not key on it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def captured_call() -> tuple:
    """The arguments of a frame's predict_pose_fuse call, 200 frames into a simulated lap."""
    from orca_estimator.core.params import default_params_path, load_params
    from orca_estimator.filters import compiled
    from orca_estimator.pipeline import CarEstimator, PipelineConfig
    from orca_estimator.sim.scenarios import make_scenario

    run = make_scenario("nominal", 0, duration_s=3.0).run(0)
    car = CarEstimator(load_params(default_params_path()), PipelineConfig())
    kernel, seen = compiled.predict_pose_fuse, []

    def spy(*args):
        seen[:] = [a.copy() if hasattr(a, "copy") else a for a in args]
        return kernel(*args)

    compiled.predict_pose_fuse = spy
    try:
        for k in range(1, 200):
            car.on_command(run.cmd_t[k - 1], *run.cmd_u[k - 1])
            car.on_pose(run.cam_t[k], run.cam_z[k])
    finally:
        compiled.predict_pose_fuse = kernel
    if not seen:
        raise SystemExit("the kernels are not in use (numba missing, or ORCA_COMPILED=0)")
    return tuple(seen)


def cost_us(f, args: tuple, paced: bool, calls: int) -> float:
    """Median thread CPU time of one call [us]."""
    clock, out = time.thread_time_ns, []
    for _ in range(calls):
        if paced:
            time.sleep(0.01)
        t = clock()
        f(*args)
        out.append((clock() - t) / 1e3)
    return statistics.median(out)


def instructions(dispatcher) -> int:
    asm = next(iter(dispatcher.inspect_asm().values()))
    return sum(1 for line in asm.splitlines()
               if line.startswith("\t") and not line.startswith("\t."))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--asm", action="store_true")
    args = ap.parse_args()
    if args.asm:
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="orca_numba_")
    sys.path.insert(0, str(ROOT))
    from numba import njit

    from orca_estimator.filters import compiled

    call = captured_call()

    @njit
    def nothing(*a):
        return 0.0

    nothing(*call)
    cases = (("predict_pose_fuse", compiled.predict_pose_fuse, call),
             ("a compiled no-op, the same 18 arguments", nothing, call),
             ("a Python no-op", lambda: None, ()))
    print(f"thread CPU time per call [us], median of {args.calls} calls, {args.repeats} "
          f"alternating repeats (NUMBA_OPT={os.environ.get('NUMBA_OPT', '3')})")
    print("| call | back to back | paced 100 Hz |")
    print("|---|---|---|")
    rows = {name: ([], []) for name, _, _ in cases}
    for _ in range(args.repeats):
        for name, f, a in cases:
            rows[name][0].append(cost_us(f, a, False, args.calls))
            rows[name][1].append(cost_us(f, a, True, args.calls))
    for name, (b2b, paced) in rows.items():
        print(f"| {name} | {', '.join(f'{v:.1f}' for v in b2b)} | "
              f"{', '.join(f'{v:.1f}' for v in paced)} |")
    if args.asm:
        print(f"predict_pose_fuse: {instructions(compiled.predict_pose_fuse)} machine instructions")


if __name__ == "__main__":
    main()
