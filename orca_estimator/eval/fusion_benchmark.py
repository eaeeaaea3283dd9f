"""The sensor-fusion rows of the accuracy benchmark: the estimator as the node runs it (pipeline)
with the camera alone, with the IMU, with IMU and wheel speed, each with in-order and late
delivery; the bias error over time, the position error growth in a 0.5 s camera dropout, the
horizon's prediction error and the slip ratio. Used by bench/accuracy.py and the test suite
(smoke)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from orca_estimator.core.params import EstimatorParams
from orca_estimator.eval.evaluation import EstimateLog, run_pipeline, score, state_errors
from orca_estimator.pipeline import CarEstimator, PipelineConfig
from orca_estimator.sim.scenarios import SCENARIOS, make_scenario
from orca_estimator.sim.simulator import SimRun

LATE_MAX_S = 0.03
HORIZON_STEPS = 10
BIAS_TIMES_S = (1.0, 2.0, 5.0, 10.0, 19.0)
# (row name, sensor overrides, late)
ROWS = (
    ("camera only", {}, False),
    ("camera only, late", {}, True),
    ("camera only, trapezoid", {"filter.trapezoid_kinematics": True}, False),
    ("EKF + IMU", {"sensors.imu_enabled": True}, False),
    ("EKF + IMU, late", {"sensors.imu_enabled": True}, True),
    ("EKF + IMU + wheel", {"sensors.imu_enabled": True, "sensors.wheel_enabled": True}, False),
    ("EKF + IMU + wheel, late", {"sensors.imu_enabled": True, "sensors.wheel_enabled": True},
     True),
)
# the pipeline coasts through every dropout (as the camera-only rows do) instead of re-initialising
CONFIG = PipelineConfig(camera_timeout_s=2.0)


@dataclass
class FusionResult:
    scenario: str
    row: str
    seed: int
    metrics: dict[str, float]


def extra_metrics(log: EstimateLog, run: SimRun, bursts, ts: float = 0.01) -> dict[str, float]:
    """Horizon error at 1 and 10 steps of ts, slip-ratio error, bias error at BIAS_TIMES_S, and the
    position error growth over the first 0.5 s camera dropout."""
    out: dict[str, float] = {}
    keep = log.t >= 1.0
    if "horizon_xy" in log.extras:
        pred = log.extras["horizon_xy"]
        for k in (1, HORIZON_STEPS):
            truth = run.x[run.truth_index(log.t + k * ts)][:, [0, 2]]
            d = np.linalg.norm(pred[:, k - 1] - truth, axis=1)[keep]
            out[f"horizon_{k}_m"] = float(np.sqrt(np.mean(d**2)))
    truth_kappa = run.Frx[run.truth_index(log.t)] / 1.0  # simulator: kappa = Frx / (1 N)
    sr = log.extras["slip_ratio_rear"]
    out["rmse_kappa_model"] = float(np.sqrt(np.mean((sr[keep, 0] - truth_kappa[keep]) ** 2)))
    out["rmse_kappa_wheel"] = float(np.sqrt(np.mean((sr[keep, 1] - truth_kappa[keep]) ** 2)))
    bias = log.extras["imu_bias"]
    if len(run.imu_t) and np.all(np.isfinite(bias)):
        true = run.imu_bias[np.clip(np.searchsorted(run.imu_t, log.t), 0, len(run.imu_t) - 1)]
        for t in BIAS_TIMES_S:
            i = min(int(np.searchsorted(log.t, t)), len(log.t) - 1)
            e = np.abs(bias[i] - true[i])
            out[f"bias_gyro_{t:g}s"] = float(e[0])
            out[f"bias_accel_{t:g}s"] = float(np.hypot(e[1], e[2]))
    half = [b for b in bursts if abs(b[1] - 0.5) < 1e-9]
    if half:
        start, dur = half[0]
        e = state_errors(log, run)
        pe = np.hypot(e[:, 0], e[:, 2])
        i0, i1 = np.searchsorted(log.t, [start, start + dur]) - 1
        out["dropout_growth_m"] = float(pe[i1] - pe[i0])
    return out


def run_fusion_benchmark(params: EstimatorParams, scenarios: Iterable[str] = SCENARIOS,
                         seeds: Iterable[int] = range(5), duration_s: float = 20.0,
                         rows=ROWS, keep: tuple[str, int] | None = ("nominal", 0)):
    """Per-run results, and the logs of the run `keep` (for the bias figure)."""
    results: list[FusionResult] = []
    kept: tuple[SimRun, dict[str, EstimateLog]] | None = None
    for scenario in scenarios:
        for seed in seeds:
            sc = make_scenario(scenario, seed, duration_s=duration_s)
            run = sc.run(seed)
            logs = {}
            for name, over, late in rows:
                car = CarEstimator(params.replace(**over), CONFIG)
                log = run_pipeline(car, run, late_max_s=LATE_MAX_S if late else 0.0,
                                   seed=seed, horizon_steps=HORIZON_STEPS)
                m = score(log, run)
                m.update(extra_metrics(log, run, sc.config.camera.bursts, params.filter.ts_s))
                m["late_inserted"] = float(car.counters.late_inserted)
                m["rejected_too_old"] = float(car.counters.rejected_out_of_order
                                              + car.counters.imu_rejected
                                              + car.counters.wheel_rejected)
                results.append(FusionResult(scenario, name, seed, m))
                logs[name] = log
            if keep == (scenario, seed):
                kept = (run, logs)
    return results, kept


def aggregate(results: list[FusionResult]) -> dict[str, dict[str, dict[str, float]]]:
    """scenario -> row -> metric -> mean over seeds ('diverged': count)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for r in results:
        out.setdefault(r.scenario, {}).setdefault(r.row, {})
    for scenario, rows in out.items():
        for row in rows:
            runs = [r.metrics for r in results if r.scenario == scenario and r.row == row]
            keys = sorted(set().union(*runs))
            agg = {}
            for k in keys:
                vals = np.array([m.get(k, math.nan) for m in runs], float)
                agg[k] = float(np.nansum(vals)) if k == "diverged" else float(np.nanmean(vals))
            agg["seeds"] = len(runs)
            rows[row] = agg
    return out


