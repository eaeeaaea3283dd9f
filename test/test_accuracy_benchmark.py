"""The accuracy benchmark: it scores, it detects a broken estimator, and a smoke run works."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from orca_estimator.eval.accuracy import aggregate, markdown_table, open_loop_errors, run_benchmark
from orca_estimator.eval.evaluation import run_estimator, score
from orca_estimator.filters.appendix_a import AppendixAFilter
from orca_estimator.filters.thesis_ekf import ThesisEKF
from orca_estimator.sim.scenarios import make_scenario

ROOT = Path(__file__).resolve().parents[1]


def test_wrong_stiffness_scores_worse(params):
    broken = params.replace(**{"tyres.cornering_stiffness_front_n_per_rad": 0.15,
                               "tyres.cornering_stiffness_rear_n_per_rad": 0.2})
    run = make_scenario("nominal", 0, duration_s=8.0).run(0)
    good = score(run_estimator(ThesisEKF(params), run), run)
    bad = score(run_estimator(ThesisEKF(broken), run), run)
    assert bad["rmse_slip_rear_deg"] > 2.0 * good["rmse_slip_rear_deg"]
    assert bad["rmse_vy"] > 2.0 * good["rmse_vy"]


def test_scores_see_a_biased_estimate(params):
    run = make_scenario("nominal", 1, duration_s=5.0).run(1)
    log = run_estimator(ThesisEKF(params), run)
    good = score(log, run)
    log.x[:, 3] += 0.05  # a 5 cm/s bias in vy
    biased = score(log, run)
    assert biased["rmse_vy"] > 0.04 and good["rmse_vy"] < 0.03
    assert biased["nees_mean"] > 5 * good["nees_mean"]


def test_divergence_is_flagged(params):
    run = make_scenario("nominal", 2, duration_s=5.0).run(2)
    log = run_estimator(ThesisEKF(params), run)
    assert score(log, run)["diverged"] == 0.0
    log.x[200:, 1] += 1.0  # far beyond 10 sigma for 3 s
    assert score(log, run)["diverged"] == 1.0
    log.x[250, 0] = np.nan
    assert score(log, run)["diverged"] == 1.0


def test_benchmark_smoke_run(params):
    ests = {"ekf": lambda: ThesisEKF(params), "base": lambda: AppendixAFilter(params)}
    results, kept = run_benchmark(ests, ["drift"], [0], duration_s=4.0, keep=lambda s, k: True)
    agg = aggregate(results)
    table = markdown_table(agg)
    assert "| drift | ekf |" in table and "| drift | base |" in table
    assert agg["drift"]["ekf"]["rmse_slip_rear_deg"] < agg["drift"]["base"]["rmse_slip_rear_deg"]
    run, _ = kept[("drift", 0)]
    errs = open_loop_errors(params, run, horizons_s=(1.0,))
    assert 0.0 < errs[1.0] < 0.5


def test_benchmark_command_writes_its_files(tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "bench/accuracy.py"), "--seeds", "1", "--duration", "3",
         "--scenarios", "nominal", "drift", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    md = (tmp_path / "accuracy.md").read_text()
    assert "Measured on commit" in md and "| nominal | thesis EKF (Q tuned) |" in md
    data = json.loads((tmp_path / "accuracy.json").read_text())
    assert set(data["aggregate"]) == {"nominal", "drift"}
    assert (tmp_path / "img" / "fig5_1_path.png").stat().st_size > 10_000
    assert (tmp_path / "img" / "fig5_4_5_open_loop.png").is_file()
