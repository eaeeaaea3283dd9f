"""What every node's main() shares: rclpy without its own signal handlers, a spin loop that
stops on the first SIGINT or SIGTERM (a blocked rclpy.spin() can miss the first SIGINT), a
clean shutdown that lets the node flush what it writes, bounded in time, and a cheap clock."""

from __future__ import annotations

import faulthandler
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from orca_estimator.core.names import unknown_keys

SPIN_SLICE_S = 0.05  # how often the loop looks for a signal
# From the signal on, the node has this long to close and shut down. rclpy's and the
# middleware's teardown can deadlock (rclpy's shutdown from a callback, among others); past
# this, the process prints every thread's stack and exits with status 1 rather than hang its
# supervisor.
SHUTDOWN_LIMIT_S = 10.0
# A supervisor about to kill a node that does not stop sends this first: the node prints every
# thread's stack (faulthandler, as above) and goes on, so the log shows where it hung.
STACK_SIGNAL = signal.SIGUSR1
# A node still being built after this long says why it may take a while: the first start after
# an install compiles the filters' kernels (numba) before the node can subscribe.
SLOW_START_S = 3.0


# run()'s way to stop its loop from a callback (fail()); one node runs per process
_stop_with: list[Callable[[str], None]] = []


def fail(reason: str) -> None:
    """For a node that cannot go on (a recorder whose disk is full), from a callback or its
    close: run() prints the reason in one line, closes the node and returns 1. Not an
    exception: the executor would log its stack first."""
    if _stop_with:
        _stop_with[-1](reason)
    else:  # not under run(): a test's node, say
        raise RuntimeError(reason)


def make_executor():
    """rclpy's EventsExecutor (C++, event driven) where this rclpy has it: it costs a fraction
    of the CPU of the Python SingleThreadedExecutor per message (bench/bench_node_latency.py).
    ORCA_EXECUTOR=single_threaded selects the classic one."""
    if os.environ.get("ORCA_EXECUTOR", "events") == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except ImportError:
            pass
    return SingleThreadedExecutor()


def run(make_node: Callable[[], object], args: list[str] | None = None,
        close: Callable[[object], None] | None = None, name: str = "node") -> int:
    """Build the node, spin until a signal, then close(node) and shut down. A node that cannot
    start (SystemExit, a parameter out of range) returns 2 with its reason on stderr, one that
    cannot go on (fail() from a callback) 1."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []
    current = [Future()]  # the spin slice in progress
    starting = [True]

    def on_signal(*_) -> None:
        if not stop:  # faulthandler's watchdog is a C thread: it fires even with the GIL held
            faulthandler.dump_traceback_later(SHUTDOWN_LIMIT_S, exit=True)
        stop.append(1)
        if starting[0]:  # nothing to close yet: stop the build where it is (a compile, say)
            raise KeyboardInterrupt
        if not current[0].done():  # the slice returns now: under a flood of messages the
            current[0].set_result(None)  # executor can overrun its timeout by a second

    failed: list[str] = []

    def on_failure(reason: str) -> None:
        if not failed:
            print(f"{name}: {reason}", file=sys.stderr, flush=True)
        failed.append(reason)
        on_signal()

    _stop_with[:] = [on_failure]
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    faulthandler.register(STACK_SIGNAL, all_threads=True)
    notice = threading.Timer(SLOW_START_S, _say_slow_start, (name,))
    notice.daemon = True
    notice.start()
    try:
        node = make_node()
        warn_ignored_parameters(node)
        starting[0] = False
    except KeyboardInterrupt:  # a signal while it was being built: the watchdog stays armed,
        # since a thread the half-built node started may hold the exit
        print(f"{name}: stopped while starting", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 0
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except (rclpy.exceptions.ParameterException, rclpy.exceptions.NameValidationException,
            OSError, ValueError) as exc:  # a name that is no topic name: a car called "a b"
        print(f"{name}: cannot start: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    finally:
        notice.cancel()
    # Everything imported and built so far lives as long as the node: out of the collector's
    # reach, a full collection scans only what came later (with rclpy, numpy and the
    # estimator loaded, one took 60 ms here, longer than a control period)
    gc.freeze()
    executor = make_executor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            # a slice: every event in it is served inside the executor (the EventsExecutor:
            # in C++), not one Python loop turn per message. A new future each time, since
            # the Python executors add a callback to it per call.
            current[0] = Future()
            if stop:  # a signal before the new future: it completed the old one
                break
            executor.spin_until_future_complete(current[0], timeout_sec=SPIN_SLICE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if close is not None:
            close(node)
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()
        rclpy.try_shutdown()
        faulthandler.cancel_dump_traceback_later()
        _stop_with.clear()
    return 1 if failed else 0


def _say_slow_start(name: str) -> None:
    why = (": the first start after an install compiles the filters' kernels (numba, up to a "
           "minute, once; `python3 -m orca_estimator.filters.compiled` does it ahead)"
           if "numba" in sys.modules else "")
    print(f"{name}: still starting after {SLOW_START_S:g} s{why}", file=sys.stderr, flush=True)


def warn_ignored_parameters(node) -> None:
    """Log, once the node has declared its parameters, each params-file key it has no
    parameter for: rclpy ignores them, so a typo would leave a value at its default unsaid.
    (rclpy keeps the file's values for this node in Node._parameter_overrides.) run() calls it
    for every node; a node that validates its parameters calls it first, so that a typo is
    said even when a bad value stops the node."""
    if getattr(node, "_ignored_parameters_said", False):
        return
    node._ignored_parameters_said = True
    ignored = unknown_keys(getattr(node, "_parameter_overrides", {}), node._parameters)
    if ignored:
        node.get_logger().warning("parameters this node does not have, ignored: "
                                  + ", ".join(ignored))


def clock_ns(node) -> Callable[[], int]:
    """The node's clock now [ns], as a cheap call: time.time_ns while the node runs on the
    system clock (use_sim_time false, read once here), which is what rclpy's ROS clock then
    reads, at a fiftieth of Clock.now()'s cost; with simulated time, the ROS clock."""
    if node.get_parameter("use_sim_time").value:
        clock = node.get_clock()
        return lambda: clock.now().nanoseconds
    return time.time_ns
