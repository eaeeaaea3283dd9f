"""The accuracy benchmark: every estimator on every scenario over several seeds, scored against
the simulator's truth. Used by bench/accuracy.py (full) and the test suite (smoke)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import EstimatorParams, default_params_path, load_params
from orca_estimator.eval.evaluation import METRICS, EstimateLog, Estimator, run_estimator, score
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.kinematic_cv import KinematicCVEKF
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.sim.scenarios import SCENARIOS, make_scenario
from orca_estimator.sim.simulator import SimRun

EstimatorFactory = Callable[[], Estimator]


def default_estimators() -> dict[str, EstimatorFactory]:
    tuned = load_params(default_params_path("dnano.yaml"))
    thesis = load_params(default_params_path("thesis.yaml"))
    return {
        "thesis EKF (Q tuned)": lambda: ThesisEKF(tuned),
        "thesis EKF (Q eq. 3.11)": lambda: ThesisEKF(thesis),
        "Appendix A": lambda: AppendixAFilter(tuned),
        "kinematic CV EKF": lambda: KinematicCVEKF(tuned),
    }


@dataclass
class Result:
    scenario: str
    estimator: str
    seed: int
    metrics: dict[str, float]


def run_benchmark(
    estimators: dict[str, EstimatorFactory],
    scenarios: Iterable[str] = SCENARIOS,
    seeds: Iterable[int] = range(5),
    duration_s: float = 20.0,
    keep: Callable[[str, int], bool] | None = None,
) -> tuple[list[Result], dict[tuple[str, int], tuple[SimRun, dict[str, EstimateLog]]]]:
    """Returns per-run results, and the runs and logs that `keep(scenario, seed)` asks for."""
    results: list[Result] = []
    kept = {}
    for scenario in scenarios:
        for seed in seeds:
            run = make_scenario(scenario, seed, duration_s=duration_s).run(seed)
            logs = {}
            for name, make in estimators.items():
                log = run_estimator(make(), run)
                results.append(Result(scenario, name, seed, score(log, run)))
                logs[name] = log
            if keep is not None and keep(scenario, seed):
                kept[(scenario, seed)] = (run, logs)
    return results, kept


def aggregate(results: list[Result]) -> dict[str, dict[str, dict[str, float]]]:
    """scenario -> estimator -> metric -> mean over seeds ('diverged' -> count of seeds)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for r in results:
        out.setdefault(r.scenario, {}).setdefault(r.estimator, {})
    for scenario, by_est in out.items():
        for est in by_est:
            rows = [r.metrics for r in results if r.scenario == scenario and r.estimator == est]
            agg = {}
            for m in METRICS:
                vals = np.array([row[m] for row in rows], float)
                agg[m] = float(np.sum(vals)) if m == "diverged" else float(np.nanmean(vals))
            agg["seeds"] = len(rows)
            by_est[est] = agg
    return out


COLUMNS = (
    ("rmse_vx", "vx m/s", "{:.4f}"), ("rmse_vy", "vy m/s", "{:.4f}"),
    ("rmse_yaw_rate", "r rad/s", "{:.3f}"), ("rmse_slip_front_deg", "a_f deg", "{:.2f}"),
    ("rmse_slip_rear_deg", "a_r deg", "{:.2f}"), ("rmse_Ffy", "Ffy N", "{:.4f}"),
    ("rmse_Fry", "Fry N", "{:.4f}"), ("rmse_pos", "pos mm", "{:.2f}"),
    ("nees_mean", "NEES", "{:.1f}"), ("nees_in_95", "in 95%", "{:.2f}"),
    ("diverged", "div", "{:.0f}"),
)


def markdown_table(agg: dict[str, dict[str, dict[str, float]]]) -> str:
    head = "| scenario | estimator | " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|---|---|" + "---:|" * len(COLUMNS)
    lines = [head, sep]
    for scenario, by_est in agg.items():
        for est, m in by_est.items():
            cells = []
            for key, _, fmt in COLUMNS:
                v = m[key] * (1000.0 if key == "rmse_pos" else 1.0)
                cells.append("nan" if math.isnan(v) else fmt.format(v))
            lines.append(f"| {scenario} | {est} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def goals(agg, ekf: str = "thesis EKF (Q tuned)", baseline: str = "Appendix A") -> list[tuple]:
    """(goal, measured, met) for the accuracy targets."""
    out = []
    if "nominal" in agg:
        m = agg["nominal"][ekf]
        out.append(("nominal: rear slip RMSE <= 0.5 deg", f"{m['rmse_slip_rear_deg']:.2f} deg",
                    m["rmse_slip_rear_deg"] <= 0.5))
        out.append(("nominal: vy RMSE <= 0.02 m/s", f"{m['rmse_vy']:.4f} m/s",
                    m["rmse_vy"] <= 0.02))
    if "drift" in agg:
        m = agg["drift"][ekf]
        out.append(("drift: rear slip RMSE <= 2 deg", f"{m['rmse_slip_rear_deg']:.2f} deg",
                    m["rmse_slip_rear_deg"] <= 2.0))
    for scenario, by_est in agg.items():
        if baseline not in by_est:
            continue
        for axle in ("front", "rear"):
            key = f"rmse_slip_{axle}_deg"
            ratio = by_est[baseline][key] / by_est[ekf][key]
            out.append((f"{scenario}: {axle} slip error >= 5x below the baseline's",
                        f"{ratio:.1f}x", ratio >= 5.0))
    div = sum(m["diverged"] for by_est in agg.values() for m in by_est.values()
              if by_est.get(ekf) is m)
    out.append(("no divergence of the EKF in any seed", f"{div:.0f} diverged", div == 0))
    nees = [by_est[ekf]["nees_mean"] for by_est in agg.values()]
    out.append(("NEES consistent (mean near 6 for 6 states)",
                ", ".join(f"{v:.1f}" for v in nees), all(2.0 <= v <= 12.0 for v in nees)))
    return out


def open_loop_errors(params: EstimatorParams, run: SimRun, horizons_s=(1.0, 3.0),
                     starts_every_s: float = 1.0) -> dict[float, float]:
    """Thesis chapter 5.2: the filter's model from the true state, driven open loop by the
    recorded commands. Mean position error after each horizon over windows starting every
    `starts_every_s`."""
    model = SingleTrackModel(params)
    ts = params.filter.ts_s
    errs: dict[float, list[float]] = {h: [] for h in horizons_s}
    horizon_max = max(horizons_s)
    t0 = 1.0
    while t0 + horizon_max <= run.t[-1]:
        _, x = open_loop(model, run, t0, horizon_max, ts)
        for h in horizons_s:
            k = int(round(h / ts))
            truth = run.x[run.truth_index(t0 + h)]
            errs[h].append(math.hypot(x[k, 0] - truth[0], x[k, 2] - truth[2]))
        t0 += starts_every_s
    return {h: float(np.mean(v)) for h, v in errs.items()}


def open_loop(model: SingleTrackModel, run: SimRun, t0: float, duration_s: float, ts: float):
    """The model's path from the true state at t0 under the recorded commands."""
    n = int(round(duration_s / ts))
    x = run.x[run.truth_index(t0)].copy()
    out = np.zeros((n + 1, 6))
    out[0] = x
    for k in range(n):
        t = t0 + k * ts
        u = run.cmd_u[max(0, np.searchsorted(run.cmd_t, t + 1e-9) - 1)]
        x = model.step(x, u, ts)
        out[k + 1] = x
    return t0 + np.arange(n + 1) * ts, out
