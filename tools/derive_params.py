"""Derive the filter's tyre and motor defaults from the ORCA model (docs/parameters.md).

    python tools/derive_params.py
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from orca_estimator.track import orca_model

V_REF = 1.5  # [m/s] operating point for the motor expansion
ALPHA_MAX = 0.6  # [rad] model.json maxAlpha: the range the saturation level is fitted over


def main() -> None:
    m = orca_model()
    alpha = np.linspace(0.0, ALPHA_MAX, 601)
    for axle, tag in (("front", "f"), ("rear", "r")):
        b, c, d = m[f"B{tag}"], m[f"C{tag}"], m[f"D{tag}"]
        pacejka = d * np.sin(c * np.arctan(b * alpha))
        stiffness = b * c * d  # slope at zero slip
        res = minimize_scalar(
            lambda f, k=stiffness, y=pacejka: np.sum((np.minimum(k * alpha, f) - y) ** 2),
            bounds=(0.01, d), method="bounded",  # never above the Pacejka peak
        )  # fmt: skip
        print(f"cornering_stiffness_{axle}_n_per_rad: {stiffness:.4f}")
        print(f"saturation_force_{axle}_n: {res.x:.4f}")
    cm1, cm2, cr0, cr2 = m["Cm1"], m["Cm2"], m["Cr0"], m["Cr2"]
    d_ref = (cr0 + cr2 * V_REF**2) / (cm1 - cm2 * V_REF)  # steady duty at V_REF
    print(f"# steady duty at {V_REF} m/s: {d_ref:.4f}")
    print(f"cm0_n: {cm1 - cm2 * V_REF:.4f}")
    print(f"c0_n: {cr0 - cm2 * d_ref * V_REF - cr2 * V_REF**2:.4f}")
    print(f"c1_n_s_per_m: {cm2 * d_ref + 2 * cr2 * V_REF:.4f}")
    print(f"frx_max_n: {m['E_eps'] * m['Dr'] / m['E_long']:.4f}")


if __name__ == "__main__":
    main()
