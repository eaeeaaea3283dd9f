"""Process noise Q for the thesis EKF from simulated truth (how docs/parameters.md got Q).

Q is the covariance of the filter model's one-step prediction error on the true trajectory:
w_k = x(t_{k+1}) - f(x(t_k), u_k, Ts), over the scenarios' tuning seeds (100..), which the
accuracy benchmark (seeds 0..) does not use. Prints the diagonal as YAML.

    python tools/tune_noise.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from orca_estimator.model import STATE_NAMES, SingleTrackModel
from orca_estimator.params import EstimatorParams, load_params
from orca_estimator.scenarios import make_scenario


def residuals(params: EstimatorParams, scenario: str, seed: int) -> np.ndarray:
    run = make_scenario(scenario, seed).run(seed)
    model = SingleTrackModel(params)
    ts = params.filter.ts_s
    idx = run.truth_index(run.cam_t)
    out = []
    for a, b in itertools.pairwise(idx):
        u = run.cmd_u[np.searchsorted(run.cmd_t, run.t[a] + 1e-9) - 1]
        pred = model.step(run.x[a], u, ts, params.filter.substeps)
        out.append(run.x[b] - pred)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    params = load_params(args.params) if args.params else EstimatorParams()
    w = np.vstack([residuals(params, sc, 100 + s)
                   for sc in ("nominal", "limit", "drift", "stop_and_go")
                   for s in range(args.seeds)])  # fmt: skip
    var = w.var(axis=0)
    print(f"# {len(w)} one-step residuals; std per state:")
    for name, v in zip(STATE_NAMES, var):
        print(f"#   {name:8s} std {np.sqrt(v):.3e}")
    keys = ("q_px_m2", "q_vx_m2_s2", "q_py_m2", "q_vy_m2_s2", "q_yaw_rad2", "q_yaw_rate_rad2_s2")
    print("noise:")
    for k, v in zip(keys, var):
        print(f"  {k}: {v:.3e}")


if __name__ == "__main__":
    main()