COLUMNS = (
    ("rmse_vx", "vx m/s", "{:.4f}"), ("rmse_vy", "vy m/s", "{:.4f}"),
    ("rmse_yaw_rate", "r rad/s", "{:.3f}"), ("rmse_slip_front_deg", "a_f deg", "{:.2f}"),
    ("rmse_slip_rear_deg", "a_r deg", "{:.2f}"), ("rmse_pos", "pos mm", "{:.2f}"),
    ("horizon_1_m", "1-step mm", "{:.2f}"), ("horizon_10_m", "10-step mm", "{:.1f}"),
    ("rmse_kappa_model", "kappa", "{:.4f}"), ("rmse_kappa_wheel", "kappa wheel", "{:.4f}"),
    ("nees_mean", "NEES", "{:.1f}"), ("diverged", "div", "{:.0f}"),
)
MM = {"rmse_pos", "horizon_1_m", "horizon_10_m"}


def markdown_table(agg) -> str:
    head = "| scenario | estimator | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|---|---|" + "---:|" * len(COLUMNS)]
    for scenario, rows in agg.items():
        for row, m in rows.items():
            cells = []
            for key, _, fmt in COLUMNS:
                v = m.get(key, math.nan) * (1000.0 if key in MM else 1.0)
                cells.append("nan" if math.isnan(v) else fmt.format(v))
            lines.append(f"| {scenario} | {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bias_table(agg) -> str:
    lines = ["| scenario | estimator | " + " | ".join(
        f"gyro {t:g} s" for t in BIAS_TIMES_S) + " | " + " | ".join(
        f"accel {t:g} s" for t in BIAS_TIMES_S) + " |",
        "|---|---|" + "---:|" * (2 * len(BIAS_TIMES_S))]
    for scenario, rows in agg.items():
        for row in ("EKF + IMU", "EKF + IMU + wheel"):
            m = rows.get(row)
            if not m or f"bias_gyro_{BIAS_TIMES_S[0]:g}s" not in m:
                continue
            g = [f"{m[f'bias_gyro_{t:g}s']:.4f}" for t in BIAS_TIMES_S]
            a = [f"{m[f'bias_accel_{t:g}s']:.3f}" for t in BIAS_TIMES_S]
            lines.append(f"| {scenario} | {row} | " + " | ".join(g + a) + " |")
    return "\n".join(lines)


def goals(agg) -> list[tuple[str, str, bool]]:
    out = []
    if "drift" in agg:
        d = agg["drift"]
        for row in ("EKF + IMU", "EKF + IMU + wheel"):
            cut = 1.0 - d[row]["rmse_slip_rear_deg"] / d["camera only"]["rmse_slip_rear_deg"]
            out.append((f"drift: rear slip RMSE >= 30 % lower, {row} vs camera only",
                        f"{100 * cut:.0f} % lower ({d[row]['rmse_slip_rear_deg']:.2f} vs "
                        f"{d['camera only']['rmse_slip_rear_deg']:.2f} deg)", cut >= 0.30))
    if "dropouts" in agg:
        d = agg["dropouts"]
        for row in ("EKF + IMU", "EKF + IMU + wheel"):
            ratio = d["camera only"]["dropout_growth_m"] / d[row]["dropout_growth_m"]
            out.append((f"0.5 s dropout: position error growth >= 3x smaller, {row}",
                        f"{ratio:.1f}x ({1000 * d[row]['dropout_growth_m']:.1f} vs "
                        f"{1000 * d['camera only']['dropout_growth_m']:.1f} mm)", ratio >= 3.0))
    for row in ("EKF + IMU", "EKF + IMU + wheel"):
        costs = {}
        for scenario, rows in agg.items():
            for key in ("rmse_slip_rear_deg", "rmse_slip_front_deg", "rmse_vy", "rmse_vx",
                        "rmse_yaw_rate", "rmse_pos"):
                costs[f"{scenario} {key}"] = rows[f"{row}, late"][key] / rows[row][key] - 1.0
        worst = max(costs, key=costs.get)
        slips = {k: v for k, v in costs.items() if "slip" in k or "vy" in k or "pos" in k}
        worst_s = max(slips, key=slips.get)
        out.append((f"late data (<= 30 ms) costs <= 10 % accuracy, {row}: every state",
                    f"worst +{100 * costs[worst]:.0f} % ({worst})", costs[worst] <= 0.10))
        out.append((f"late data, {row}: slip angles, vy, position",
                    f"worst +{100 * slips[worst_s]:.1f} % ({worst_s})", slips[worst_s] <= 0.10))
    return out
