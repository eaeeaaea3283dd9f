"""What orca_replay writes beside the output bag: the estimates as CSV, the chapter 5 figures,
and the printed summary."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from msg_adapters import ESTIMATE_TYRE_NAMES, TYRE_NAMES
from orca_estimator.offline import plots as figs
from orca_estimator.offline.replay import LABELS, ReplaySummary, accuracy, truth_arrays
from orca_estimator.track import Track


def write_csv(summary: ReplaySummary, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["estimator", "t_s", "Px_m", "vx_mps", "Py_m", "vy_mps", "psi_rad",
                    "psi_dot_rad_s", *ESTIMATE_TYRE_NAMES])  # TYRE_NAMES, then the rest
        n_extra = len(ESTIMATE_TYRE_NAMES) - len(TYRE_NAMES)
        for name, tr in summary.tracks.items():
            extras = tr.extras or [(math.nan,) * n_extra] * len(tr.t)
            for t, x, ty, ex in zip(tr.t, tr.x, tr.tyres, extras):
                w.writerow([name, f"{t:.9f}", *(f"{v:.9g}" for v in x),
                            *(f"{v:.9g}" for v in (*ty, *ex))])
    return path


class _Series:
    """A track as the figures take it (offline.plots.Series)."""

    def __init__(self, t: np.ndarray, x: np.ndarray, tyres: np.ndarray) -> None:
        self.t, self.x, self.tyres = t, x, tyres


class _Reference:
    """The bag's truth as the figures take it (offline.plots.Reference)."""

    def __init__(self, summary: ReplaySummary) -> None:
        self.t, self.x, tyres = truth_arrays(summary)
        self.slip_angle_front, self.slip_angle_rear = tyres[:, 0], tyres[:, 1]


def plots(summary: ReplaySummary, out_dir: str | Path, track: Track | None = None,
          ) -> list[Path]:
    """Chapter 5 figures of the replayed tracks: against the bag's truth where it has one,
    the estimates alone where not; the track's edges only when it is given."""
    logs = {LABELS.get(name, name): _Series(*tr.arrays())
            for name, tr in summary.tracks.items() if tr.t}
    ref = _Reference(summary) if summary.has_truth else None
    out = Path(out_dir)
    return [
        figs.save(figs.fig_path(ref, logs, track), out / "fig5_1_path.png"),
        figs.save(figs.fig_speeds(ref, logs), out / "fig5_2_speeds.png"),
        figs.save(figs.fig_slip(ref, logs), out / "fig5_3_slip.png"),
    ]


def summary_lines(bag: str, s: ReplaySummary) -> list[str]:
    lines = [f"replayed {bag}: {s.frames} camera frames, {s.commands} commands, "
             f"{s.bag_duration_s:.1f} s of bag in {s.wall_s:.2f} s "
             f"({s.frames_per_s:.0f} frames/s); corrupt messages skipped: {s.corrupt}"]
    for name, c in s.counters.items():
        lines.append(
            f"  {name}: accepted {c.accepted}, gated {c.gated}, pose steps {c.pose_steps}, "
            f"tracker faults {c.tracker_faults}, rejected non-finite "
            f"{c.rejected_nonfinite}, out of order {c.rejected_out_of_order}, duplicate "
            f"{c.rejected_duplicate}, camera timeouts {c.camera_timeouts}, resets "
            f"{c.resets + c.time_jumps + c.divergences}, commands clamped "
            f"{c.commands_clamped}, stale-command frames {c.command_timeouts}")
    acc = accuracy(s)
    if acc:
        lines.append("accuracy against the bag's truth (after the first second):")
        lines.append(f"  {'estimator':10} {'vx m/s':>8} {'vy m/s':>8} {'r rad/s':>8} "
                     f"{'a_f deg':>8} {'a_r deg':>8} {'Fry N':>8} {'pos mm':>8}")
        for name, r in acc.items():
            lines.append(f"  {name:10} {r['vx']:8.4f} {r['vy']:8.4f} {r['yaw_rate']:8.3f} "
                         f"{r.get('slip_front_deg', math.nan):8.2f} "
                         f"{r.get('slip_rear_deg', math.nan):8.2f} "
                         f"{r.get('Fry', math.nan):8.4f} {1e3 * r['pos']:8.2f}")
    return lines
