"""The lateral tyre curves a recorded run shows, by inverse dynamics, against the params file's
law: which law fits the car (docs/real_data.md, "The tyres' curve").

    python tools/tyre_curves.py BAG [--params config/dart_jetracer.yaml]

A DART CSV log becomes such a bag with `orca_import_csv LOG.csv BAG.mcap --columns
config/csv_dart.yaml`.

From the CoG poses, smoothed (Savitzky-Golay, 21 frames, cubic): vx, vy, the yaw rate and
their derivatives. With the commands in effect (the params' delay and trim) and the motor
model's drive force, the single-track model's lateral and yaw balance (eq. 3.1)

    m (vy' + vx r) - Ffx sin d = Fry + Ffy cos d,    Iz r' - lf Ffx sin d = lf Ffy cos d - lr Fry

give the two axles' lateral forces at every frame faster than 0.8 m/s. Printed: the measured
force binned by slip angle, and the least-squares fit (soft-L1) of each law to it, with the rear
friction ellipse of the params applied. The forces carry the errors of Iz, lf, lr and the
motor model, so read the shape, not the last newton.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from msg_adapters import cdr, serialized
from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.motor import motor_force
from orca_estimator.core.params import load_params
from orca_estimator.core.tyres import LATERAL_FORCE_LAWS, lateral_force_many
from orca_estimator.eval import real_data
from orca_estimator.offline.pose_smoothing import smooth
from orca_estimator.pipeline import CarEstimator, PipelineConfig

ROOT = Path(__file__).resolve().parents[1]
WINDOW = 21
MOVING_MPS = 0.8
EDGES = np.array([-0.3, -0.2, -0.15, -0.1, -0.07, -0.05, -0.03, -0.015, 0.0, 0.015, 0.03, 0.05,
                  0.07, 0.1, 0.15, 0.2, 0.3])


def measured_forces(bag: Path, params_path: Path):
    """(slip front, slip rear, Ffy, Fry, ellipse factor eta) at the moving frames."""
    params = load_params(params_path)
    c = SingleTrackModel(params).constants
    rec = real_data.load(bag, params.marker)
    car = CarEstimator(params, PipelineConfig.from_params_file(params_path))
    for m in rec.messages:
        if m.topic == "/command":
            try:
                car.on_command(*serialized.command(m.data, m.log_time_ns * 1e-9))
            except cdr.CdrError:
                continue
    dt = float(np.median(np.diff(rec.t)))
    sm = smooth(rec.t, rec.cog, WINDOW)  # the whole uniform grid
    slots = np.arange(len(sm.pose))
    rate = sm.rate
    cy, sy = np.cos(sm.pose[:, 2]), np.sin(sm.pose[:, 2])
    vx, vy, r = cy * rate[:, 0] + sy * rate[:, 1], -sy * rate[:, 0] + cy * rate[:, 1], rate[:, 2]
    vy_dot, r_dot = (savgol_filter(v, WINDOW, 3, deriv=1, delta=dt) for v in (vy, r))
    u = np.array([car.command_at(t)[0] for t in rec.t[0] + slots * dt])
    duty, delta = u[:, 0], u[:, 1] + c.delta0
    fx = np.array([motor_force(d, v, c.cm0, c.c0, c.c1, c.frx_max, c.c0_ramp, c.cm1,
                               c.deadzone)[0] for d, v in zip(duty, vx)])
    ffx = c.drive_front * fx
    lateral = c.m * (vy_dot + vx * r) - ffx * np.sin(delta)
    moment = c.iz * r_dot - c.lf * ffx * np.sin(delta)
    ffy = (moment + c.lr * lateral) / (c.lf + c.lr) / np.cos(delta)
    fry = (c.lf * lateral - moment) / (c.lf + c.lr)
    rho = np.minimum(np.abs((1.0 - c.drive_front) * fx + ffx) / c.frx_max, c.ratio_max)
    eta = np.sqrt(1.0 - rho * rho) if c.degradation else np.ones_like(rho)
    slip_f = delta - np.arctan2(vy + c.lf * r, vx)
    slip_r = np.arctan2(c.lr * r - vy, vx)
    keep = (vx > MOVING_MPS) & np.isfinite(ffy) & np.isfinite(fry)
    return c, slip_f[keep], slip_r[keep], ffy[keep], fry[keep], eta[keep]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", type=Path)
    ap.add_argument("--params", type=Path, default=ROOT / "config/dart_jetracer.yaml")
    args = ap.parse_args()
    c, slip_f, slip_r, ffy, fry, eta = measured_forces(args.bag, args.params)
    print(f"{args.bag.name}: {len(slip_f)} frames faster than {MOVING_MPS} m/s")
    for axle, slip, force, scale, (stiff, fmax) in (
            ("front", slip_f, ffy, np.ones_like(eta), (c.cf, c.ff_max)),
            ("rear", slip_r, fry, eta, (c.cr, c.fr_max))):
        print(f"\n{axle}: params C {stiff:.4g} N/rad, F_max {fmax:.4g} N "
              f"({'fiala' if c.fiala_law else 'linear_saturated'})")
        print("| slip [rad] | frames | measured [N] | std [N] |")
        print("|---:|---:|---:|---:|")
        for lo, hi in itertools.pairwise(EDGES):
            sel = (slip >= lo) & (slip < hi)
            if sel.sum() >= 20:
                print(f"| {slip[sel].mean():+.3f} | {sel.sum()} | {force[sel].mean():+.2f} | "
                      f"{force[sel].std():.2f} |")
        inside = np.abs(slip) < 0.4
        a, f, e = slip[inside], force[inside], scale[inside]
        for law in LATERAL_FORCE_LAWS:
            fiala = law == "fiala"
            fit = least_squares(lambda th, fiala=fiala, a=a, e=e, f=f:
                                e * lateral_force_many(a, *th, fiala) - f, [stiff, fmax],
                                bounds=([1e-3, 1e-3], [1e4, 1e3]), loss="soft_l1", f_scale=0.5)
            res = e * lateral_force_many(a, *fit.x, fiala) - f
            print(f"{law}: best C {fit.x[0]:.4g} N/rad, F_max {fit.x[1]:.4g} N, "
                  f"RMS {np.sqrt(np.mean(res ** 2)):.3f} N")
        res = e * lateral_force_many(a, stiff, fmax, c.fiala_law) - f
        print(f"the params' curve: RMS {np.sqrt(np.mean(res ** 2)):.3f} N")


if __name__ == "__main__":
    main()
