"""Identification benchmark: fit the filter's parameters from a 2-minute bag of the Pacejka
plant (the simulator's "identification" run: near-limit laps with braking), from two priors,
then score the EKF with each prior and with what was identified from it, on the accuracy
benchmark's scenarios and seeds (never the identification run's seed).

Priors: "defaults" (config/dnano.yaml: tyres fitted to the true Pacejka curves, which a lab
does not have) and "rough" (what a lab could write down first: Pacejka slope B*C*D and peak D
for the tyres, the thesis' table 3.1 for the motor).

    python bench/bench_identify.py [--minutes 2] [--seeds 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.eval.accuracy import aggregate, run_benchmark
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.offline.identify import PARAMETERS, fit, write_params
from orca_estimator.sim.scenarios import SCENARIOS, make_scenario
from orca_estimator.sim.sim_bag import write_run

SEED = 500


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=2.0)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    base_path = default_params_path()
    params = load_params(base_path)
    rough = params.replace(**{
        "tyres.cornering_stiffness_front_n_per_rad": 0.5942,
        "tyres.saturation_force_front_n": 0.192,
        "tyres.cornering_stiffness_rear_n_per_rad": 0.7462,
        "tyres.saturation_force_rear_n": 0.1737,
        "motor.cm0_n": 0.1298, "motor.c0_n": 0.0096, "motor.c1_n_s_per_m": 0.0193})
    priors = {"defaults": params, "rough": rough}
    ests = {}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "ident.mcap"
        run = make_scenario("identification", SEED, duration_s=60 * args.minutes).run(SEED)
        write_run(run, bag, truth=False)
        for label, prior in priors.items():
            t0 = time.perf_counter()
            f = fit(bag, prior)
            took = time.perf_counter() - t0
            identified = write_params(f, base_path, Path(tmp) / f"{label}.yaml", prior)
            ests[label] = (lambda p=prior: ThesisEKF(p))
            ests[f"identified from {label}"] = (lambda p=identified: ThesisEKF(p))
            print(f"\nidentification from a {args.minutes:g}-minute Pacejka-plant bag, prior "
                  f"'{label}': {took:.1f} s")
            print("| parameter | prior | identified | std |")
            print("|---|---:|---:|---:|")
            for n in f.prior:
                if n in f.std or n in f.not_identified:
                    ident = "not identified" if n in f.not_identified else f"{f.values[n]:.4f}"
                    sd = f"{f.std[n]:.2g}" if n in f.std and n not in f.not_identified else "-"
                    print(f"| {n} ({PARAMETERS[n][0]}) | {f.prior[n]:.4f} | {ident} | {sd} |")
            for n, why in f.not_identified.items():
                print(f"not identified: {n}: {why}")
    results, _ = run_benchmark(ests, SCENARIOS, range(args.seeds))
    agg = aggregate(results)
    print(f"\nEKF accuracy, {len(SCENARIOS)} scenarios x {args.seeds} seeds (means):")
    print("| scenario | params | vy m/s | r rad/s | a_f deg | a_r deg | Fry N | NEES |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for sc, by in agg.items():
        for name, m in by.items():
            print(f"| {sc} | {name} | {m['rmse_vy']:.4f} | {m['rmse_yaw_rate']:.3f} | "
                  f"{m['rmse_slip_front_deg']:.2f} | {m['rmse_slip_rear_deg']:.2f} | "
                  f"{m['rmse_Fry']:.4f} | {m['nees_mean']:.1f} |")
    for label in priors:
        for key in ("rmse_slip_rear_deg", "rmse_slip_front_deg", "rmse_vy"):
            d = [by[f"identified from {label}"][key] / by[label][key] for by in agg.values()]
            print(f"{key}, identified / prior '{label}', per scenario: "
                  + ", ".join(f"{v:.2f}" for v in d))


if __name__ == "__main__":
    main()
