"""Process noise Q for the thesis EKF from simulated truth (how config/dnano.yaml got its Q).

1. Shape: the variance of the filter model's one-step prediction error on the true trajectory,
   w_k = x(t_{k+1}) - f(x(t_k), u_k, Ts), per state.
2. Scale: those residuals are correlated in time (model mismatch, not white noise), so their
   variance understates how fast errors grow. One factor scales the whole diagonal; the one
   whose mean NEES over the tuning runs is nearest the state dimension (6) is chosen.
Both steps use the scenarios' tuning seeds (100..), which the accuracy benchmark (seeds 0..)
does not use. Prints the result as YAML for the `noise:` section.

    python tools/tune_noise.py [--seeds 3] [--params config/dnano.yaml]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from orca_estimator.core.model import STATE_NAMES, SingleTrackModel
from orca_estimator.core.params import EstimatorParams, default_params_path, load_params
from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.sim.scenarios import make_scenario
from orca_estimator.sim.simulator import SimRun

KEYS = ("q_px_m2", "q_vx_m2_s2", "q_py_m2", "q_vy_m2_s2", "q_yaw_rad2", "q_yaw_rate_rad2_s2")
SCENARIOS = ("nominal", "limit", "drift", "stop_and_go")
FACTORS = (1.0, 2.0, 3.0, 5.0, 10.0)


def residuals(params: EstimatorParams, run: SimRun) -> np.ndarray:
    model = SingleTrackModel(params)
    ts = params.filter.ts_s
    idx = run.truth_index(run.cam_t)
    out = []
    for a, b in itertools.pairwise(idx):
        u = run.cmd_u[np.searchsorted(run.cmd_t, run.t[a] + 1e-9) - 1]
        out.append(run.x[b] - model.step(run.x[a], u, ts, params.filter.substeps))
    return np.array(out)


def tune_q(params: EstimatorParams, seeds: int = 3, verbose: bool = False) -> dict[str, float]:
    """Q's diagonal for params' model (module docstring), as 'noise.<name>' keys."""
    runs = [make_scenario(sc, 100 + s).run(100 + s) for sc in SCENARIOS for s in range(seeds)]
    w = np.vstack([residuals(params, run) for run in runs])
    var = w.var(axis=0)
    if verbose:
        print(f"# {len(w)} one-step residuals on {len(runs)} tuning runs; std per state:")
        for name, v in zip(STATE_NAMES, var):
            print(f"#   {name:8s} {np.sqrt(v):.3e}")
    best = None
    for factor in FACTORS:
        p = params.replace(**{f"noise.{k}": float(v * factor) for k, v in zip(KEYS, var)})
        nees = float(np.mean([score(run_estimator(ThesisEKF(p), run), run)["nees_mean"]
                              for run in runs]))
        if verbose:
            print(f"#   Q factor {factor:4.1f}: mean NEES {nees:6.2f}")
        if best is None or abs(nees - 6.0) < abs(best[1] - 6.0):
            best = (factor, nees)
    if verbose:
        print(f"# chosen factor {best[0]:g} (mean NEES {best[1]:.2f})")
    return {f"noise.{k}": float(f"{v * best[0]:.3e}") for k, v in zip(KEYS, var)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default=None)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    q = tune_q(load_params(args.params or default_params_path()), args.seeds, verbose=True)
    print("noise:")
    for k, v in q.items():
        print(f"  {k.split('.', 1)[1]}: {v:.3e}")


if __name__ == "__main__":
    main()
