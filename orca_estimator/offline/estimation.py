"""The offline replay's estimators, fed its decoded inputs in batches: in this process, or in a
forked worker process beside the one that reads, decodes and writes the bag, so that the two
halves of a replay run on two cores. Either way each CarEstimator gets the same calls in the
same order, so the estimates are the same to the bit (test_bags.py compares the output bags).

A batch is two arrays: the kind of each input (POSE, COMMAND, IMU, WHEEL) and a row of five
numbers for it. What comes back for each car: which rows are poses with an estimate, the
estimate's stamp, and its state, covariance and tyre values (what the output bag and the
scoring need) as one array.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import traceback
from collections import deque
from dataclasses import dataclass

import numpy as np

from msg_adapters import ESTIMATE_TYRE_NAMES
from msg_adapters.serialized import estimate_tyre_values
from orca_estimator.core.estimate import Estimate
from orca_estimator.pipeline import CarEstimator, Counters

POSE, COMMAND, IMU, WHEEL = 0, 1, 2, 3
# a row: POSE (t, x, y, yaw, now), COMMAND (t, D, delta), IMU (t, gyro z, ax, ay), WHEEL (t, omega)
N_ROW = 5
N_OUT = 42 + len(ESTIMATE_TYRE_NAMES)
OUT_X, OUT_P, OUT_TYRES = slice(0, 6), slice(6, 42), slice(42, N_OUT)  # ESTIMATE_TYRE_NAMES order
DEPTH = 3  # batches in flight to the worker: enough to keep both processes busy
MIN_WORKER_MESSAGES = 5000  # below this, forking costs more than the second core gives


@dataclass
class CarOutputs:
    """One car's estimates for a batch: rows where estimated is False have none."""

    estimated: np.ndarray  # bool [n]
    stamp_ns: np.ndarray  # int64 [n]: the estimate's stamp
    values: np.ndarray  # [n, N_OUT]: x, P row-major, the ESTIMATE_TYRE_NAMES values


class BatchEstimator:
    """The cars' estimators, driven by batches of inputs as the node's subscriptions would."""

    def __init__(self, cars: dict[str, CarEstimator]) -> None:
        self.cars = cars

    def run(self, kinds: np.ndarray, rows: np.ndarray) -> dict[str, CarOutputs]:
        cars = [(car, []) for car in self.cars.values()]  # each car's (row, estimate, stamp)
        for i, (kind, row) in enumerate(zip(kinds.tolist(), rows.tolist())):
            if kind == POSE:
                t = row[0]
                for car, done in cars:
                    res = car.on_pose(t, (row[1], row[2], row[3]), now=row[4])
                    if res.estimate is not None:
                        done.append((i, res.estimate, res.stamp))
            elif kind == COMMAND:
                for car, _ in cars:
                    car.on_command(row[0], row[1], row[2])
            elif kind == IMU:
                for car, _ in cars:
                    car.on_imu(row[0], row[1], row[2], row[3])
            else:
                for car, _ in cars:
                    car.on_wheel(row[0], row[1])
        return {name: _outputs(len(kinds), done) for name, (_, done) in zip(self.cars, cars)}

    def counters(self) -> dict[str, Counters]:
        return {name: car.counters for name, car in self.cars.items()}


def _outputs(n: int, done: list[tuple[int, Estimate, float]]) -> CarOutputs:
    """A batch of n inputs' outputs from the (row, estimate, stamp) of its estimates."""
    out = CarOutputs(np.zeros(n, bool), np.zeros(n, np.int64), np.empty((n, N_OUT)))
    if done:
        rows = [d[0] for d in done]
        out.estimated[rows] = True
        out.stamp_ns[rows] = [int(round(d[2] * 1e9)) for d in done]
        values = out.values
        values[rows, OUT_X] = [d[1].x for d in done]
        values[rows, OUT_P] = [d[1].P.ravel() for d in done]
        values[rows, OUT_TYRES] = [estimate_tyre_values(d[1]) for d in done]
    return out


