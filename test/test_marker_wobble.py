"""The marker's wobble: coloured camera noise as filter states (filters/marker_wobble.py), and
its fit from a recording's pose residuals (offline/camera_noise.py)."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from orca_estimator.core.params import ParameterError
from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.fusion_ekf import FusionEKF
from orca_estimator.filters.imm import IMMFilter
from orca_estimator.filters.marker_wobble import MarkerWobble, oscillator_transition
from orca_estimator.offline.camera_noise import fit_wobble
from orca_estimator.sim.scenarios import make_scenario

WOBBLE = {"marker.wobble_std_m": 1e-3, "marker.wobble_std_rad": 0.01,
          "marker.wobble_frequency_hz": 15.0, "marker.wobble_damping": 0.15}


def ringing(n: int, dt: float, f0: float, zeta: float, std: float,
            rng: np.random.Generator, fine: int = 20) -> np.ndarray:
    """A damped oscillator driven by white noise, stationary std `std`, sampled every dt: by
    Euler-Maruyama at dt / fine (independent of the filter's exact discretisation)."""
    w = 2 * math.pi * f0
    q = 4 * zeta * w**3 * std**2  # white-noise intensity for that std
    h = dt / fine
    x, v = 0.0, 0.0
    out = np.empty(n)
    noise = rng.standard_normal((n + 200, fine)) * math.sqrt(q * h)
    for k in range(n + 200):  # 200 samples to forget the start
        for j in range(fine):
            x, v = x + h * v, v + h * (-w * w * x - 2 * zeta * w * v) + noise[k, j]
        if k >= 200:
            out[k - 200] = x
    return out


def test_the_transition_is_the_oscillators_matrix_exponential():
    f0, zeta, h = 15.6, 0.11, 0.01 / 3
    w = 2 * math.pi * f0
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    assert np.allclose(oscillator_transition(f0, zeta, h), expm(A * h), atol=1e-12)


def test_the_process_noise_keeps_the_wobble_stationary(params):
    wob = MarkerWobble(params.replace(**WOBBLE).marker)
    F, Q = wob.step(0.01)
    assert np.all(np.linalg.eigvalsh(Q) > 0)
    P = wob.stationary.copy()
    for _ in range(50):
        P = F.dot(P).dot(F.T) + Q
    assert np.allclose(P, wob.stationary, rtol=1e-9, atol=1e-15)


def test_the_wobble_adds_six_states_only_when_asked(params):
    assert FusionEKF(params).nx == 6
    assert FusionEKF(params.replace(**WOBBLE)).nx == 12
    imu = params.replace(**{**WOBBLE, "sensors.imu_enabled": True})
    assert FusionEKF(imu).nx == 17


def test_a_wobble_at_or_above_nyquist_is_refused(params):
    with pytest.raises(ParameterError, match="Nyquist"):
        params.replace(**{**WOBBLE, "marker.wobble_frequency_hz": 50.0})


@pytest.fixture(scope="module")
def ringing_run():
    """The simulated car (Pacejka plant) seen through a marker that rings at 15 Hz."""
    run = make_scenario("nominal", 3, duration_s=12.0).run(3)
    rng = np.random.default_rng(7)
    n, dt = len(run.cam_t), float(np.median(np.diff(run.cam_t)))
    z = run.cam_z.copy()
    for axis, std in ((0, 1e-3), (1, 1e-3), (2, 0.01)):
        z[:, axis] += ringing(n, dt, 15.0, 0.15, std, rng)
    return dataclasses.replace(run, cam_z=z)


@pytest.mark.parametrize("filter_cls", [FusionEKF, IMMFilter])
def test_wobble_states_keep_the_ringing_out_of_the_velocities(params, ringing_run, filter_cls):
    p = params.replace(**{"filter.imm_enabled": filter_cls is IMMFilter})
    plain = score(run_estimator(filter_cls(p), ringing_run), ringing_run)
    wob = score(run_estimator(filter_cls(p.replace(**WOBBLE)), ringing_run), ringing_run)
    for q in ("rmse_vx", "rmse_vy", "rmse_yaw_rate"):
        assert wob[q] < 0.8 * plain[q], (q, wob, plain)
    assert not wob["diverged"]


def test_the_fit_finds_the_ringing_and_not_white_noise():
    rng = np.random.default_rng(3)
    n, dt = 6000, 0.01
    t = np.arange(n) * dt
    path = np.stack([np.cos(0.5 * t), np.sin(0.5 * t), 0.5 * t + math.pi / 2], axis=1)
    white = path + rng.standard_normal((n, 3)) * (1e-4, 1e-4, 1e-3)
    fit = {c.key: c.value for c in fit_wobble(t, white)}
    assert all(v is None for v in fit.values()), fit
    z = white.copy()
    for axis, std in ((0, 3e-4), (1, 3e-4), (2, 3e-3)):
        z[:, axis] += ringing(n, dt, 16.0, 0.12, std, rng)
    fit = {c.key.split(".")[1]: c.value for c in fit_wobble(t, z)}
    assert fit["wobble_frequency_hz"] == pytest.approx(16.0, abs=1.0)
    assert 0.05 < fit["wobble_damping"] < 0.3
    assert fit["wobble_std_m"] == pytest.approx(3e-4, rel=0.3)
    assert fit["wobble_std_rad"] == pytest.approx(3e-3, rel=0.3)
