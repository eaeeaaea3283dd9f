"""The thesis' chapter 5 figures, against a reference where there is one (matplotlib, Agg).

The reference is the simulator's truth (sim.simulator.SimRun) or a bag's truth topics; an
estimate is drawn alone where there is neither, and the track only where it is known."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from orca_estimator.track import Track


class Series(Protocol):
    """An estimator's output over time (eval.evaluation.Series is one)."""

    t: np.ndarray  # [K] [s]
    x: np.ndarray  # [K, 6] [Px, vx, Py, vy, psi, psi_dot]
    tyres: np.ndarray  # [K, 5] slip_angle_front, slip_angle_rear, Ffy, Fry, Frx


class Reference(Protocol):
    """The true motion (sim.simulator.SimRun is one)."""

    t: np.ndarray
    x: np.ndarray
    slip_angle_front: np.ndarray
    slip_angle_rear: np.ndarray


SimulatedRun = Any  # sim.simulator.SimRun: for the figures of simulated runs only
TRUTH_STYLE = {"color": "k", "lw": 1.2, "label": "truth"}
STYLES = [
    {"color": "tab:blue", "lw": 1.0, "ls": "--"},
    {"color": "tab:red", "lw": 0.8, "ls": ":"},
    {"color": "tab:green", "lw": 0.8, "ls": "-."},
]


def _truth(run: SimulatedRun, log: Series) -> np.ndarray:
    return run.truth_index(log.t)


def _track(ax, track: Track | None) -> None:
    if track is None:
        return
    for edge in (track.inner, track.outer):
        closed = np.vstack([edge, edge[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="0.75", lw=0.8)


def fig_path(run: Reference | None, logs: dict[str, Series], track: Track | None,
             ax=None) -> plt.Figure:
    """Fig. 5.1: estimated against true path."""
    fig = None if ax is not None else plt.figure(figsize=(6, 6))
    ax = ax or fig.gca()
    _track(ax, track)
    if run is not None:
        ax.plot(run.x[:, 0], run.x[:, 2], **TRUTH_STYLE)
    for (name, log), st in zip(logs.items(), STYLES):
        ax.plot(log.x[:, 0], log.x[:, 2], label=name, **st)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("path (fig. 5.1)")
    ax.legend(loc="best", fontsize=7)
    return fig or ax.figure


def fig_speeds(run: Reference | None, logs: dict[str, Series], axes=None) -> plt.Figure:
    """Fig. 5.2: longitudinal and lateral speed."""
    fig = None
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for i, (col, label) in enumerate(((1, "vx [m/s]"), (3, "vy [m/s]"))):
        ax = axes[i]
        if run is not None:
            ax.plot(run.t, run.x[:, col], **TRUTH_STYLE)
        for (name, log), st in zip(logs.items(), STYLES):
            ax.plot(log.t, log.x[:, col], label=name, **st)
        ax.set_ylabel(label)
    axes[0].set_title("speeds (fig. 5.2)")
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    return fig or axes[0].figure


def fig_slip(run: Reference | None, logs: dict[str, Series], axes=None) -> plt.Figure:
    """Fig. 5.3: front and rear slip angles."""
    fig = None
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for i, label in enumerate(("front slip [deg]", "rear slip [deg]")):
        ax = axes[i]
        if run is not None:
            truth = run.slip_angle_front if i == 0 else run.slip_angle_rear
            ax.plot(run.t, np.degrees(truth), **TRUTH_STYLE)
        for (name, log), st in zip(logs.items(), STYLES):
            ax.plot(log.t, np.degrees(log.tyres[:, i]), label=name, **st)
        ax.set_ylabel(label)
    axes[0].set_title("slip angles (fig. 5.3)")
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    return fig or axes[0].figure


def fig_open_loop(run: SimulatedRun, paths: dict[str, tuple[np.ndarray, np.ndarray]],
                  track: Track | None, marks_s: float = 1.0) -> plt.Figure:
    """Figs. 5.4 and 5.5: the filter's model driven open loop by the recorded inputs, against
    the true path over the same time span."""
    fig, ax = plt.subplots(figsize=(6, 6))
    _track(ax, track)
    t_all = np.concatenate([t for t, _ in paths.values()])
    sel = (run.t >= t_all.min()) & (run.t <= t_all.max())
    ax.plot(run.x[sel, 0], run.x[sel, 2], **TRUTH_STYLE)
    for (name, (t, x)), st in zip(paths.items(), STYLES):
        ax.plot(x[:, 0], x[:, 2], label=name, **st)
        every = max(1, int(round(marks_s / (t[1] - t[0]))))
        ax.plot(x[::every, 0], x[::every, 2], "o", ms=3, color=st["color"])
    ax.set_aspect("equal")
    ax.legend(fontsize=7)
    ax.set_title("open-loop model prediction (figs. 5.4, 5.5)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return fig


def fig_corner(run: SimulatedRun, logs: dict[str, Series], t0: float, t1: float) -> plt.Figure:
    """Figs. 5.6 and 5.7: rear lateral force and lateral speed through a corner."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    sel = (run.t >= t0) & (run.t <= t1)
    axes[0].plot(run.t[sel], run.Fry[sel], **TRUTH_STYLE)
    axes[1].plot(run.t[sel], run.x[sel, 3], **TRUTH_STYLE)
    for (name, log), st in zip(logs.items(), STYLES):
        s = (log.t >= t0) & (log.t <= t1)
        axes[0].plot(log.t[s], log.tyres[s, 3], label=name, **st)
        axes[1].plot(log.t[s], log.x[s, 3], label=name, **st)
    axes[0].set_ylabel("Fry [N]")
    axes[1].set_ylabel("vy [m/s]")
    axes[1].set_xlabel("t [s]")
    axes[0].set_title("rear lateral force and lateral speed in a corner (figs. 5.6, 5.7)")
    axes[0].legend(fontsize=7)
    return fig


def overview(run: SimulatedRun, logs: dict[str, Series], track: Track | None,
             path: str | Path) -> Path:
    """One page: path, speeds and slip angles."""
    fig = plt.figure(figsize=(13, 8))
    grid = fig.add_gridspec(4, 2, width_ratios=(1, 1.4))
    fig_path(run, logs, track, ax=fig.add_subplot(grid[:, 0]))
    fig_speeds(run, logs, axes=[fig.add_subplot(grid[i, 1]) for i in (0, 1)])
    fig_slip(run, logs, axes=[fig.add_subplot(grid[i, 1]) for i in (2, 3)])
    fig.tight_layout()
    return save(fig, path)


def save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_bias(run: SimulatedRun, log: Series, title: str = "") -> plt.Figure:
    """The IMU bias estimates against the simulated biases over a run."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    est = log.extras["imu_bias"]
    names = ("gyro z [rad/s]", "accel x [m/s^2]", "accel y [m/s^2]")
    for i, ax in enumerate(axes):
        ax.plot(run.imu_t, run.imu_bias[:, i], "k", lw=1.5, label="simulated bias")
        ax.plot(log.t, est[:, i], lw=1.0, label="estimate")
        ax.set_ylabel(names[i])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t [s]")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    return fig