class InlineEstimation:
    """Batches estimated in this process, as they are submitted."""

    def __init__(self, batch: BatchEstimator) -> None:
        self.batch = batch
        self._done: deque[dict[str, CarOutputs]] = deque()

    @property
    def full(self) -> bool:
        """A batch's outputs wait: take() them before the next submit()."""
        return bool(self._done)

    def submit(self, kinds: np.ndarray, rows: np.ndarray) -> None:
        self._done.append(self.batch.run(kinds, rows))

    def take(self) -> dict[str, CarOutputs]:
        """The oldest batch's outputs."""
        return self._done.popleft()

    def finish(self) -> dict[str, Counters]:
        return self.batch.counters()

    def close(self) -> None:
        pass


class WorkerError(RuntimeError):
    """The estimator's worker process failed: the message has its traceback, or its exit."""


class WorkerEstimation:
    """Batches estimated in a forked worker process, up to DEPTH in flight. The worker has
    its own copy of the estimators, made at the fork; finish() brings back their counters."""

    def __init__(self, batch: BatchEstimator) -> None:
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, batch), daemon=True,
                                 name="orca_replay estimator")
        self._proc.start()
        child.close()
        self.pending = 0

    @property
    def full(self) -> bool:
        """DEPTH batches in flight: take() the oldest before the next submit()."""
        return self.pending >= DEPTH

    def submit(self, kinds: np.ndarray, rows: np.ndarray) -> None:
        self._send((kinds, rows))
        self.pending += 1

    def take(self) -> dict[str, CarOutputs]:
        self.pending -= 1
        return self._reply()

    def finish(self) -> dict[str, Counters]:
        while self.pending:
            self.take()
        self._send(None)
        counters = self._reply()
        self._proc.join(timeout=10.0)
        return counters

    def close(self) -> None:
        """Stop the worker, whatever state it is in (after finish(): it has exited)."""
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=10.0)
        self._conn.close()

    def _send(self, msg) -> None:
        try:
            self._conn.send(msg)
        except OSError:  # the worker has gone (a broken pipe): raise what it said, or its exit
            while True:
                self._reply()

    def _reply(self):
        try:
            ok, value = self._conn.recv()
        except (EOFError, OSError):
            self._proc.join(timeout=10.0)
            raise WorkerError(f"the replay's estimator process ended (exit code "
                              f"{self._proc.exitcode}) before it answered") from None
        if not ok:
            raise WorkerError(f"the replay's estimator process failed:\n{value}")
        return value


def _serve(conn, batch: BatchEstimator) -> None:
    """The worker: each batch in, its outputs back; None in, the counters back, and exit.
    Ctrl-C is the parent's to handle: it stops the worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        while (msg := conn.recv()) is not None:
            conn.send((True, batch.run(*msg)))
        conn.send((True, batch.counters()))
    except Exception:  # sent to the parent, which raises it there
        conn.send((False, traceback.format_exc()))
    finally:
        conn.close()


def worker_available() -> bool:
    """Two cores for this process, fork to start the worker with the estimators as built, and
    no other thread: one could hold a lock (stderr's, say) at the fork, which the worker would
    then wait on for ever."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return (cores >= 2 and "fork" in multiprocessing.get_all_start_methods()
            and threading.active_count() == 1)


def default_jobs(message_count: int | None) -> int:
    """2 where the worker is worth its start (a bag of MIN_WORKER_MESSAGES or more, or of
    unknown size) and can run (worker_available); else 1."""
    big = message_count is None or message_count >= MIN_WORKER_MESSAGES
    return 2 if big and worker_available() else 1


def estimation(batch: BatchEstimator, jobs: int) -> InlineEstimation | WorkerEstimation:
    """jobs 1: in this process; 2: in a worker process."""
    return WorkerEstimation(batch) if jobs >= 2 else InlineEstimation(batch)
