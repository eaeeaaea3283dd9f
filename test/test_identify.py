"""orca_identify: recovers known parameters, refuses what a run cannot tell, and writes a
params file the estimator accepts."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from orca_estimator.core.params import default_params_path, load_params
from orca_estimator.offline.identify import (
    PARAMETERS,
    IdentificationError,
    bounds_from_prior,
    combine_calibrations,
    fit,
    report,
    write_params,
)
from orca_estimator.offline.replay import replay
from orca_estimator.offline.sensor_calibration import Calibration
from orca_estimator.sim.plant import FilterModelPlant
from orca_estimator.sim.scenarios import make_scenario
from orca_estimator.sim.sim_bag import write_run

TRUE = {"tyres.cornering_stiffness_front_n_per_rad": 0.58,
        "tyres.cornering_stiffness_rear_n_per_rad": 0.55, "tyres.saturation_force_front_n": 0.17,
        "tyres.saturation_force_rear_n": 0.14, "motor.cm0_n": 0.23, "motor.c0_n": 0.025,
        "motor.c1_n_s_per_m": 0.02}


def _model_bag(tmp_path, params, scenario="identification", seconds=30.0, override=None):
    """A run of the filter's own model (Euler at the frame period) with known parameters."""
    truth = params.replace(**TRUE)
    sc = make_scenario(scenario, 3, duration_s=seconds)
    sc.config = dataclasses.replace(sc.config, dt_s=0.01)
    if override is not None:
        sc.driver.speed_override = override
    run = sc.run(3, plant=FilterModelPlant(truth))
    return write_run(run, tmp_path / f"{scenario}.mcap", truth=False), truth


def test_recovers_every_parameter_within_5_percent(tmp_path, params):
    bag, truth = _model_bag(tmp_path, params)
    f = fit(bag, params)  # starts from the defaults, 5 to 40 % away
    assert not f.not_identified, f.not_identified
    for name in f.names:
        key = PARAMETERS[name]
        sec, field = key.split(".")
        true = getattr(getattr(truth, sec), field)
        assert f.values[name] == pytest.approx(true, rel=0.05), name
        assert f.std[name] < 0.05 * true
    assert f.rms_held < f.rms_held_prior  # better on held-back windows too
    out = tmp_path / "identified.yaml"
    new = write_params(f, default_params_path(), out, params)
    assert load_params(out) == new  # the file loads as it is, ROS layout included
    assert "/**" in out.read_text() and "ros__parameters" in out.read_text()
    s = replay(bag, load_params(out))
    assert s.frames > 0 and s.counters["ekf"].accepted > 0.99 * s.frames
    rep = report(f, tmp_path / "report")
    assert "| Cf |" in rep.read_text() and (tmp_path / "report/held_back_paths.png").is_file()


def test_says_which_parameters_a_gentle_run_cannot_identify(tmp_path, params):
    # slow laps that never saturate a tyre and never brake
    sc = make_scenario("nominal", 4, duration_s=20.0)
    sc.driver.cfg = dataclasses.replace(sc.driver.cfg, a_lat_mps2=1.0, v_max_mps=1.0)
    sc.driver.profile = np.minimum(sc.driver.profile, 1.0)
    run = sc.run(4)
    bag = write_run(run, tmp_path / "gentle.mcap", truth=False)
    f = fit(bag, params)
    assert "never saturates the front tyre" in f.not_identified["Ff_max"]
    assert "never saturates the rear tyre" in f.not_identified["Fr_max"]
    assert "no braking or coasting" in f.not_identified["C0"]
    for name in f.not_identified:
        assert f.values[name] == f.prior[name]  # no number that means nothing
        assert name not in f.names
    out = tmp_path / "gentle.yaml"
    write_params(f, default_params_path(), out, params)
    assert "not identified, prior kept: Fr_max" in out.read_text()


