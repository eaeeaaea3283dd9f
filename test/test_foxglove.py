"""Our bags open in Foxglove: its own decoders (@mcap/core, @foxglove/rosmsg,
@foxglove/rosmsg2-serialization, installed by `make test` into test/foxglove/node_modules)
parse every schema and decode every message of a simulated bag and of a replay's output bag."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from orca_estimator.bag import BagReader
from orca_estimator.bag.qos import DEFAULT_OFFER, parse_offered_qos
from orca_estimator.offline.replay import replay
from orca_estimator.sim.scenarios import make_scenario
from orca_estimator.sim.sim_bag import write_run

HERE = Path(__file__).resolve().parent / "foxglove"


def foxglove_decode(bag: Path) -> dict:
    """The bag as Foxglove reads it (decode_bag.js); skips where node or the npm packages
    are missing."""
    if shutil.which("node") is None:
        pytest.skip("Node.js is not installed: Foxglove's decoders run on node")
    if not (HERE / "node_modules" / "@foxglove" / "rosmsg").is_dir():
        pytest.skip("Foxglove's decoders are not installed: run `make test` (npm ci in "
                    "test/foxglove)")
    out = subprocess.run(["node", str(HERE / "decode_bag.js"), str(bag)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _counts(bag: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for m in BagReader(bag).messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory) -> Path:
    run = make_scenario("nominal", 3, duration_s=2.0).run(3)
    return write_run(run, tmp_path_factory.mktemp("fx") / "sim.mcap", "/car1")


def test_a_simulated_bag_decodes_in_foxglove(sim_bag):
    got = foxglove_decode(sim_bag)
    assert got["counts"] == _counts(sim_bag)
    assert set(got["counts"]) >= {"/car1/camera/pose", "/car1/command", "/car1/imu/data_raw",
                                  "/car1/wheel_speeds", "/car1/truth/state"}
    pose = got["first"]["/car1/camera/pose"]
    assert pose["header"]["frame_id"] == "track" and "position" in pose["pose"]
    cmd = got["first"]["/car1/command"]
    assert cmd["name"] == ["throttle", "steering"] and len(cmd["position"]) == 2
    for qos in got["qos"].values():  # what `ros2 bag play` restores
        assert parse_offered_qos(qos) == [DEFAULT_OFFER]


def test_a_replayed_bag_decodes_in_foxglove(sim_bag, tmp_path, params):
    out = tmp_path / "replayed.mcap"
    replay(sim_bag, params, pose_topic="/car1/camera/pose", command_topic="/car1/command",
           out=out, estimators=("ekf", "baseline"))
    got = foxglove_decode(out)
    assert got["counts"] == _counts(out)
    state = got["first"]["/car1/state"]
    assert state["child_frame_id"] == "base_link" and len(state["pose"]["covariance"]) == 36
    assert "/car1/baseline/tyres" in got["counts"]
