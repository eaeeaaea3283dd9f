"""Derive the filter's tyre and motor defaults from the ORCA model (docs/parameters.md).

    python tools/derive_params.py [--seeds 3] [--law linear_saturated|fiala]

Tyres: the linear-saturated curve (thesis eq. 3.6), or with --law fiala Fiala's brush law with
the same two parameters (core/tyres.py), least-squares fitted to the ORCA Pacejka
curve at the slip angles the car sees when driving: the simulator's nominal, limit and drift
scenarios on the tuning seeds 100.. (never the benchmark's), sampled at 100 Hz where the car
moves faster than 0.3 m/s. Also printed for reference: the Pacejka slope at zero slip, B*C*D.
Motor: first-order expansion of the ORCA drivetrain about steady driving at V_REF.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import least_squares

from orca_estimator.core.tyres import LATERAL_FORCE_LAWS, lateral_force_many
from orca_estimator.sim.scenarios import make_scenario
from orca_estimator.track import orca_model

V_REF = 1.5  # [m/s] operating point for the motor expansion


def operating_slips(seeds: int) -> tuple[np.ndarray, np.ndarray]:
    front, rear = [], []
    for scenario in ("nominal", "limit", "drift"):
        for seed in range(100, 100 + seeds):
            run = make_scenario(scenario, seed).run(seed)
            moving = np.abs(run.x[:, 1]) > 0.3
            front.append(run.slip_angle_front[moving][::10])
            rear.append(run.slip_angle_rear[moving][::10])
    return np.abs(np.concatenate(front)), np.abs(np.concatenate(rear))


def fit_tyres(law_name: str, seeds: int = 3, verbose: bool = False) -> dict[str, float]:
    """The four tyre parameters of a lateral force law, fitted to the ORCA Pacejka curves at
    the operating slips, as 'tyres.<name>' keys."""
    m = orca_model()
    slips = dict(zip(("front", "rear"), operating_slips(seeds)))
    out = {"tyres.lateral_force_law": law_name}
    for axle, tag in (("front", "f"), ("rear", "r")):
        b, c, d = m[f"B{tag}"], m[f"C{tag}"], m[f"D{tag}"]
        alpha = slips[axle]
        pacejka = d * np.sin(c * np.arctan(b * alpha))
        fit = least_squares(lambda p, a=alpha, y=pacejka: lateral_force_many(
                                a, p[0], p[1], law_name == "fiala") - y,
                            x0=[b * c * d, d], bounds=([1e-6, 1e-6], [np.inf, 2 * d]))
        if verbose:
            pct = np.degrees(np.percentile(alpha, [50, 90, 99]))
            print(f"# {axle}: {len(alpha)} samples, |slip| median {pct[0]:.1f} deg, "
                  f"p90 {pct[1]:.1f}, p99 {pct[2]:.1f}; Pacejka B*C*D = {b * c * d:.4f} N/rad")
        out[f"tyres.cornering_stiffness_{axle}_n_per_rad"] = round(float(fit.x[0]), 4)
        out[f"tyres.saturation_force_{axle}_n"] = round(float(fit.x[1]), 4)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--law", choices=LATERAL_FORCE_LAWS, default="linear_saturated")
    args = ap.parse_args()
    for key, value in fit_tyres(args.law, args.seeds, verbose=True).items():
        print(f"{key.split('.', 1)[1]}: {value}")
    m = orca_model()
    cm1, cm2, cr0, cr2 = m["Cm1"], m["Cm2"], m["Cr0"], m["Cr2"]
    d_ref = (cr0 + cr2 * V_REF**2) / (cm1 - cm2 * V_REF)  # steady duty at V_REF
    print(f"# motor: steady duty at {V_REF} m/s is {d_ref:.4f}")
    print(f"cm0_n: {cm1 - cm2 * V_REF:.4f}")
    print(f"c0_n: {cr0 - cm2 * d_ref * V_REF - cr2 * V_REF**2:.4f}")
    print(f"c1_n_s_per_m: {cm2 * d_ref + 2 * cr2 * V_REF:.4f}")
    print(f"frx_max_n: {m['E_eps'] * m['Dr'] / m['E_long']:.4f}")


if __name__ == "__main__":
    main()