def test_several_runs_fit_as_one(tmp_path, params):
    """A gentle run alone cannot tell the tyres' limits or the resistance; with a run that
    can, fitted together, every parameter is recovered. Both runs' clocks start at 0, so a
    window that crossed from one into the other would blow up the residuals."""
    truth = params.replace(**TRUE)
    sc = make_scenario("nominal", 4, duration_s=12.0)
    sc.config = dataclasses.replace(sc.config, dt_s=0.01)
    sc.driver.cfg = dataclasses.replace(sc.driver.cfg, a_lat_mps2=1.0, v_max_mps=1.0)
    sc.driver.profile = np.minimum(sc.driver.profile, 1.0)
    gentle = write_run(sc.run(4, plant=FilterModelPlant(truth)), tmp_path / "gentle.mcap",
                       truth=False)
    hard, _ = _model_bag(tmp_path, params, seconds=20.0)
    one = fit(gentle, params, passes=1)
    assert {"Ff_max", "Fr_max", "C0"} <= set(one.not_identified)
    both = fit([gentle, hard], params, passes=1)
    assert both.runs == ["gentle.mcap", "identification.mcap"]
    assert not both.not_identified, both.not_identified
    assert both.windows > one.windows
    for name in both.names:
        sec, field = PARAMETERS[name].split(".")
        assert both.values[name] == pytest.approx(getattr(getattr(truth, sec), field),
                                                  rel=0.1), name
    assert both.rms_held < both.rms_held_prior
    out = tmp_path / "both.yaml"
    write_params(both, default_params_path(), out, params)
    assert "gentle.mcap, identification.mcap" in out.read_text()


def test_calibrations_of_several_runs_combine_by_their_certainty():
    a = Calibration("sensors.gyro_scale", 1.0, 0.01, 100, "gyro")
    b = Calibration("sensors.gyro_scale", 1.1, 0.02, 100, "gyro")
    none = Calibration("sensors.wheel_radius_m", None, math.nan, 3, "encoder: 3 samples")
    out = {c.key: c for c in combine_calibrations([[a, none], [b, none]])}
    assert out["sensors.gyro_scale"].value == pytest.approx((1.0 / 1e-4 + 1.1 / 4e-4)
                                                           / (1 / 1e-4 + 1 / 4e-4))
    assert out["sensors.gyro_scale"].std < 0.01 and out["sensors.gyro_scale"].samples == 200
    assert out["sensors.wheel_radius_m"].value is None


def test_a_too_short_bag_is_a_clear_error(tmp_path, params):
    run = make_scenario("nominal", 5, duration_s=1.0).run(5)
    bag = write_run(run, tmp_path / "short.mcap", truth=False)
    with pytest.raises(IdentificationError, match="camera frames"):
        fit(bag, load_params(default_params_path()))
    from orca_estimator.cli.identify import main as identify_main

    before = Path(bag).read_bytes()  # --out naming the run itself: refused, the run untouched
    assert identify_main([str(bag), "--out", str(bag), "--report", str(tmp_path / "r")]) == 2
    assert Path(bag).read_bytes() == before


@pytest.mark.parametrize("trim, law", [(0.0, "linear_saturated"), (0.03, "linear_saturated"),
                                       (0.03, "fiala")])
def test_the_batch_model_is_the_filter_model(params, rng, trim, law):
    """identify.py evaluates the filter's model over many windows at once; it must agree
    with model.py step for step, in every saturation regime, with a steering trim too, and
    with either lateral force law."""
    params = params.replace(**{"limits.steering_offset_rad": trim,
                               "tyres.lateral_force_law": law})
    from orca_estimator.core.model import SingleTrackModel
    from orca_estimator.offline.identify import BatchModel

    n = 500
    x = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1, 3.5, n), rng.uniform(-2, 2, n),
              rng.uniform(-1, 1, n), rng.uniform(-7, 7, n), rng.uniform(-8, 8, n)]
    u = np.c_[rng.uniform(-0.1, 1, n), rng.uniform(-0.35, 0.35, n)]
    batch = BatchModel(params)
    got = batch.step(x, u, np.full(n, 0.01), batch.base)
    model = SingleTrackModel(params)
    ref = np.array([model.step(x[k], u[k], 0.01) for k in range(n)])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_fits_the_steering_lag(tmp_path, params):
    """A servo with a 40 ms first-order lag: the lag's grid finds it, and it is written. The
    grid is judged with the prior's model, so the prior here is the plant's tyres (as on a
    car whose tyres were identified first): a prior far off would take a lag for what its
    tyres get wrong."""
    truth = params.replace(**TRUE)
    sc = make_scenario("identification", 4, duration_s=20.0)
    sc.config = dataclasses.replace(sc.config, dt_s=0.01, steering_time_constant_s=0.04)
    run = sc.run(4, plant=FilterModelPlant(truth))
    bag = write_run(run, tmp_path / "lagged.mcap", truth=False)
    f = fit(bag, truth, fit_lag=True, passes=1)
    assert f.steering_lag_s == pytest.approx(0.04, abs=0.021), f.lag_rms
    assert min(f.lag_rms.values()) < f.lag_rms[0.0]
    assert not f.delay_rms  # the delay was not fitted
    assert f.duty_lag_s <= 0.021, f.duty_lag_rms  # the plant's throttle has no lag
    # the prior's tyres are the plant's, so only the timing can gain: the gate compares with
    # the params file at its own (lag-free) timing, and passes
    assert not f.kept_prior and f.rms_held < f.rms_held_prior
    out = tmp_path / "identified.yaml"
    new = write_params(f, default_params_path(), out, truth)
    assert new.limits.steering_time_constant_s == f.steering_lag_s


