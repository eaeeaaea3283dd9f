"""The filter's lateral force law on the simulator: linear-saturated (the thesis', the dNano's)
against Fiala's, each fitted the same way to the plant's Pacejka curves.

    python bench/tyre_law.py [--seeds 3] [--duration 20]

Both tyre parameter sets come from tools/derive_params.py's fit, and each law's Q from
tools/tune_noise.py with that law (as config/dnano.yaml's did): the tuning seeds 100.., never
the seeds scored here; the rest of config/dnano.yaml is unchanged. Each scenario and seed is one
simulated run of the independent Pacejka plant; the table gives the EKF's RMSE, the mean over
seeds, and Fiala's over linear-saturated's.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.factory import make_ekf
from orca_estimator.sim.scenarios import make_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from derive_params import fit_tyres
from tune_noise import tune_q

METRICS = {"rmse_vy": "vy [m/s]", "rmse_yaw_rate": "yaw rate [rad/s]",
           "rmse_slip_front_deg": "front slip [deg]", "rmse_slip_rear_deg": "rear slip [deg]",
           "rmse_Fry": "Fry [N]"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    t0 = time.time()
    base = load_params(default_params_path())
    laws = {}
    for law in ("linear_saturated", "fiala"):
        p = base.replace(**fit_tyres(law))
        laws[law] = p = p.replace(**tune_q(p))
        t, n = p.tyres, p.noise
        print(f"{law}: Cf {t.cornering_stiffness_front_n_per_rad}, Cr "
              f"{t.cornering_stiffness_rear_n_per_rad} N/rad, Ff {t.saturation_force_front_n}, "
              f"Fr {t.saturation_force_rear_n} N; q_vy {n.q_vy_m2_s2:.3g}, q_yaw_rate "
              f"{n.q_yaw_rate_rad2_s2:.3g}")
    print("\n| scenario | law | " + " | ".join(METRICS.values()) + " |")
    print("|---|---|" + "---:|" * len(METRICS))
    for scenario in ("nominal", "limit", "drift"):
        means = {}
        for law, p in laws.items():
            rows = []
            for seed in range(args.seeds):
                run = make_scenario(scenario, seed, duration_s=args.duration).run(seed)
                s = score(run_estimator(make_ekf(p), run), run)
                rows.append([s[k] for k in METRICS])
            means[law] = np.mean(rows, axis=0)
            print(f"| {scenario} | {law} | " + " | ".join(f"{v:.4g}" for v in means[law]) + " |")
        ratio = means["fiala"] / means["linear_saturated"]
        print(f"| {scenario} | fiala / linear_saturated | "
              + " | ".join(f"{v:.2f}" for v in ratio) + " |")
    print(f"\n{args.seeds} seeds x {args.duration:g} s per scenario; {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