def test_fits_the_actuation_delay_and_bounds_come_from_the_prior(tmp_path, params):
    """Commands that act 60 ms after their stamps, on a servo trimmed 0.02 rad left: the delay
    and trim fits find them; and the bounds are 10x the prior of any car (not the dNano's)."""
    truth = params.replace(**TRUE, **{"limits.steering_offset_rad": 0.02})
    sc = make_scenario("identification", 3, duration_s=20.0)
    sc.config = dataclasses.replace(sc.config, dt_s=0.01)
    run = sc.run(3, plant=FilterModelPlant(truth))
    run.cmd_t = np.asarray(run.cmd_t) - 0.06  # stamped 60 ms before they act
    run.imu = np.asarray(run.imu) * [1.05, 1.0, 1.0]  # a gyro that reads 5 % high
    bag = write_run(run, tmp_path / "delayed.mcap", truth=False)
    f = fit(bag, params, fit_delay=True, passes=1, fit_trim=True)
    assert f.delay_s == pytest.approx(0.06, abs=0.021), f.delay_rms
    assert "delta0" not in f.not_identified, f.not_identified
    assert f.values["delta0"] == pytest.approx(0.02, abs=0.004)
    assert min(f.delay_rms.values()) < f.delay_rms[0.0]
    cal = {c.key: c for c in f.sensors}
    assert cal["sensors.gyro_scale"].value == pytest.approx(1.05, abs=0.01)
    assert cal["sensors.wheel_radius_m"].value == pytest.approx(
        params.sensors.wheel_radius_m, rel=0.03)
    lo, hi = bounds_from_prior({"Cf": 40.0, "CM0": 25.0, "C0": 0.0}, ["Cf", "C0"])
    assert list(lo) == [4.0, 0.0] and list(hi) == [400.0, 12.5]
    lo, hi = bounds_from_prior({"delta0": 0.01}, ["delta0"], steering_max_rad=0.5)
    assert lo[0] == pytest.approx(-0.09) and hi[0] == pytest.approx(0.11)
    # never beyond what the params file accepts (limits.steering_offset_rad: +-0.2 rad)
    lo, hi = bounds_from_prior({"delta0": 0.15}, ["delta0"], steering_max_rad=1.0)
    assert lo[0] == pytest.approx(-0.05) and hi[0] == pytest.approx(0.2)


def test_the_batch_model_integrates_as_the_filter_does(params, rng):
    """Sub-steps and a dropped frame's longer interval, on a four-wheel-drive car."""
    from orca_estimator.core.model import SingleTrackModel
    from orca_estimator.filters.kalman import substep_count
    from orca_estimator.offline.identify import BatchModel

    awd = params.replace(**{"motor.drive_share_front": 0.5, "motor.duty_deadzone": 0.1,
                            "motor.cm1_n_s_per_m": 0.05, "filter.substeps": 2})
    n = 300
    x = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1, 3.5, n), rng.uniform(-2, 2, n),
              rng.uniform(-1, 1, n), rng.uniform(-7, 7, n), rng.uniform(-8, 8, n)]
    u = np.c_[rng.uniform(-0.1, 1, n), rng.uniform(-0.35, 0.35, n)]
    dt = rng.choice([0.01, 0.02, 0.08], n)
    batch = BatchModel(awd)
    got = batch.step(x, u, dt, batch.base)
    model = SingleTrackModel(awd)
    ref = np.array([model.step(x[k], u[k], dt[k], substep_count(dt[k], 0.01, batch.substeps))
                    for k in range(n)])
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
